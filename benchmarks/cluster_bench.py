"""What a Dask cluster costs a sweep: the shipped robustness study (its `fluidswarm sweep`
commands, read from benchmarks/robustness_study.sh) run with `--cluster local --jobs 2`
(a local cluster of 2 workers) and with `--jobs 2`, alternated sweep by sweep so that a
change in the machine's load hits both alike; the wall time of each, their ratio
(target: the cluster at most 10% slower), the CPU time of each (every process of the
sweep; less swayed by other jobs than the wall time) and whether each sweep's
summary.csv is byte-equal both ways.

    python benchmarks/cluster_bench.py                       # the whole study, 1 round each
    python benchmarks/cluster_bench.py --only loss --rounds 2
    python benchmarks/cluster_bench.py --only loss --seeds 1 --set time.duration=5   # a check

Every sweep starts from an empty directory (nothing resumed); a short run before the
first timed sweep puts the field in its cache. Each `sweep --cluster local` starts and
stops its own local cluster, and that is timed too.
"""

from __future__ import annotations

import argparse
import json
import re
import resource
import shlex
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
STUDY = ROOT / "benchmarks" / "robustness_study.sh"
EXECUTORS = {"jobs": ["--jobs", "2"], "cluster": ["--cluster", "local", "--jobs", "2"]}
TARGET = 1.10  # the cluster's wall time over --jobs' at most


def study_sweeps(seeds: int | None) -> dict[str, list[str]]:
    """The study's sweeps by the name of their directory (loss, latency, ...): the
    arguments after `fluidswarm sweep`, with $SCN and $SEEDS (or `seeds`) filled in and
    --out left out."""
    text = STUDY.read_text().replace("\\\n", " ")
    variables = dict(re.findall(r"^(\w+)=(\S+)$", text, re.M))
    if seeds is not None:
        variables["SEEDS"] = str(seeds)
    sweeps = {}
    for line in text.splitlines():
        if not line.startswith("fluidswarm sweep "):
            continue
        words = shlex.split(line)[2:]
        out = words.index("--out")
        name = words[out + 1].rsplit("/", 1)[-1]
        del words[out : out + 2]
        sweeps[name] = [re.sub(r"\$(\w+)", lambda m: variables[m.group(1)], w) for w in words]
    return sweeps


