"""A scenario as a run uses it: loaded with its controller found and its parameters
checked, and what the robots are told about it.

The scenario model (common/scenario.py) checks every key it knows; it cannot check a
controller's parameters, because it never loads a controller (the field service loads
scenarios too). A run adds that here (`resolve`, the model's `resolve` hook): the
controller is found (a shipped name, package.module:Class, or a file relative to the
scenario), its parameters are checked against its declarations and completed with their
defaults (errors in TOML words at the key's line, with "did you mean"), a controller
that uses the field needs a [pattern], and the controller's own `check` is asked. The
resolved scenario (its record's scenario.toml) names the controller by an absolute path
and lists every parameter value the run used.
"""

from __future__ import annotations

import difflib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from fluidswarm.agent import controllers
from fluidswarm.agent.controller import Controller
from fluidswarm.common import groups
from fluidswarm.common.faults import RobotEvent, Schedule, event_kind, tick_at
from fluidswarm.common.robotconfig import ControllerConfig, RobotConfig
from fluidswarm.common.scenario import Resolve, Scenario, load_scenario
from fluidswarm.common.scenario_errors import NEAR, Problem, shown
from fluidswarm.common.tomlkeys import key_text, split_key_text

PARAMS = ("controller", "params")


def resolver(cls: type[Controller] | None = None) -> Resolve:
    """The `resolve` hook of a run's scenario: its [controller], or the class `cls` given
    directly (the Python API) in its place."""

    def hook(scn: Scenario, base: Path | None) -> tuple[Scenario, list[Problem]]:
        return resolve(scn, base, cls)

    return hook


def load(
    path: str | Path,
    overrides: Mapping[str, Any] | None = None,
    *,
    blame: Mapping[str, str] | None = None,
    check_cfl: bool = False,
    controller: type[Controller] | None = None,
) -> Scenario:
    """common.scenario.load_scenario with the run's checks of the controller."""
    return load_scenario(
        path, overrides, blame=blame, check_cfl=check_cfl, resolve=resolver(controller)
    )


def resolve(
    scn: Scenario, base: Path | None, cls: type[Controller] | None = None
) -> tuple[Scenario, list[Problem]]:
    """The scenario with its controller resolved, and what is wrong with it for that
    controller (empty: nothing)."""
    settings = scn.controller
    if cls is None:
        try:
            spec = spec_in(scn, base)
            cls = controllers.load(spec)
        except controllers.ControllerLoadError as err:
            key = ("controller", "file" if settings.file is not None else "use")
            return scn, [Problem(key, f"{key_text(key)}: {err}")]
        named = settings.model_copy(update={"file": _file_text(spec)} if spec.file else {})
    else:
        spec = given_spec(cls)
        named = settings.model_copy(
            update={"use": str(spec) if not spec.file else None, "file": _file_text(spec)}
        )
    found: list[Problem] = []
    params: dict[str, Any] = {}
    if cls.adopts_layout:
        key = ("controller", "file" if settings.file is not None else "use")
        found.append(
            Problem(key, f"{key_text(key)}: the {cls.name} controller beacons in the layout of "
                    "the run's controller; give it to some robots in a [[controller.groups]] "
                    "entry, beside a controller that declares a beacon")
        )  # fmt: skip
    if cls.scenario_params(scn) is not None:
        if settings.params:
            found.append(
                Problem(
                    PARAMS,
                    f"controller.params: the {cls.name} controller takes its parameters "
                    f"from the scenario's own tables, not [controller.params] "
                    f"(docs/controllers.md); got {', '.join(sorted(settings.params))}",
                )
            )
    else:
        params, wrong = check_params(cls, settings.params)
        found += wrong
    if cls.uses_field and scn.pattern is None:
        found.append(
            Problem(
                ("pattern",),
                f"required key pattern is missing: the {cls.name} controller uses the "
                "field, which flows to the band of a [pattern]",
            )
        )
    if not cls.uses_field:
        for i, fault in enumerate(scn.faults):
            if fault.kind == "field_outage":
                found.append(
                    Problem(
                        ("faults", i),
                        f"faults[{i}]: a field_outage needs a controller that uses the field; "
                        f"{cls.name} does not (no field service runs)",
                    )
                )
    found += _survivors(scn)
    groups, wrong = _resolve_groups(scn, base, cls)
    found += wrong
    faults, wrong = _resolve_faults(scn, base, cls)
    found += wrong
    if not found:
        for key, text in cls.check(scn):
            path = split_key_text(key)
            found.append(Problem(path[0] if path else (key,), text))
    named = named.model_copy(update={"params": params, "groups": groups})
    resolved = scn.model_copy(update={"controller": named, "faults": faults})
    return resolved, found


