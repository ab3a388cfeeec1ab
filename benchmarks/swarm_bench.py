"""What a one-node Docker Swarm stack costs a lock-step deployment against a compose
project: the same fig3 run of 20 robot containers (`fluidswarm deploy`, and `deploy
--swarm`), alternated round by round so that a change in the machine's load hits both
alike; the physics' ticks/s of each run (from its metrics, the orchestrator's own
clock), the wall time of the whole deploy (image present: up, run, copy out, down),
their ratios, and whether both trajectories are the same bits.

    python benchmarks/swarm_bench.py                 # 2 rounds of 1,200 ticks
    python benchmarks/swarm_bench.py --rounds 3 --duration 40

Needs docker (docker/setup-host.sh). The host is made a swarm manager for the
benchmark (`docker swarm init --advertise-addr 127.0.0.1`) only if it is not one, and
left as it was found. The image is built before the first timed run.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from fluidswarm.orchestrator.lab.record import load_trajectory

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests" / "support"))
from swarmhost import names, one_node_swarm, swarm_state

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = ROOT / "scenarios" / "fig3_circle_obstacle.toml"
FIG3_20 = ["swarm.start.rows=4", "swarm.start.cols=5", "swarm.start.origin=[1.12,17.56]"]
WAYS = {"compose": [], "swarm": ["--swarm"]}


def deploy(out: Path, duration: float, extra: list[str]) -> float:
    """One deploy of the 20 robots; its wall time (s)."""
    argv = [sys.executable, "-m", "fluidswarm.orchestrator.cli", "deploy", str(SCENARIO)]
    argv += ["--robots", "20", "--out", str(out), *extra]
    for s in [*FIG3_20, f"time.duration={duration:g}"]:
        argv += ["--set", s]
    started = time.monotonic()
    done = subprocess.run(argv, capture_output=True, text=True)
    if done.returncode != 0:
        sys.exit(f"swarm_bench: {' '.join(argv)} failed:\n{done.stdout}{done.stderr}")
    return time.monotonic() - started


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--duration", type=float, default=12.0, help="simulated s (default 12)")
    args = parser.parse_args()
    found, before = swarm_state(), names("network")
    rows: dict[str, list[tuple[float, float]]] = {w: [] for w in WAYS}
    with one_node_swarm(), tempfile.TemporaryDirectory(prefix="fluidswarm-swarm-bench-") as tmp:
        deploy(Path(tmp) / "warm", 0.1, [])  # the image, built once, outside the timing
        same = True
        for r in range(args.rounds):
            trajectories = []
            for way, extra in WAYS.items():
                out = Path(tmp) / f"{way}-{r}"
                wall = deploy(out, args.duration, extra)
                tps = json.loads((out / "metrics.json").read_text())["ticks_per_second"]
                rows[way].append((tps, wall))
                trajectories.append(load_trajectory(out)["x"])
                print(f"round {r + 1} {way:8s} {tps:7.1f} ticks/s  deploy {wall:6.1f} s",
                      flush=True)  # fmt: skip
            same &= bool(np.array_equal(*trajectories))
    pairs = list(zip(rows["swarm"], rows["compose"], strict=True))
    ratio_tps = statistics.median(s[0] / c[0] for s, c in pairs)
    ratio_wall = statistics.median(s[1] / c[1] for s, c in pairs)
    print(f"swarm / compose: ticks/s {ratio_tps:.3f}, deploy wall {ratio_wall:.3f} (medians); "
          f"trajectories {'bit-identical' if same else 'DIFFER'}")  # fmt: skip
    left = swarm_state() == found and names("network") == before
    print(f"host left as found: {'yes' if left else 'NO'} (swarm {swarm_state()!r}, "
          f"networks {sorted(names('network'))})")  # fmt: skip
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
