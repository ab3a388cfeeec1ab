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
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from tqdm import tqdm

from fluidswarm.common.scenario import Scenario
from fluidswarm.fieldsvc.field import Field
from fluidswarm.orchestrator.commands.options import add_scenario_options, resolve
from fluidswarm.orchestrator.engines import (
    EngineSpec,
    add_engine_options,
    open_engine,
    spec_from_args,
)
from fluidswarm.orchestrator.lab.figures import render_figures
from fluidswarm.orchestrator.lab.metrics import compute_metrics
from fluidswarm.orchestrator.lab.record import RunRecorder
from fluidswarm.orchestrator.lab.states import robot_states
from fluidswarm.orchestrator.sim.engine import Engine, FrameSink, RunSummary, Tee
from fluidswarm.orchestrator.view.address import add_view_options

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
    add_engine_options(parser)
    add_scenario_options(parser, "network.loss=0.2")
    parser.add_argument(
        "--record-every", type=int, default=10, metavar="N", help="keep every N-th tick (10)"
    )
    parser.add_argument("--gif", action="store_true", help="also write animation.gif")
    add_run_view_options(parser)
    parser.add_argument("--quiet", action="store_true", help="no progress bar, no summary")


def main(args: argparse.Namespace) -> int:
    spec = spec_from_args(args)
    scn = resolve(args)
    t0 = time.perf_counter()
    field = Field.from_scenario(scn)
    field_note = f"field: {field.info.source} in {time.perf_counter() - t0:.2f} s"
    with RunRecorder(args.out, scn, scn.swarm.count, args.record_every) as recorder:
        recorder.write_log(f"scenario {scn.name}, seed {scn.seed}, {scn.swarm.count} robots")
        for warning in scn.network.warnings():
            recorder.write_log(f"warning: {warning}")
            print(f"fluidswarm run: warning: {warning}", file=sys.stderr)
        recorder.write_log(field_note)
        scenario_file = args.out / "scenario.toml"  # the recorder wrote the resolved one
        with (
            open_engine(spec, scn, field, args.out, scenario_file, recorder.write_log) as engine,
            viewed(args, spec, engine, scn, field, recorder.write_log) as view,
            tqdm(
                total=scn.ticks, unit="tick", disable=args.quiet, desc=scn.name, leave=False
            ) as bar,
        ):
            sink = recorder if view is None else Tee(recorder, view)
            summary = engine.run(sink=sink, progress=bar.update)
        recorder.write_log(
            f"{summary.ticks} ticks in {summary.wall_seconds:.2f} s "
            f"({summary.ticks_per_second:.0f} ticks/s)"
        )
        for line in fault_report(summary.ledger):
            recorder.write_log(line)
        if (lag := behind(summary.ledger)) is not None:
            recorder.write_log(f"warning: {lag}")
            print(f"fluidswarm run: warning: {lag}", file=sys.stderr)
        traj = recorder.close_trajectory()
        metrics = compute_metrics(scn, field, traj["t"], traj["x"], traj["v"], events(summary))
        recorder.finish(metrics, summary.ledger)
    states = robot_states(scn, summary.ledger, traj["tick"], traj["x"])
    render_figures(args.out, scn, field, traj["t"], traj["x"], metrics, args.gif, states)
    if not args.quiet:
        print(summary_text(scn, metrics, args.out))
        print("\n".join(fault_report(summary.ledger)))
    return 0


def add_run_view_options(parser: argparse.ArgumentParser) -> None:
    add_view_options(parser, "any engine")
    parser.add_argument(
        "--view-wait", type=float, default=0.0, metavar="S",
        help="--view: wait up to S wall seconds for a browser tab before the run starts",
    )  # fmt: skip


@contextlib.contextmanager
def viewed(
    args: argparse.Namespace,
    spec: EngineSpec,
    engine: Engine,
    scn: Scenario,
    field: Field,
    log: Callable[[str], None],
) -> Iterator[FrameSink | None]:
    """The live view's FrameSink: with --view, served here; an emulation publishes frames
    for `fluidswarm view --connect` and `fluidswarm deploy --view` even without (no cost
    while nobody asks)."""
    if args.view is None and spec.engine != "processes":
        yield None
        return
    from fluidswarm.orchestrator.view import live

    def say(line: str) -> None:
        log(line)
        if not args.quiet or args.view is not None:
            print(f"fluidswarm run: {line}", file=sys.stderr)

    if args.view is None:
        with live.published(engine, scn, field) as publisher:
            yield publisher
    else:
        with live.attached(engine, scn, field, args.view_host, args.view, args.view_wait, say) as (
            publisher,
            _,
        ):
            yield publisher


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


def behind(ledger: dict[str, Any]) -> str | None:
    """What to warn of when real-time robots did not keep up with the world (None if they
    did, or the run was not real time)."""
    k = ledger.get("keeping_up")
    if k is None or k["ok"]:
        return None
    return (
        f"the robots did not keep up with the world: {k['reason']}; the run is not what "
        "the scenario describes (try a smaller --time-scale, or --time-scale auto)"
    )


def events(summary: RunSummary) -> dict[str, Any]:
    """What the engine counted on every tick, for compute_metrics (they take precedence)."""
    alive = summary.ledger.get("faults", {}).get("robots", {}).get("alive_at_end")
    keeping_up = summary.ledger.get("keeping_up")
    if keeping_up is not None:
        realtime = {
            "realtime_kept_up": keeping_up["ok"],
            "control_age_p95_periods": keeping_up["control_age_p95_periods"],
        }
    else:
        realtime = {}
    return (
        summary.events
        | realtime
        | {
            "ticks": summary.ticks,
            "wall_seconds": summary.wall_seconds,
            "ticks_per_second": summary.ticks_per_second,
            **({} if alive is None else {"alive_at_end": alive}),
        }
    )


def summary_text(scn: Scenario, metrics: dict[str, Any], out: Path) -> str:
    lines = [f"{scn.name}: {metrics['n_robots']} robots, {metrics['duration']:g} s -> {out}"]
    for key in SUMMARY_KEYS:
        value = metrics.get(key)
        shown = f"{value:.4g}" if isinstance(value, float) else str(value)
        lines.append(f"  {key:22s} {shown}")
    return "\n".join(lines)
