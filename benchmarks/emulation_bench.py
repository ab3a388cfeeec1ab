"""Lock-step emulation speed: start-up and ticks per second with one process per robot.

For each N, `fluidswarm run --engine processes` for --ticks ticks on fig3's geometry
(fig4's star above 81 robots), the robots on a grid of the shipped spacing that holds
N, then the same with `--engine inproc`. Reports the time for the router, the field
service and N robot processes to come up (the start-up storm: all N start at once),
lock-step ticks per second, the summed memory of the robot processes (PSS: shared
pages counted once, sampled 2 s into the run), and whether the two trajectories are
bit-identical.

    python benchmarks/emulation_bench.py [--robots 20 81 324] [--ticks 300] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import math
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from fluidswarm.orchestrator.lab.record import load_trajectory

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = ROOT / "scenarios" / "fig3_circle_obstacle.toml"
STAR = ROOT / "scenarios" / "fig4_star.toml"


def scenario_for(n: int) -> Path:
    """fig3 (room for 81 in front of its obstacle) up to 81 robots, fig4's star above."""
    return SCENARIO if n <= 81 else STAR


def settings(n: int, ticks: int) -> list[str]:
    """The scenario with n robots on a grid of rows x cols >= n (spacing as shipped)."""
    cols = math.ceil(math.sqrt(n))
    rows = math.ceil(n / cols)
    out = [f"swarm.count={n}", f"swarm.start.rows={rows}", f"swarm.start.cols={cols}"]
    return [*out, f"time.duration={ticks * 0.01:.6g}"]


def robots_pss_mb(marker: str) -> float:
    """Summed PSS (MB) of live processes whose command line holds `marker` and 'agent'."""
    total = 0
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmd = (entry / "cmdline").read_bytes()
            if marker.encode() not in cmd or b"agent" not in cmd:
                continue
            for line in (entry / "smaps_rollup").read_text().splitlines():
                if line.startswith("Pss:"):
                    total += int(line.split()[1])
        except OSError:
            continue
    return total / 1024


def run(engine: str, n: int, ticks: int, out: Path) -> dict[str, float]:
    scenario = scenario_for(n)
    argv = [
        sys.executable,
        "-m",
        "fluidswarm.orchestrator.cli",
        "run",
        str(scenario),
        "--out",
        str(out),
    ]
    argv += ["--engine", engine, "--quiet", "--record-every", "1"]
    argv += [a for s in settings(n, ticks) for a in ("--set", s)]
    sampled: list[float] = []
    marker = scenario.stem  # the run name; /proc cmdline separates arguments with NULs
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)

    def sample() -> None:
        while proc.poll() is None:
            log = out / "log.txt"
            if log.exists() and "robots up" in log.read_text():
                time.sleep(2.0)
                sampled.append(robots_pss_mb(marker))
                return
            time.sleep(0.2)

    sampler = threading.Thread(target=sample)
    if engine == "processes":
        sampler.start()
    if proc.wait() != 0:
        raise SystemExit(f"{engine} run with {n} robots failed: see {out}/log.txt")
    if engine == "processes":
        sampler.join()
    log = (out / "log.txt").read_text()
    metrics = json.loads((out / "metrics.json").read_text())
    result = {"ticks_per_s": round(metrics["ticks_per_second"], 1)}
    if m := re.search(r"robots up in ([\d.]+) s", log):
        result["startup_s"] = float(m.group(1))
    if sampled:
        result["robots_pss_mb"] = sampled[0]
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--robots", type=int, nargs="+", default=[20, 81, 324])
    parser.add_argument("--ticks", type=int, default=300)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.robots:
            p, i = Path(tmp) / f"p{n}", Path(tmp) / f"i{n}"
            proc = run("processes", n, args.ticks, p)
            inproc = run("inproc", n, args.ticks, i)
            a, b = load_trajectory(p), load_trajectory(i)
            same = all(np.array_equal(a[k], b[k]) for k in ("x", "v", "rho"))
            results[n] = {
                **proc,
                "inproc_ticks_per_s": inproc["ticks_per_s"],
                "bit_identical": same,
            }
            print(f"N={n:5d} {json.dumps(results[n])}", flush=True)
    if args.json:
        args.json.write_text(json.dumps({"ticks": args.ticks, "results": results}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
