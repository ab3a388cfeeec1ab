"""Ticks per second of the in-process engine (orchestrator/sim/engine.py).

A square grid of N robots at spacing h in an open square domain (no obstacle), heading
for a circle on the other side, perfect network; the field is the real one (fieldsvc),
at a resolution scaled to the domain so that N = 10,000 stays cheap to solve. Each
measurement runs a few warm-up ticks, then times the engine's own loop (Engine.run,
no recording) in `--repeat` blocks and reports the best and the median block.

    python benchmarks/engine_bench.py            # the table for N = 81, 324, 1000, 10000
    python benchmarks/engine_bench.py -n 324 --json
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from fluidswarm.common.scenario import Scenario, scenario_from_dict
from fluidswarm.fieldsvc.electrostatic import Field
from fluidswarm.orchestrator.sim.inproc import inproc_engine

SIZES = (81, 324, 1000, 10_000)
TICKS = {81: 2000, 324: 1000, 1000: 300, 10_000: 60}


def bench_scenario(n: int) -> Scenario:
    """N robots on a ceil(sqrt(N))-wide grid at x in [10, 10 + side], circle to the right."""
    side = math.ceil(math.sqrt(n))
    rows = math.ceil(n / side)
    width = 4.0 * side + 40.0
    radius = max(3.0, 0.5 * side)
    return scenario_from_dict(
        {
            "name": f"bench_{n}",
            "domain": {"outer": [[0, 0], [width, 0], [width, width], [0, width]]},
            "pattern": {
                "kind": "circle",
                "center": [width - radius - 10.0, width / 2],
                "radius": radius,
            },
            "swarm": {
                "count": n,
                "start": {
                    "kind": "grid",
                    "origin": [10.0, width / 2 - rows / 2],
                    "rows": rows,
                    "cols": side,
                    "spacing": 1.0,
                },
            },
            "field": {"mesh_size": max(0.5, width / 80), "grid_spacing": max(0.05, width / 2000)},
        }
    )


def measure(n: int, ticks: int, warmup: int, repeat: int) -> dict:
    """Best and median of `repeat` timed blocks of `ticks` ticks (the machine is shared:
    the best block is the least disturbed one)."""
    scn = bench_scenario(n)
    t0 = time.perf_counter()
    field = Field.from_scenario(scn)
    field_seconds = time.perf_counter() - t0
    engine = inproc_engine(scn, field)
    engine.run(ticks=warmup)
    rates = sorted(engine.run(ticks=ticks).ticks_per_second for _ in range(repeat))
    return {
        "n": n,
        "ticks": ticks,
        "repeat": repeat,
        "ticks_per_second": rates[-1],
        "median_ticks_per_second": rates[len(rates) // 2],
        "ms_per_tick": 1e3 / rates[-1],
        "field_seconds": field_seconds,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "-n", type=int, action="append", help="swarm size (repeatable); default: 81 324 1000 10000"
    )
    parser.add_argument("--ticks", type=int, help="timed ticks per size (default depends on N)")
    parser.add_argument("--warmup", type=int, default=20, help="untimed ticks first (default 20)")
    parser.add_argument("--repeat", type=int, default=3, help="timed blocks per size (default 3)")
    parser.add_argument("--json", action="store_true", help="print the results as JSON")
    args = parser.parse_args(argv)
    sizes = args.n or SIZES
    rows = [measure(n, args.ticks or TICKS.get(n, 200), args.warmup, args.repeat) for n in sizes]
    if args.json:
        print(json.dumps({"machine": platform.processor() or platform.machine(), "results": rows}))
        return 0
    print(f"{'N':>7} {'ticks':>6} {'best ticks/s':>13} {'median':>8} {'ms/tick':>8}")
    for r in rows:
        print(
            f"{r['n']:>7} {r['ticks']:>6} {r['ticks_per_second']:>13.0f} "
            f"{r['median_ticks_per_second']:>8.0f} {r['ms_per_tick']:>8.2f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