def sweep(args: list[str], out: Path, executor: str) -> tuple[float, float]:
    """Wall time and CPU time, s, of one `fluidswarm sweep` (the CPU of the sweep and
    every process under it: its runs, a local cluster's workers); its output is kept
    in out/../NAME.log."""
    argv = [sys.executable, "-m", "fluidswarm.orchestrator.cli", "sweep", *args]
    argv += ["--out", str(out), *EXECUTORS[executor]]
    cpu0, t0 = _children_cpu(), time.monotonic()
    with open(out.with_suffix(".log"), "wb") as log:
        done = subprocess.run(argv, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
    wall, cpu = time.monotonic() - t0, _children_cpu() - cpu0
    if done.returncode != 0:
        raise SystemExit(f"{shlex.join(argv)}: exit status {done.returncode}, see {log.name}")
    return wall, cpu


def _children_cpu() -> float:
    """User and system CPU, s, of this process's ended children and of theirs (a
    process counts once it and its own children have been waited for)."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def measure(r: int, sweeps: dict[str, list[str]], extra: list[str], work: Path) -> dict[str, Any]:
    """Round r (from 0): every sweep with each executor, one after the other sweep by sweep
    (so that a change in load over a long study hits both alike), the executor that goes
    first alternating from sweep to sweep and from round to round."""
    wall = dict.fromkeys(EXECUTORS, 0.0)
    cpu = dict.fromkeys(EXECUTORS, 0.0)
    for executor in EXECUTORS:
        (work / f"round{r + 1}-{executor}").mkdir()
    for i, (n, a) in enumerate(sweeps.items()):
        order = list(EXECUTORS) if (r + i) % 2 == 0 else list(reversed(EXECUTORS))
        for executor in order:
            w, c = sweep([*a, *extra], work / f"round{r + 1}-{executor}" / n, executor)
            wall[executor] += w
            cpu[executor] += c
            print(f"  round {r + 1} {n:8s} {executor:8s} {w:7.1f} s", file=sys.stderr, flush=True)
    order = list(EXECUTORS) if r % 2 == 0 else list(reversed(EXECUTORS))
    same = all(
        (work / f"round{r + 1}-jobs" / n / "summary.csv").read_bytes()
        == (work / f"round{r + 1}-cluster" / n / "summary.csv").read_bytes()
        for n in sweeps
    )
    return {
        "order": order,
        **wall,
        "ratio": wall["cluster"] / wall["jobs"],
        "cpu": cpu,
        "cpu_ratio": cpu["cluster"] / cpu["jobs"],
        "summaries_equal": same,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", help="these sweeps of the study, comma-separated (all)")
    parser.add_argument("--seeds", type=int, help="seeds per value (the study's: 5)")
    parser.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a fixed override added to every sweep (repeatable), e.g. time.duration=5",
    )
    parser.add_argument("--rounds", type=int, default=1, help="rounds of both executors (1)")
    parser.add_argument("--keep", type=Path, help="keep the sweeps in this directory")
    parser.add_argument("--json", action="store_true", help="print the results as JSON")
    args = parser.parse_args(argv)

    sweeps = study_sweeps(args.seeds)
    if args.only:
        wanted = args.only.split(",")
        if unknown := [w for w in wanted if w not in sweeps]:
            parser.error(f"--only {','.join(unknown)}: the study's sweeps are {', '.join(sweeps)}")
        sweeps = {k: v for k, v in sweeps.items() if k in wanted}
    extra = [x for s in args.sets for x in ("--set", s)]
    work = args.keep or Path(tempfile.mkdtemp(prefix="cluster-bench-"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        scenario = next(iter(sweeps.values()))[0]
        warmup = ["run", scenario, "--set", "time.duration=0.1", "--quiet"]
        warmup += ["--out", str(work / "warmup")]
        subprocess.run(  # the field into its cache (and the imports into memory), untimed
            [sys.executable, "-m", "fluidswarm.orchestrator.cli", *warmup],
            cwd=ROOT,
            capture_output=True,
            check=True,
        )
        rounds = [measure(r, sweeps, extra, work) for r in range(args.rounds)]
    finally:
        if args.keep is None:
            shutil.rmtree(work, ignore_errors=True)

    wall = statistics.median(r["ratio"] for r in rounds)
    cpu = statistics.median(r["cpu_ratio"] for r in rounds)
    result = {"sweeps": list(sweeps), "extra": args.sets, "rounds": rounds}
    result |= {"median_ratio": wall, "median_cpu_ratio": cpu}
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"sweeps: {', '.join(sweeps)}" + (f" (with {' '.join(extra)})" if extra else ""))
    print(f"{'round':>5} {'first':>8} {'--jobs 2 s':>11} {'cluster s':>10} {'ratio':>6}", end="")
    print(f" {'CPU s: jobs':>12} {'cluster':>8} {'ratio':>6} {'same':>5}")
    for i, r in enumerate(rounds, 1):
        print(
            f"{i:>5} {r['order'][0]:>8} {r['jobs']:>11.1f} {r['cluster']:>10.1f} "
            f"{r['ratio']:>6.3f} {r['cpu']['jobs']:>12.1f} {r['cpu']['cluster']:>8.1f} "
            f"{r['cpu_ratio']:>6.3f} {'yes' if r['summaries_equal'] else 'NO':>5}"
        )
    verdict = "met" if wall <= TARGET else "not met"
    print(f"median wall ratio {wall:.3f} (target <= {TARGET:.2f}: {verdict}); CPU {cpu:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
