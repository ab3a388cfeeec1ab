"""`fluidswarm run`: run a scenario and write its run record (docs/architecture.md).

    fluidswarm run scenarios/fig3_circle_obstacle.toml --out runs/fig3
    fluidswarm run SCENARIO --out DIR --seed 7 --set network.loss=0.2 --set time.duration=40
    fluidswarm run consensus_grid --out runs/c --set controller.params.epsilon=0.2

The record directory gets the resolved scenario, the trajectory, metrics, ledger, log
and figures (orchestrator.lab.record, orchestrator.lab.figures). `--set` overrides any scenario
key (dotted, TOML value); the record shows the resolved values. The run itself is
orchestrator/runner.py's, which `fluidswarm.run` uses too.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tqdm import tqdm

from fluidswarm.common.scenario import Scenario
from fluidswarm.orchestrator import runner
from fluidswarm.orchestrator.commands.options import (
    SCENARIO_HELP,
    add_scenario_options,
    resolve_warned,
)
from fluidswarm.orchestrator.engine_factory import EngineSpec, add_engine_options, spec_from_args
from fluidswarm.orchestrator.lab.metrics import summary_rows
from fluidswarm.orchestrator.loading import controller_of
from fluidswarm.orchestrator.sim.engine import Engine
from fluidswarm.orchestrator.sim.frames import FrameSink
from fluidswarm.orchestrator.view.address import add_view_options

if TYPE_CHECKING:
    from fluidswarm.fieldsvc.electrostatic import Field


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", type=Path, help=SCENARIO_HELP)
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
    scn, cautions = resolve_warned(args, spec.realtime)
    cls = controller_of(scn)
    said = {f"warning: {c.text}" for c in cautions}  # on stderr already, at their lines

    def say(line: str) -> None:
        if line.startswith("warning: ") and line not in said:
            print(f"fluidswarm run: {line}", file=sys.stderr)

    def view(engine: Engine, field: Field | None) -> contextlib.AbstractContextManager[Any]:
        return viewed(args, spec, engine, scn, field, say)

    with tqdm(total=scn.ticks, unit="tick", disable=args.quiet, desc=scn.name, leave=False) as bar:
        result, summary = runner.run(
            scn, spec, args.out, controller=cls, record_every=args.record_every, log=say,
            progress=bar.update, view=view, gif=args.gif,
        )  # fmt: skip
    if not args.quiet:
        print(summary_text(scn, cls.headline, result.metrics, args.out))
        print("\n".join(runner.fault_report(summary.ledger)))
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
    field: Field | None,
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


def summary_text(scn: Scenario, headline: tuple, metrics: dict[str, Any], out: Path) -> str:
    """The terminal summary: the controller's headline metrics, then the general ones,
    each with its unit and meaning; then where the figures and every metric are."""
    lines = [
        f"{scn.name}: {metrics['n_robots']} robots, controller {metrics['controller']}, "
        f"{metrics['duration']:g} s -> {out}"
    ]
    # The general rows are the metric registry's (`summary` in lab/metrics.py METRICS).
    rows = [(h, "", "") if isinstance(h, str) else h for h in headline] + list(summary_rows())
    for key, unit, meaning in rows:
        value = metrics.get(key)
        shown = f"{value:.4g}" if isinstance(value, float) else str(value)
        shown += f" {unit}" if unit and value is not None else ""
        lines.append(f"  {key:24s} {shown:14s} {meaning}")
    lines.append(f"  look at {out / 'snapshots.png'}; every metric is in {out / 'metrics.json'}")
    return "\n".join(lines)