def _resolve_groups(
    scn: Scenario, base: Path | None, run_cls: type[Controller]
) -> tuple[list[Any], list[Problem]]:
    """Each [[controller.groups]] entry with its controller found (a file made absolute)
    and its parameters checked and completed, and the problems (`_other`)."""
    out, found = [], []
    for i, g in enumerate(scn.controller.groups):
        resolved, wrong = _other(scn, base, run_cls, g, ("controller", "groups", i))
        cls = resolved[0]
        adversary = (cls is not None and cls.adopts_layout) if g.adversary is None else g.adversary
        out.append(g.model_copy(update={**resolved[1], "adversary": adversary}))
        found += wrong
    return out, found


def _resolve_faults(
    scn: Scenario, base: Path | None, run_cls: type[Controller]
) -> tuple[list[Any], list[Problem]]:
    """The faults, each compromise fault's controller resolved as a group's is."""
    out, found = [], []
    for i, f in enumerate(scn.faults):
        if f.kind != "compromise":
            out.append(f)
            continue
        (_, update), wrong = _other(scn, base, run_cls, f, ("faults", i))
        out.append(f.model_copy(update=update))
        found += wrong
    return out, found


def _other(
    scn: Scenario, base: Path | None, run_cls: type[Controller], c: Any, at: tuple
) -> tuple[tuple[type[Controller] | None, dict[str, Any]], list[Problem]]:
    """The controller `c` (a group or a compromise fault, at key `at`) names, or the
    run's if it names none, and the update that resolves `c` (its file made absolute,
    its parameters completed); the problems: a controller that does not load, bad
    parameters, a beacon or telemetry other than the run's controller's (every robot
    must read every other's beacon), the field where the run has none."""
    found: list[Problem] = []
    if c.use is None and c.file is None:
        cls, update = run_cls, {}
    else:
        try:
            spec = spec_in(scn, base, c)
            cls = controllers.load(spec)
        except controllers.ControllerLoadError as err:
            key = (*at, "file" if c.file is not None else "use")
            return (None, {}), [Problem(key, f"{key_text(key)}: {err}")]
        update = {"file": _file_text(spec)} if spec.file else {}
    params: dict[str, Any] = {}
    if cls.scenario_params(scn) is not None:
        if c.params:
            key = (*at, "params")
            text = "controller takes its parameters from the scenario's own tables"
            found.append(Problem(key, f"{key_text(key)}: the {cls.name} {text}"))
    else:
        params, wrong = check_params(cls, c.params, (*at, "params"))
        found += wrong
    for what in ("beacon", "telemetry"):
        mine, theirs = tuple(getattr(cls, what)), tuple(getattr(run_cls, what))
        if mine != theirs and not cls.adopts_layout:
            found.append(
                Problem(
                    at,
                    f"{key_text(at)}: the {cls.name} controller's {what} is "
                    f"({', '.join(mine)}) but the run's controller {run_cls.name}'s is "
                    f"({', '.join(theirs)}): every robot of a run reads every other's "
                    "beacon and is recorded alike, so the layouts must be the same",
                )
            )
    if cls.uses_field and not run_cls.uses_field:
        found.append(
            Problem(at, f"{key_text(at)}: the {cls.name} controller uses the field, the "
                    f"run's controller {run_cls.name} does not (no field is solved)")
        )  # fmt: skip
    return (cls, {**update, "params": params}), found


