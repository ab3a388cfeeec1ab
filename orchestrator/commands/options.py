"""The scenario options of every command that runs or checks a scenario (`fluidswarm
run`, `sweep`, `deploy`, `validate`): `--set KEY=VALUE` (repeatable), `--seed`,
`--allow-unstable` and `--strict`, the help of the scenario argument (a file, or the name
of a shipped scenario), and the scenario they resolve to, with its warnings said on
stderr (orchestrator.checks)."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from fluidswarm.common.errors import ScenarioError
from fluidswarm.common.scenario import Scenario, parse_override, placed
from fluidswarm.orchestrator import loading
from fluidswarm.orchestrator.checks import Caution, scenario_warnings

SCENARIO_HELP = "scenario TOML file, or the name of a shipped scenario (e.g. fig3_circle_obstacle)"
"""The scenario argument's help (load_scenario takes a shipped scenario's name too)."""


def add_allow_unstable(parser: argparse.ArgumentParser) -> None:
    """--allow-unstable alone, for sweep, whose --set takes lists of values."""
    parser.add_argument(
        "--allow-unstable",
        action="store_true",
        help="accept a time.dt or control.period beyond the CFL limit 0.25 h / c0 of the "
        "sph controller (a warning instead of an error; the SPH integration is then "
        "unstable)",
    )


def add_strict(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--strict",
        action="store_true",
        help="make every warning about the scenario an error (exit status 2): a latency "
        "that outlives every beacon, a band the swarm cannot fill, keys the engine "
        'ignores, a step beyond the CFL limit (docs/scenarios.md, "Warnings")',
    )


def add_scenario_options(parser: argparse.ArgumentParser, example: str) -> None:
    """--seed, --set (into args.overrides) and --allow-unstable; `example` shows a --set
    in the help."""
    parser.add_argument("--seed", type=int, help="run seed (overrides the scenario's)")
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help=f"override a scenario key, e.g. --set {example} (repeatable)",
    )
    add_allow_unstable(parser)
    add_strict(parser)


def resolve(args: argparse.Namespace, realtime: bool | None = None, **fixed: Any) -> Scenario:
    """`resolve_warned` without the warnings it said."""
    return resolve_warned(args, realtime, **fixed)[0]


def resolve_warned(
    args: argparse.Namespace, realtime: bool | None = None, **fixed: Any
) -> tuple[Scenario, list[Caution]]:
    """args.scenario with the --set overrides, --seed and the `fixed` dotted keys
    (which the command sets itself, e.g. swarm.count), validated, and its warnings
    (realtime: whether the run is on the wall clock; None: not known). An error names
    the option it comes from; a time step beyond the CFL limit is one, unless
    --allow-unstable. Each warning is said on stderr at its key's line,
    or, with --strict, all of them are a ScenarioError."""
    command = f"fluidswarm {getattr(args, 'command', None) or 'run'}"
    overrides: dict[str, Any] = {}
    blame: dict[str, str] = {}
    for text in args.overrides:
        key, value = parse_override(text)
        overrides[key], blame[key] = value, f"--set {text}"
    if args.seed is not None:
        overrides["seed"], blame["seed"] = args.seed, f"--seed {args.seed}"
    for key, value in fixed.items():
        overrides[key], blame[key] = value, f"{key} = {value!r} (set by {command})"
    allow = bool(getattr(args, "allow_unstable", False))
    scn = loading.load(args.scenario, overrides, blame=blame, check_cfl=not allow)
    found = scenario_warnings(scn, realtime)
    said = [placed(args.scenario, blame, c.key, c.text) for c in found]
    if said and getattr(args, "strict", False):
        strict = "(a warning; --strict makes it an error)"
        raise ScenarioError("\n".join(f"{line} {strict}" for line in said))
    for line in said:
        print(f"{command}: warning: {line}", file=sys.stderr)
    return scn, found
