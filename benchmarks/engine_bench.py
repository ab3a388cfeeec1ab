"""Ticks per second of the in-process engine (orchestrator/engine.py).

A square grid of N robots at spacing h in an open square domain (no obstacle), heading
for a circle on the other side, perfect network; the field is the real one (fieldsvc),
at a resolution scaled to the domain so that N = 10,000 stays cheap to solve. Each
measurement runs a few warm-up ticks, then times the engine's own loop.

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

from common.scenario import Scenario, scenario_from_dict
from fieldsvc.field import Field
from orchestrator.engine import Engine

SIZES = (81, 324, 1000, 10_000)
TICKS = {81: 4000, 324: 2000, 1000: 600, 10_000: 60}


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


def measure(n: int, ticks: int, warmup: int) -> dict:
    scn = bench_scenario(n)
    t0 = time.perf_counter()
    field = Field.from_scenario(scn)
    field_seconds = time.perf_counter() - t0
    engine = Engine(scn, field)
    engine.run(ticks=warmup)
    summary = engine.run(ticks=ticks)
    return {
        "n": n,
        "ticks": ticks,
        "wall_seconds": summary.wall_seconds,
        "ticks_per_second": summary.ticks_per_second,
        "ms_per_tick": 1e3 * summary.wall_seconds / ticks,
        "field_seconds": field_seconds,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "-n", type=int, action="append", help="swarm size (repeatable); default: 81 324 1000 10000"
    )
    parser.add_argument("--ticks", type=int, help="timed ticks per size (default depends on N)")
    parser.add_argument("--warmup", type=int, default=20, help="untimed ticks first (default 20)")
    parser.add_argument("--json", action="store_true", help="print the results as JSON")
    args = parser.parse_args(argv)
    rows = [measure(n, args.ticks or TICKS.get(n, 200), args.warmup) for n in args.n or SIZES]
    if args.json:
        print(json.dumps({"machine": platform.processor() or platform.machine(), "results": rows}))
        return 0
    print(f"{'N':>7} {'ticks':>6} {'ticks/s':>9} {'ms/tick':>8}")
    for r in rows:
        print(f"{r['n']:>7} {r['ticks']:>6} {r['ticks_per_second']:>9.0f} {r['ms_per_tick']:>8.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
