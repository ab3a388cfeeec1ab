"""The functions of the public Python API (`fluidswarm.run`, `fluidswarm.load_scenario`;
docs/api.md): the `fluidswarm run` command's run, from Python, with its result in memory.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from fluidswarm.common.errors import ScenarioError
from fluidswarm.common.scenario import Scenario, scenario_from_dict
from fluidswarm.orchestrator import loading, runner
from fluidswarm.orchestrator.engine_factory import (
    DEFAULT_DEADLINE_S,
    DEFAULT_TIME_SCALE,
    EngineSpec,
)

if TYPE_CHECKING:
    from fluidswarm.agent.controller import Controller
    from fluidswarm.common.runresult import RunResult

ScenarioLike = str | Path | Scenario | Mapping[str, Any]


def load_scenario(
    scenario: ScenarioLike,
    set: Mapping[str, Any] | None = None,
    *,
    seed: int | None = None,
    controller: type[Controller] | None = None,
    allow_unstable: bool = False,
) -> Scenario:
    """A scenario, checked and resolved as `fluidswarm run` would: a TOML file, a shipped
    scenario's name ("fig3_circle_obstacle"), a dict of its tables, or a Scenario (checked
    again with `set`). `set` overrides dotted keys ({"network.loss": 0.2,
    "controller.params.epsilon": 0.1}); `controller` is a Controller class that replaces
    the scenario's [controller] (its params still come from [controller.params]).
    ScenarioError says what is wrong, in the file's words."""
    overrides = dict(set or {})
    if seed is not None:
        overrides["seed"] = seed
    resolve = loading.resolver(controller)
    if isinstance(scenario, str | Path):
        return loading.load(
            scenario, overrides, check_cfl=not allow_unstable, controller=controller
        )
    if isinstance(scenario, Scenario):
        data, base = scenario.to_dict(), None
    elif isinstance(scenario, Mapping):
        data, base = dict(scenario), None
    else:
        raise ScenarioError(
            f"a scenario is a file, a shipped name, a dict or a Scenario, not "
            f"{type(scenario).__name__}"
        )
    from fluidswarm.common.scenario import apply_override, cfl_problem

    for key, value in overrides.items():
        apply_override(data, key, value)
    scn = scenario_from_dict(data, "<scenario>", resolve=resolve, base=base)
    if not allow_unstable and (problem := cfl_problem(scn)) is not None:
        raise ScenarioError(f"<scenario>: {problem}; pass allow_unstable=True to run it anyway")
    return scn


def run(
    scenario: ScenarioLike,
    *,
    engine: str = "inproc",
    realtime: bool = False,
    time_scale: float | str = DEFAULT_TIME_SCALE,
    deadline: float = DEFAULT_DEADLINE_S,
    set: Mapping[str, Any] | None = None,
    seed: int | None = None,
    controller: type[Controller] | None = None,
    out: str | Path | None = None,
    record_every: int = 10,
    figures: bool = True,
    allow_unstable: bool = False,
    log: Callable[[str], None] | None = None,
) -> RunResult:
    """Run a scenario and return its record in memory (times, positions, velocities,
    telemetry, metrics: fluidswarm.RunResult). Nothing is written unless `out` names a
    folder for the run record (as `fluidswarm run --out`; with `figures`, its figures).

    engine "inproc" (every robot in this process) or "processes" (one OS process per
    robot over zenoh, lock-step: the same bits; with realtime=True on the wall clock at
    `time_scale`); scenario, set, seed, controller as in load_scenario; record_every: the
    ticks between two recorded frames (the last is always kept); log(line) gets the
    run's log lines. A controller that fails raises ControllerError (its `partial` holds
    the frames so far); a scenario that cannot run, ScenarioError."""
    scn = load_scenario(
        scenario, set, seed=seed, controller=controller, allow_unstable=allow_unstable
    )
    spec = EngineSpec(engine, "realtime" if realtime else "lockstep", time_scale, deadline)
    result, _ = runner.run(
        scn,
        spec,
        None if out is None else Path(out),
        controller=controller,
        record_every=record_every,
        log=log or _warn,
        figures=figures,
    )
    return result


def _warn(line: str) -> None:
    """The default log of `run`: its warnings as Python warnings, the rest dropped."""
    if line.startswith("warning: "):
        warnings.warn(line.removeprefix("warning: "), RuntimeWarning, stacklevel=3)
