"""The scenario options that `fluidswarm run` and `fluidswarm deploy` share: `--set
KEY=VALUE` (repeatable) and `--seed`, and the scenario they resolve to."""

from __future__ import annotations

import argparse
from typing import Any

from fluidswarm.common.scenario import Scenario, load_scenario, parse_override


def add_scenario_options(parser: argparse.ArgumentParser, example: str) -> None:
    """--seed and --set (into args.overrides); `example` shows a --set in the help."""
    parser.add_argument("--seed", type=int, help="run seed (overrides the scenario's)")
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help=f"override a scenario key, e.g. --set {example} (repeatable)",
    )


def resolve(args: argparse.Namespace, **fixed: Any) -> Scenario:
    """args.scenario with the --set overrides, --seed and the `fixed` dotted keys
    (which the command sets itself, e.g. swarm.count), validated."""
    overrides = dict(parse_override(text) for text in args.overrides)
    if args.seed is not None:
        overrides["seed"] = args.seed
    return load_scenario(args.scenario, overrides | fixed)