def _survivors(scn: Scenario) -> list[Problem]:
    """A run that ends with every robot dead has nothing to measure (its metrics are of
    the robots alive at the end): refused at the kill that leaves none."""
    alive = set(range(scn.swarm.count))
    last: RobotEvent | None = None
    for event in Schedule.from_scenario(scn).events:
        if event.tick > scn.ticks:
            break
        lives = event_kind(event).alive  # ValueError naming a kind it does not know
        if lives is False:
            alive -= set(event.robots)
            last = event
        elif lives:
            alive |= set(event.robots)
    if alive or last is None:
        return []
    kills = [i for i, f in enumerate(scn.faults) if f.kind == "kill"]
    shorthand = scn.failure.fraction > 0 and tick_at(scn.failure.at, scn.time.dt) == last.tick
    key = ("failure", "fraction") if shorthand or not kills else ("faults", kills[-1])
    return [
        Problem(
            key,
            f"{key_text(key)}: every robot is dead at the end of the run (the last of the "
            f"{scn.swarm.count} is killed at tick {last.tick} and none restarts), so there is "
            "nothing to measure; kill fewer, restart some (a restart fault) or end the run "
            "earlier (time.duration)",
        )
    ]


def spec_in(scn: Scenario, base: Path | None, c: Any = None) -> controllers.Spec:
    """Where the scenario's controller is (or `c`'s: a [[controller.groups]] entry that
    names one; a file relative to `base`, the scenario's folder; None: the working
    directory)."""
    c = c if c is not None else scn.controller
    if c.file is None:
        return controllers.Spec(c.use or controllers.DEFAULT)
    text, _, name = c.file.rpartition(":") if _has_class(c.file) else (c.file, "", "")
    path = Path(text).expanduser()
    if not path.is_absolute():
        path = (base or Path.cwd()) / path
    return controllers.Spec("", str(path.resolve()), name)


def _has_class(text: str) -> bool:
    """Whether "path.py:Class" names a class after the file."""
    head, sep, tail = text.rpartition(":")
    return bool(sep) and tail.isidentifier() and head.endswith(".py")


def _file_text(spec: controllers.Spec) -> str | None:
    if not spec.file:
        return None
    return f"{spec.file}:{spec.cls}" if spec.cls else spec.file


def given_spec(cls: type[Controller]) -> controllers.Spec:
    """The spec of a class given directly; one a robot process could not load (defined in
    a function) is still runnable in process, under its module:qualname."""
    try:
        return controllers.spec_of(cls)
    except controllers.ControllerLoadError:
        return controllers.register(cls)


def check_params(
    cls: type[Controller], given: Mapping[str, Any], at: tuple[str | int, ...] = PARAMS
) -> tuple[dict[str, Any], list[Problem]]:
    """The parameter values (defaults filled, floats for float parameters) and the
    problems, each at its key (`at`.NAME: controller.params.NAME, or a group's)."""
    found = []
    for key in sorted(set(given) - set(cls.params)):
        near = difflib.get_close_matches(key, list(cls.params), n=1, cutoff=NEAR)
        text = f"unknown key {key_text((*at, key))}"
        if near:
            text += f" (did you mean {key_text((*at, near[0]))}?)"
        else:
            known = ", ".join(cls.params) or "none"
            text += f": the {cls.name} controller's parameters are {known}"
        found.append(Problem((*at, key), text))
    values = {}
    for key, p in cls.params.items():
        value = given.get(key, p.default)
        problem = p.problem(value)
        if problem is not None:
            path = (*at, key)
            what = p.words()
            found.append(Problem(path, f"{key_text(path)} must be {what}, got {shown(value)}"))
            continue
        values[key] = float(value) if p.kind is float else value
    return values, found


def controller_of(scn: Scenario) -> type[Controller]:
    """The controller class of a resolved scenario (loaded once per process)."""
    return controllers.load(spec_in(scn, None))


