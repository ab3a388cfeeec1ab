"""`fluidswarm sweep`: a grid of runs over scenario keys and seeds (orchestrator/lab/sweep_grid.py,
docs/sweeps.md): its options and their checks."""

from __future__ import annotations

import argparse
from pathlib import Path

from fluidswarm.common.errors import ClusterError
from fluidswarm.common.scenario import ScenarioError
from fluidswarm.orchestrator.commands.options import SCENARIO_HELP, add_allow_unstable
from fluidswarm.orchestrator.engine_factory import ENGINES
from fluidswarm.orchestrator.lab import executors, layout, sweep_grid


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "scenario", type=Path, nargs="?", help=f"{SCENARIO_HELP} (not with --report-only)"
    )
    parser.add_argument("--out", type=Path, required=True, help="sweep directory")
    parser.add_argument(
        "--set",
        dest="axes",
        action="append",
        default=[],
        metavar="KEY=V1,V2,...",
        help="a swept scenario key (TOML values, split on top-level commas); "
        "one value is a fixed override (repeatable)",
    )
    parser.add_argument(
        "--seeds", type=int, default=1, metavar="N", help="seeds per grid point (1)"
    )
    parser.add_argument(
        "--seed-base",
        type=int,
        metavar="S",
        help="first seed; seeds are S .. S+N-1 (default: the scenario's seed)",
    )
    parser.add_argument(
        "--engine", choices=ENGINES, default="inproc", help="how each run's robots run (inproc)"
    )
    parser.add_argument(
        "--jobs",
        type=int,
        metavar="N",
        help="runs at once (default: the number of CPUs with --engine inproc, 1 with "
        "--engine processes, whose every run already starts a process per robot)",
    )
    parser.add_argument(
        "--cluster",
        metavar="ADDRESS",
        help="run on the Dask cluster whose scheduler is at ADDRESS (tcp://HOST:8786; the "
        "sweep directory and the scenario on a file system its workers share), or "
        "'local' for a local one of --jobs workers (docs/sweeps.md)",
    )
    parser.add_argument(
        "--record-every", type=int, default=10, metavar="N", help="keep every N-th tick (10)"
    )
    parser.add_argument(
        "--report-only",
        action="store_true",
        help="only rewrite summary.csv and report.md from the cells in --out",
    )
    add_allow_unstable(parser)


def main(args: argparse.Namespace) -> int:
    out: Path = args.out
    if args.report_only:
        if not (out / layout.SWEEP_JSON).is_file():
            raise ScenarioError(f"{out}: no {layout.SWEEP_JSON} (not a sweep directory)")
        paths = sweep_grid.build_report(out)
        print(sweep_grid.report_note(paths))
        return 0
    if args.scenario is None:
        raise ScenarioError("a scenario file is required (or --report-only)")
    if args.seeds < 1:
        raise ScenarioError(f"--seeds must be >= 1, got {args.seeds}")
    if args.record_every < 1:
        raise ScenarioError(f"--record-every must be >= 1, got {args.record_every}")
    if args.cluster not in (None, executors.LOCAL_CLUSTER) and args.jobs is not None:
        raise ClusterError(
            f"--jobs with --cluster {args.cluster}: the cluster's workers decide how many "
            "runs go at once (--jobs sizes --cluster local only)"
        )
    jobs = args.jobs if args.jobs is not None else sweep_grid.default_jobs(args.engine)
    if jobs < 1:
        raise ScenarioError(f"--jobs must be >= 1, got {jobs}")
    return sweep_grid.run(args, jobs)
