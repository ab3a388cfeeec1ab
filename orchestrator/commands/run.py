"""`fluidswarm run`: run a scenario and write its run record (docs/architecture.md).

    fluidswarm run scenarios/fig3_circle_obstacle.toml --out runs/fig3
    fluidswarm run SCENARIO --out DIR --seed 7 --set network.loss=0.2 --set time.duration=40

The record directory gets the resolved scenario, the trajectory, metrics, ledger, log
and figures (orchestrator.lab.record, orchestrator.lab.figures). `--set` overrides any scenario
key (dotted, TOML value); the record shows the resolved values.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
from pathlib import Path
from typing import Any

from tqdm import tqdm

from fluidswarm.common.scenario import Scenario
from fluidswarm.fieldsvc.field import Field
from fluidswarm.orchestrator.commands.options import add_scenario_options, resolve
from fluidswarm.orchestrator.emulation import fleet, realtime
from fluidswarm.orchestrator.emulation.launch import launched
from fluidswarm.orchestrator.lab.figures import render_figures
from fluidswarm.orchestrator.lab.metrics import compute_metrics
from fluidswarm.orchestrator.lab.record import RunRecorder
from fluidswarm.orchestrator.sim.engine import Engine, RunSummary

ENGINES = ("inproc", "processes")
"""How the robots run: all in this process, or one process each in lock-step
(orchestrator.emulation); both give the same trajectory bits."""

SUMMARY_KEYS = (
    "in_band_fraction",
    "mean_curve_distance",
    "empty_arcs",
    "arc_count_cv",
    "t95",
    "obstacle_penetrations",
    "domain_exits",
    "min_pair_distance",
    "max_components",
    "final_components",
    "final_mean_speed",
    "ticks_per_second",
)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", type=Path, help="scenario TOML file")
    parser.add_argument("--out", type=Path, required=True, help="run record directory")
    parser.add_argument(
        "--engine", choices=ENGINES, default="inproc", help="how the robots run (default inproc)"
    )
    parser.add_argument(
        "--listen",
        metavar="ENDPOINT",
        help="--engine processes: the run's zenoh router endpoint "
        "(default tcp/127.0.0.1:<a free port>)",
    )
    parser.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="--engine processes: be a client of the zenoh router at ENDPOINT (e.g. "
        "`fluidswarm router` in a container) instead of opening one (repeatable)",
    )
    parser.add_argument(
        "--external-robots",
        action="store_true",
        help="--engine processes: start no robot processes; wait for swarm.count robots "
        "(`fluidswarm agent`, e.g. containers) to join",
    )
    parser.add_argument(
        "--external-fieldsvc",
        action="store_true",
        help="--engine processes: start no field service; wait for one to answer",
    )
    timing = parser.add_mutually_exclusive_group()
    timing.add_argument(
        "--lockstep",
        dest="realtime",
        action="store_false",
        default=False,
        help="--engine processes: lock-step ticks, the in-process trajectory bits (default)",
    )
    timing.add_argument(
        "--realtime",
        dest="realtime",
        action="store_true",
        help="--engine processes: physics on the wall clock, zero-order hold on the "
        "latest controls, robots on their own loops, latency in ms (not repeatable)",
    )
    parser.add_argument(
        "--time-scale",
        type=float,
        default=realtime.DEFAULT_TIME_SCALE,
        metavar="S",
        help="--realtime: simulated seconds per wall second "
        f"(default {realtime.DEFAULT_TIME_SCALE:g})",
    )
    parser.add_argument(
        "--deadline",
        type=float,
        default=fleet.TICK_DEADLINE_S,
        metavar="S",
        help="--lockstep: wall seconds a robot has for its control before it is held at "
        f"zero acceleration for the tick and counted (default {fleet.TICK_DEADLINE_S:g})",
    )
    add_scenario_options(parser, "network.loss=0.2")
    parser.add_argument(
        "--record-every", type=int, default=10, metavar="N", help="keep every N-th tick (10)"
    )
    parser.add_argument("--gif", action="store_true", help="also write animation.gif")
    parser.add_argument("--quiet", action="store_true", help="no progress bar, no summary")


def main(args: argparse.Namespace) -> int:
    if args.realtime and args.engine != "processes":
        print("fluidswarm run: --realtime needs --engine processes", file=sys.stderr)
        return 2
    scn = resolve(args)
    external = {
        "connect": args.connect,
        "spawn_robots": not args.external_robots,
        "spawn_fieldsvc": not args.external_fieldsvc,
    }
    t0 = time.perf_counter()
    field = Field.from_scenario(scn)
    field_note = f"field: {field.info.source} in {time.perf_counter() - t0:.2f} s"
    with RunRecorder(args.out, scn, scn.swarm.count, args.record_every) as recorder:
        recorder.write_log(f"scenario {scn.name}, seed {scn.seed}, {scn.swarm.count} robots")
        for warning in scn.network.warnings():
            recorder.write_log(f"warning: {warning}")
            print(f"fluidswarm run: warning: {warning}", file=sys.stderr)
        recorder.write_log(field_note)
        if args.engine == "processes":
            scenario_file = args.out / "scenario.toml"  # the recorder wrote the resolved one
            if args.realtime:
                launch = realtime.launched(
                    scn,
                    field,
                    scenario_file,
                    args.out,
                    args.listen,
                    recorder.write_log,
                    time_scale=args.time_scale,
                    **external,
                )
            else:
                launch = launched(
                    scn,
                    field,
                    scenario_file,
                    args.out,
                    args.listen,
                    log=recorder.write_log,
                    deadline=args.deadline,
                    **external,
                )
        else:
            launch = contextlib.nullcontext(Engine(scn, field))
        with (
            launch as engine,
            tqdm(
                total=scn.ticks, unit="tick", disable=args.quiet, desc=scn.name, leave=False
            ) as bar,
        ):
            summary = engine.run(sink=recorder, progress=bar.update)
        recorder.write_log(
            f"{summary.ticks} ticks in {summary.wall_seconds:.2f} s "
            f"({summary.ticks_per_second:.0f} ticks/s)"
        )
        for line in fault_report(summary.ledger):
            recorder.write_log(line)
        traj = recorder.close_trajectory()
        metrics = compute_metrics(scn, field, traj["t"], traj["x"], traj["v"], events(summary))
        recorder.finish(metrics, summary.ledger)
    render_figures(args.out, scn, field, traj["t"], traj["x"], metrics, gif=args.gif)
    if not args.quiet:
        print(summary_text(scn, metrics, args.out))
        print("\n".join(fault_report(summary.ledger)))
    return 0


def fault_report(ledger: dict[str, Any]) -> list[str]:
    """What went wrong during the run, in a few lines (empty if nothing did)."""
    lines = []
    faults = ledger.get("faults", {})
    for e in faults.get("events", []):
        robots = f" robots {e['robots']}" if e["robots"] else ""
        lines.append(f"  tick {e['tick']}: {e['kind']}{robots}")
    totals = faults.get("totals", {})
    if totals.get("frozen_ticks") or totals.get("field_failures"):
        lines.append(
            f"  frozen robot-ticks {totals['frozen_ticks']}, robot-ticks without a field "
            f"answer {totals['field_failures']}"
        )
    m = ledger.get("messages", {})
    bad = m.get("controls_malformed", 0) + sum(m.get("robots_malformed", []))
    misses, late = m.get("deadline_misses", 0), m.get("controls_unexpected", 0)
    refused = m.get("controls_refused", 0) + m.get("hellos_refused", 0)
    if misses or bad or late or refused:
        lines.append(
            f"  deadline misses {misses}, malformed messages dropped {bad}, "
            f"late controls {late}, refused controls and hellos {refused}"
        )
    if lines:
        lines.insert(0, f"faults: {totals.get('alive_at_end', '?')} robots alive at the end")
    return lines


def events(summary: RunSummary) -> dict[str, Any]:
    """What the engine counted on every tick, for compute_metrics (they take precedence)."""
    alive = summary.ledger.get("faults", {}).get("robots", {}).get("alive_at_end")
    return summary.events | {
        "ticks": summary.ticks,
        "wall_seconds": summary.wall_seconds,
        "ticks_per_second": summary.ticks_per_second,
        **({} if alive is None else {"alive_at_end": alive}),
    }


def summary_text(scn: Scenario, metrics: dict[str, Any], out: Path) -> str:
    lines = [f"{scn.name}: {metrics['n_robots']} robots, {metrics['duration']:g} s -> {out}"]
    for key in SUMMARY_KEYS:
        value = metrics.get(key)
        shown = f"{value:.4g}" if isinstance(value, float) else str(value)
        lines.append(f"  {key:22s} {shown}")
    return "\n".join(lines)