def params_of(scn: Scenario, cls: type[Controller] | None = None) -> dict[str, Any]:
    """The parameter values the robots of a resolved scenario get."""
    cls = cls or controller_of(scn)
    own = cls.scenario_params(scn)
    return dict(scn.controller.params) if own is None else own


def slot_controllers(
    scn: Scenario, cls: type[Controller] | None = None
) -> list[tuple[type[Controller], dict[str, Any]]]:
    """Each slot's controller and parameters in a resolved scenario: the run's (`cls`,
    default the scenario's), or its [[controller.groups]] entry's."""
    run_cls = cls or controller_of(scn)
    run = (run_cls, params_of(scn, run_cls))
    chosen = [
        (run_cls, dict(g.params) or run[1]) if g.use is None and g.file is None else _named(scn, g)
        for g in scn.controller.groups
    ]
    return [run if k == groups.BASE else chosen[k] for k in groups.group_of(scn)]


def compromise_controllers(scn: Scenario) -> dict[int, tuple[type[Controller], dict[str, Any]]]:
    """The controller and parameters of each compromise fault, by its index in [[faults]]."""
    return {i: _named(scn, f) for i, f in enumerate(scn.faults) if f.kind == "compromise"}


def _named(scn: Scenario, c: Any) -> tuple[type[Controller], dict[str, Any]]:
    """The controller a resolved group or compromise fault `c` names, and its parameters."""
    cls = controllers.load(spec_in(scn, None, c))
    own = cls.scenario_params(scn)
    return cls, dict(c.params) if own is None else own


def compromise_programs(scn: Scenario) -> dict[int, int]:
    """The program (common.messages.Switch) each compromise fault switches robots to, by
    its index in [[faults]]: 1, 2, ... in [[faults]] order, as `RobotConfig.alternates`."""
    found = [i for i, f in enumerate(scn.faults) if f.kind == "compromise"]
    return {i: k + 1 for k, i in enumerate(found)}


def robot_configs(scn: Scenario) -> list[RobotConfig]:
    """What each robot of a resolved scenario is told (its assignment's config), by slot:
    for a robot process, its controller must be loadable there (ControllerLoadError if
    not). Robots of one controller and parameters share one config."""
    made: dict[tuple[int, int], RobotConfig] = {}
    told = _Telling(scn)
    out = []
    for cls, params in slot_controllers(scn):
        key = (id(cls), id(params))
        if key not in made:
            made[key] = told.config(cls, params)
        out.append(made[key])
    return out


class _Telling:
    """What every assignment of a run shares: the run's layout, the controllers its
    compromise faults switch robots to, and what an adversary is told of the honest
    controller."""

    def __init__(self, scn: Scenario) -> None:
        self.scn = scn
        run_cls = controller_of(scn)
        self.layout = (tuple(run_cls.beacon), tuple(run_cls.telemetry))
        self.honest = robot_config(scn).controller
        switched = compromise_controllers(scn)
        self.alternates = tuple(self._controller(*switched[i]) for i in sorted(switched))
        self.adopting = any(cls.adopts_layout for cls, _ in switched.values())

    def _controller(self, cls: type[Controller], params: dict[str, Any]) -> ControllerConfig:
        spec = controllers.spec_of(cls)
        return ControllerConfig.of(cls, spec, controllers.source_hash(cls), params, self.layout)

    def config(self, cls: type[Controller], params: dict[str, Any]) -> RobotConfig:
        honest = self.honest if cls.adopts_layout or self.adopting else None
        return RobotConfig.from_scenario(
            self.scn, self._controller(cls, params), honest, self.alternates
        )


def robot_config(scn: Scenario) -> RobotConfig:
    """What a robot that runs the run's own controller is told."""
    cls = controller_of(scn)
    spec = controllers.spec_of(cls)
    controller = ControllerConfig.of(cls, spec, controllers.source_hash(cls), params_of(scn, cls))
    return RobotConfig.from_scenario(scn, controller)
