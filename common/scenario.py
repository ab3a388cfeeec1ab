"""The scenario model: what a TOML scenario file may say, its defaults and its validation.

Units: lengths in metres (the paper's h is the unit of everything spatial), times in
seconds, densities in kg/m^2 (2-D), angles in degrees. Coordinates are the world frame
of the scenario file: x to the right, y up.

Every default is the one in docs/model.md. Defaults that depend on
other keys (mass, max_depth, eta, comm_range, mesh_size) are filled in by the model
validators, so a loaded `Scenario` is always fully resolved and `to_toml()` writes
every value that was used.

A scenario that cannot be used raises ScenarioError (common.errors), said in the
file's words (common.scenario_errors) and located at its line (common.tomlkeys) or at
the `--set` option that caused it.
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, ClassVar, Literal, get_args

import tomli_w
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from fluidswarm.common import tomlkeys, tomlwrite
from fluidswarm.common.errors import ScenarioError  # re-exported: the one error type
from fluidswarm.common.scenario_errors import Problem, problems, shown

if TYPE_CHECKING:
    from fluidswarm.common.faults import Placement

__all__ = ["Scenario", "ScenarioError", "load_scenario", "parse_override", "scenario_from_dict"]

Point = tuple[float, float]
PositiveFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegFloat = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Probability = Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)]
FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
FinitePoint = tuple[FiniteFloat, FiniteFloat]

CFL_NUMBER = 0.25
"""The time step's limit in units of h / c0 (docs/scenarios.md, [time])."""
CFL_KEYS = (
    "time.dt",
    "control.period",
    "sph.h",
    "sph.g",
    "sph.max_depth",
    "control.c1",
    "control.c2",
)
"""The keys the CFL limit depends on (c0 derives from c1, c2 and g when max_depth is
not given)."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Mover(_Model):
    """A moving obstacle: a polygon (m, relative to its reference point) whose reference
    point goes along `waypoints` at `speed` (m/s) from `start` (s; it waits at the first
    waypoint before), stopping at the last one, or with `loop` going on round the closed
    path for ever. It is in the world (solid) and in sensing, not in the field."""

    polygon: list[FinitePoint] = Field(min_length=3)
    waypoints: list[FinitePoint] = Field(min_length=2)
    speed: PositiveFloat
    loop: bool = False
    start: NonNegFloat = 0.0


class Domain(_Model):
    """The world: an outer polygon (walls), polygonal obstacles (grown by safety_margin
    for the field), and moving obstacles (in the field where they are, unless
    `field.movers` is false: common/fieldversions.py)."""

    outer: list[FinitePoint] = Field(min_length=3)
    obstacles: list[Annotated[list[FinitePoint], Field(min_length=3)]] = []
    safety_margin: NonNegFloat = 0.0
    movers: list[Mover] = []


class CirclePattern(_Model):
    kind: Literal["circle"]
    center: FinitePoint
    radius: PositiveFloat
    band: PositiveFloat = 1.0
    interior_max: FinitePoint | None = None
    resolution: int = Field(256, ge=16, description="polyline vertices approximating the circle")


class StarPattern(_Model):
    kind: Literal["star"]
    center: FinitePoint
    outer_radius: PositiveFloat
    inner_radius: PositiveFloat
    points: int = Field(5, ge=3)
    rotation_deg: FiniteFloat = 90.0
    band: PositiveFloat = 1.0
    interior_max: FinitePoint | None = None

    @model_validator(mode="after")
    def _radii(self) -> StarPattern:
        if self.inner_radius >= self.outer_radius:
            raise ValueError("inner_radius must be smaller than outer_radius")
        return self


class PolylinePattern(_Model):
    kind: Literal["polyline"]
    points: list[FinitePoint] = Field(min_length=2)
    closed: bool = False
    band: PositiveFloat = 1.0
    interior_max: FinitePoint | None = None

    @model_validator(mode="after")
    def _closed_needs_three(self) -> PolylinePattern:
        if self.closed and len(self.points) < 3:
            raise ValueError("points: a closed polyline (closed = true) needs at least 3 points")
        return self


Pattern = Annotated[CirclePattern | StarPattern | PolylinePattern, Field(discriminator="kind")]


class GridStart(_Model):
    kind: Literal["grid"]
    origin: FinitePoint
    rows: int = Field(ge=1)
    cols: int = Field(ge=1)
    spacing: PositiveFloat = 1.0


class PointsStart(_Model):
    kind: Literal["points"]
    points: list[FinitePoint] = Field(min_length=1)


class RandomStart(_Model):
    kind: Literal["random"]
    region: tuple[FinitePoint, FinitePoint]
    min_separation: NonNegFloat = 0.0

    @model_validator(mode="after")
    def _ordered(self) -> RandomStart:
        (x0, y0), (x1, y1) = self.region
        if not (x1 > x0 and y1 > y0):
            raise ValueError("region must be [[x0, y0], [x1, y1]] with x1 > x0 and y1 > y0")
        return self


Start = Annotated[GridStart | PointsStart | RandomStart, Field(discriminator="kind")]


class Swarm(_Model):
    count: int = Field(ge=1)
    start: Start
    radius: NonNegFloat = 0.0  # m, each robot a disc of this radius; 0: points


MASS_FACTOR = 1.5
"""The default robot mass in rho0 h^2: rest spacing d0 = sqrt(1.5) h = 1.22 h, with which
the swarm fills its curve (docs/model.md, "Calibration")."""


class SPH(_Model):
    """SPH constants, eqs. (2)-(8). None means 'derive from the other keys'."""

    h: PositiveFloat = 1.0
    mass: PositiveFloat | None = None  # default 1.5 rho0 h^2 (d0 = 1.22 h), docs/model.md
    rho0: PositiveFloat = 1000.0
    gamma: PositiveFloat = 7.0
    g: PositiveFloat = 9.81
    max_depth: PositiveFloat | None = None  # default (c1/c2)^2 / (2 g): c0 = 10 v_max
    alpha: NonNegFloat = 1.0
    beta: NonNegFloat = 1.0
    eta: PositiveFloat | None = None  # default 0.1 h
    density: Literal["summation", "continuity"] = "summation"  # A1
    sound_speed: Literal["per_robot", "constant"] = "per_robot"  # A2
    clip_negative_pressure: bool = True  # A3: no cohesion, docs/model.md


class Control(_Model):
    """Control law (10)-(12): u = k a_SPH + c1 E/|E| - c2 v. A6."""

    c1: PositiveFloat = 1.0
    c2: PositiveFloat = 1.0
    k: PositiveFloat = 1.0
    comm_range: PositiveFloat | None = None  # default 2 h
    max_speed: PositiveFloat | None = None  # optional actuator limits (physics)
    max_accel: PositiveFloat | None = None
    period: PositiveFloat | None = None  # s, a multiple of time.dt; default time.dt
    # Real time: each robot's states at its own phase of the period, or all at once.
    phases: Literal["spread", "together"] = "spread"
    repulsion_distance: PositiveFloat = 0.75  # h: sensed bodies repel closer than this (13)
    repulsion_strength: PositiveFloat | None = None  # m^2/s^2, D of (13); default (c1/c2)^2


class Time(_Model):
    dt: PositiveFloat = 0.01
    duration: PositiveFloat = 60.0


class FieldSettings(_Model):
    mesh_size: PositiveFloat | None = None  # default h / 2 (target edge length)
    order: Literal[1, 2] = 2
    grid_spacing: PositiveFloat | None = None  # sampler grid; default h / 20
    query: Literal["tile", "point"] = "tile"  # how robots ask the field service
    movers: bool = True  # solve the field with the movers in it (common/fieldversions.py)
    mover_spacing: PositiveFloat | None = None  # m between two mover fields; default h / 2


class Burst(_Model):
    p_good_to_bad: Probability = 0.0
    p_bad_to_good: Probability = 1.0
    loss_bad: Probability = 1.0


class Network(_Model):
    """The emulated radio. All draws come from keyed streams (common.streams)."""

    loss: Probability = 0.0
    burst: Burst | None = None
    latency: int = Field(0, ge=0)
    jitter: int = Field(0, ge=0)
    max_beacon_age: int = Field(5, ge=1)
    latency_ms: NonNegFloat = 0.0  # realtime mode only: wall-clock delivery delay
    jitter_ms: NonNegFloat = 0.0  # realtime mode only: delay + U[-jitter, jitter] ms

    def warnings(self) -> list[str]:
        """What makes the lock-step radio useless although the values are valid.

        A beacon sent at tick k is released at k + 1 + delay and forgotten once older than
        max_beacon_age ticks, i.e. at once if delay >= max_beacon_age: with
        latency - jitter >= max_beacon_age no beacon is ever heard (the robots are deaf,
        ignore each other and pile up, docs/robustness.md), and above latency + jitter
        >= max_beacon_age some are lost that way."""
        if self.latency - self.jitter >= self.max_beacon_age:
            return [
                f"network.latency {self.latency} (jitter {self.jitter}) >= "
                f"network.max_beacon_age {self.max_beacon_age}: every beacon is forgotten "
                "as it is released, the robots hear nothing"
            ]
        if self.latency + self.jitter >= self.max_beacon_age:
            return [
                f"network.latency + jitter {self.latency + self.jitter} >= "
                f"network.max_beacon_age {self.max_beacon_age}: the later beacons are "
                "forgotten as they are released"
            ]
        return []


class Sensing(_Model):
    """What a robot senses: its own state with localisation noise (Gaussian, per axis,
    drawn from keyed streams: seed, tick, robot), and, within `range` of it, the bodies
    around it (other robots, points of the walls and obstacles) as positions with the same
    position noise (docs/model.md, "(13) Sensed bodies")."""

    position_noise: NonNegFloat = 0.0  # m, standard deviation of each sensed coordinate
    velocity_noise: NonNegFloat = 0.0  # m/s, standard deviation of each sensed component
    range: NonNegFloat = 0.0  # m, bodies sensed within this distance; 0: none (off)
    boundary_spacing: PositiveFloat = 0.5  # h, spacing of the sensed points of the walls


class Failure(_Model):
    """A fraction of the swarm killed at one time: a sweepable shorthand for a kill fault
    whose robots are picked by keyed draws (common.faults)."""

    fraction: Probability = 0.0
    at: NonNegFloat = 0.0  # s, simulated


class _Fault(_Model):
    """A fault kind (a variant of `[[faults]]`, common.faults.FaultKind): its keys, and
    how it goes into the schedule (`schedule`: the robot events, freezes, outages, zones
    or cuts it makes, through common.faults.Placement). `realtime`: whether real time applies it
    (orchestrator.emulation.realtime_robots.check_faults refuses the others). A new kind is one
    more class here, in `Fault`, and a row of docs/scenarios.md; a robot event of a new
    kind also needs its action in the engine (orchestrator/sim/engine.py, `Engine.actions`)
    and in the `Robots` if it acts on processes."""

    at: NonNegFloat  # s, simulated: the fault acts from the first tick at or after it
    realtime: ClassVar[bool] = False


class _Robots(_Fault):
    """A fault on some robots: `robots` (slots) or a `fraction` of the swarm, picked by
    keyed draws from the seed (common.faults.pick), never both."""

    robots: list[Annotated[int, Field(ge=0)]] = []
    fraction: Probability | None = None

    @model_validator(mode="after")
    def _one_selection(self) -> _Robots:
        if bool(self.robots) == (self.fraction is not None):
            raise ValueError("give exactly one of robots = [slots] or fraction")
        return self


class KillFault(_Robots):
    """The robots' processes die at `at` (SIGKILL); they stop where they are."""

    kind: Literal["kill"]
    realtime: ClassVar[bool] = True

    def schedule(self, place: Placement) -> None:
        place.event(self.at, "kill", place.slots(self))


class RestartFault(_Robots):
    """The robots (dead or alive) come back at `at` with empty state and rejoin."""

    kind: Literal["restart"]

    def schedule(self, place: Placement) -> None:
        place.event(self.at, "restart", place.slots(self))


class FreezeFault(_Robots):
    """The robots compute and send nothing for `duration` s (held at zero acceleration)."""

    kind: Literal["freeze"]
    duration: PositiveFloat

    def schedule(self, place: Placement) -> None:
        place.freeze(self.at, self.duration, place.robots(self))


class CompromiseFault(_Robots):
    """The robots switch to another controller at `at` (an adversary's, with its
    `params`), and back to the run's at `until` (s; default: never): as a robot whose
    software is replaced, each time with empty memory, keeping its slot, position and
    velocity (docs/scenarios.md, "Faults")."""

    kind: Literal["compromise"]
    realtime: ClassVar[bool] = True
    until: PositiveFloat | None = None
    use: str | None = Field(None, min_length=1)
    file: str | None = Field(None, min_length=1)
    params: dict[str, Any] = {}

    def schedule(self, place: Placement) -> None:
        slots = place.slots(self)
        place.event(self.at, "compromise", slots, place.index)
        if self.until is not None:
            place.event(self.until, "restore", slots, place.index)

    @model_validator(mode="after")
    def _a_controller(self) -> CompromiseFault:
        if (self.use is None) == (self.file is None):
            raise ValueError("give the controller the robots switch to: use or file, one of them")
        if self.until is not None and self.until <= self.at:
            raise ValueError(f"until ({self.until:g} s) must be after at ({self.at:g} s)")
        return self


class FieldOutageFault(_Fault):
    """The field service is down for `duration` s; robots keep their last direction."""

    kind: Literal["field_outage"]
    duration: PositiveFloat

    def schedule(self, place: Placement) -> None:
        place.outage(self.at, self.duration)


class ChannelFault(_Fault):
    """From `at` for `duration` s (default: to the end), links with an end in `region`
    ([[x0, y0], [x1, y1]], default everywhere) get this loss, latency, jitter."""

    kind: Literal["channel"]
    duration: PositiveFloat | None = None
    region: tuple[FinitePoint, FinitePoint] | None = None
    loss: Probability | None = None
    latency: int | None = Field(None, ge=0)
    jitter: int | None = Field(None, ge=0)

    def schedule(self, place: Placement) -> None:
        place.zone(self.at, self.duration, self.region, self.loss, self.latency, self.jitter)

    @model_validator(mode="after")
    def _changes_something(self) -> ChannelFault:
        if self.loss is None and self.latency is None and self.jitter is None:
            raise ValueError("a channel fault sets at least one of loss, latency, jitter")
        if self.region is not None:
            (x0, y0), (x1, y1) = self.region
            if not (x1 > x0 and y1 > y0):
                raise ValueError("region must be [[x0, y0], [x1, y1]] with x1 > x0 and y1 > y0")
        return self


class PartitionFault(_Fault):
    """From `at` for `duration` s (default: to the end), no beacon crosses the segment
    `line` = [[x0, y0], [x1, y1]] (a wall in the radio, not in the world)."""

    kind: Literal["partition"]
    duration: PositiveFloat | None = None
    line: tuple[FinitePoint, FinitePoint]

    def schedule(self, place: Placement) -> None:
        place.cut(self.at, self.duration, self.line)

    @model_validator(mode="after")
    def _a_segment(self) -> PartitionFault:
        if self.line[0] == self.line[1]:
            raise ValueError("line needs two different end points")
        return self


Fault = Annotated[
    KillFault
    | RestartFault
    | FreezeFault
    | CompromiseFault
    | FieldOutageFault
    | ChannelFault
    | PartitionFault,
    Field(discriminator="kind"),
]
FAULT_TYPES: tuple[type[_Fault], ...] = get_args(get_args(Fault)[0])
"""The fault kinds, each a class (in the order of docs/scenarios.md's table)."""


def kind_of(variant: type[_Model]) -> str:
    """The tag of a variant of a tagged table: the value its `kind` must have."""
    (tag,) = get_args(variant.model_fields["kind"].annotation)
    return tag


def fault_kinds(realtime: bool = False) -> tuple[str, ...]:
    """The kinds of `[[faults]]` (realtime: only those real time applies), from the
    model."""
    return tuple(kind_of(f) for f in FAULT_TYPES if f.realtime or not realtime)


class ControllerGroup(_Model):
    """Some robots run another controller, or the run's with other parameters
    (docs/scenarios.md, `[[controller.groups]]`): `slots` (those robots) or `count` (that
    many, picked by keyed draws from the slots no group names, common.groups), `use` or
    `file` (default: the run's controller) and `params`. `name` labels the group in the
    record (default the controller's name); `adversary`: whether its robots are drawn and
    counted apart from the honest ones (default: whether its controller adopts the run's
    layout, as the shipped adversaries do; resolved by a run)."""

    name: str | None = Field(None, min_length=1, pattern=r"^[A-Za-z0-9_\-]+$")
    slots: list[Annotated[int, Field(ge=0)]] = []
    count: int | None = Field(None, ge=0)
    use: str | None = Field(None, min_length=1)
    file: str | None = Field(None, min_length=1)
    params: dict[str, Any] = {}
    adversary: bool | None = None

    @model_validator(mode="after")
    def _one_selection(self) -> ControllerGroup:
        if bool(self.slots) == (self.count is not None):
            raise ValueError("give exactly one of slots = [slots] or count")
        if self.use is not None and self.file is not None:
            raise ValueError("give either use or file, not both")
        if len(set(self.slots)) != len(self.slots):
            twice = next(s for s in self.slots if self.slots.count(s) > 1)
            raise ValueError(f"slots: slot {twice} is named twice")
        return self


class ControllerSettings(_Model):
    """Which controller the robots run (docs/controllers.md): `use` a shipped name ("sph",
    the paper's law and the default; "flocking"; "consensus") or "package.module:Class";
    or `file`, a Python file (relative to the scenario's folder) that defines one
    controller ("path.py:Class" to pick one of several). `params` are its parameters,
    checked against what the controller declares when a run loads the scenario."""

    use: str | None = Field(None, min_length=1)
    file: str | None = Field(None, min_length=1)
    params: dict[str, Any] = {}
    groups: list[ControllerGroup] = []

    @model_validator(mode="after")
    def _one_source(self) -> ControllerSettings:
        if self.use is not None and self.file is not None:
            raise ValueError("give either use or file, not both")
        return self

    @property
    def is_sph(self) -> bool:
        """Whether the robots run the paper's law (the default)."""
        return self.file is None and self.use in (None, "sph")


class Scenario(_Model):
    name: str = Field(min_length=1, pattern=r"^[A-Za-z0-9_\-]+$")
    seed: int = Field(0, ge=0, lt=2**63)
    controller: ControllerSettings = ControllerSettings()
    domain: Domain
    pattern: Pattern | None = None
    swarm: Swarm
    sph: SPH = SPH()
    control: Control = Control()
    time: Time = Time()
    field: FieldSettings = FieldSettings()
    network: Network = Network()
    sensing: Sensing = Sensing()
    failure: Failure = Failure()
    faults: list[Fault] = []

    @model_validator(mode="after")
    def _derive_defaults(self) -> Scenario:
        sph, ctl, fld = self.sph, self.control, self.field
        h = sph.h
        v_max = ctl.c1 / ctl.c2
        sph = sph.model_copy(
            update={
                "mass": sph.mass if sph.mass is not None else MASS_FACTOR * sph.rho0 * h * h,
                "max_depth": sph.max_depth
                if sph.max_depth is not None
                else v_max * v_max / (2.0 * sph.g),
                "eta": sph.eta if sph.eta is not None else 0.1 * h,
            }
        )
        dt = self.time.dt
        ctl = ctl.model_copy(
            update={
                "comm_range": ctl.comm_range if ctl.comm_range is not None else 2.0 * h,
                "period": ctl.period if ctl.period is not None else dt,
                "repulsion_strength": ctl.repulsion_strength
                if ctl.repulsion_strength is not None
                else v_max * v_max,
            }
        )
        steps = round(ctl.period / dt)
        if steps < 1 or abs(steps * dt - ctl.period) > 1e-9 * ctl.period:
            raise ValueError(
                f"control.period ({ctl.period} s) must be a positive multiple of time.dt ({dt} s)"
            )
        if self.network.max_beacon_age < steps:
            raise ValueError(
                f"network.max_beacon_age ({self.network.max_beacon_age} ticks) is shorter than "
                f"control.period ({steps} ticks): every beacon would be forgotten before the "
                "next control step"
            )
        fld = fld.model_copy(
            update={
                "mesh_size": fld.mesh_size if fld.mesh_size is not None else 0.5 * h,
                "grid_spacing": fld.grid_spacing if fld.grid_spacing is not None else h / 20.0,
            }
        )
        _check_groups(self.controller.groups, self.swarm.count)
        for i, fault in enumerate(self.faults):
            if fault.kind == "compromise" and fault.at >= self.time.duration:
                raise ValueError(
                    f"faults[{i}].at: {fault.at:g} s is not inside the run (time.duration = "
                    f"{self.time.duration:g} s): the robots would never switch"
                )
        for i, fault in enumerate(self.faults):
            bad = [r for r in getattr(fault, "robots", []) if r >= self.swarm.count]
            if bad:
                raise ValueError(
                    f"faults[{i}].robots: slot {bad[0]} does not exist "
                    f"(swarm.count = {self.swarm.count}, slots 0..{self.swarm.count - 1})"
                )
        object.__setattr__(self, "sph", sph)
        object.__setattr__(self, "control", ctl)
        object.__setattr__(self, "field", fld)
        # Geometry checks need shapely; imported here to keep the model importable cheaply.
        from fluidswarm.common.geometry import validate_geometry

        validate_geometry(self)
        return self

    @property
    def ticks(self) -> int:
        return math.ceil(self.time.duration / self.time.dt - 1e-9)

    @property
    def period_ticks(self) -> int:
        """The control period in ticks: robots compute at ticks 0, P, 2P, ..."""
        assert self.control.period is not None  # resolved by the validator
        return round(self.control.period / self.time.dt)

    @property
    def sound_speed0(self) -> float:
        """c0 = sqrt(200 g H), eq. (6)-(7)."""
        return math.sqrt(200.0 * self.sph.g * self.sph.max_depth)

    @property
    def dt_limit(self) -> float:
        """The CFL limit of the time step: 0.25 h / c0 (s)."""
        return CFL_NUMBER * self.sph.h / self.sound_speed0

    @property
    def rest_spacing(self) -> float:
        """d0 = sqrt(m / rho0): the lattice spacing at which the fluid is at rest
        density (m), docs/scenarios.md "Band capacity"."""
        return math.sqrt(self.sph.mass / self.sph.rho0)

    def to_dict(self) -> dict[str, Any]:
        return self.model_dump(mode="json", exclude_none=True)

    def to_toml(self) -> str:
        return tomlwrite.dumps(self.to_dict())


def _check_groups(groups: list[ControllerGroup], n: int) -> None:
    """ValueError naming the key: slots outside the swarm, a slot in two groups, more
    robots counted than the groups leave."""
    owner: dict[int, int] = {}
    for i, g in enumerate(groups):
        for s in g.slots:
            if s >= n:
                raise ValueError(
                    f"controller.groups[{i}].slots: slot {s} does not exist "
                    f"(swarm.count = {n}, slots 0..{n - 1})"
                )
            if s in owner:
                raise ValueError(
                    f"controller.groups[{i}].slots: slot {s} is already in "
                    f"controller.groups[{owner[s]}]: a robot runs one controller"
                )
            owner[s] = i
    counted = sum(g.count or 0 for g in groups)
    if counted > n - len(owner):
        last = max(i for i, g in enumerate(groups) if g.count is not None)
        raise ValueError(
            f"controller.groups[{last}].count: the groups count {counted} robots but only "
            f"{n - len(owner)} of swarm.count = {n} are in no group's slots"
        )


def cfl_problem(scn: Scenario) -> str | None:
    """What is wrong with a time step beyond the CFL limit, or None if it is within (or
    the controller is not the SPH fluid, whose pressure waves the limit is about).
    The step that matters is the control period (the robots' forces change only that
    often; it is dt by default). (Not a model check: the physics tests integrate single
    robots at large steps, and a run may take one knowingly with --allow-unstable.)"""
    if not scn.controller.is_sph:
        return None
    limit = scn.dt_limit
    period = scn.control.period or scn.time.dt
    step = max(scn.time.dt, period)
    if step <= limit * (1.0 + 1e-9):  # the documented limit itself is allowed
        return None
    key = "time.dt" if step == scn.time.dt else "control.period"
    return (
        f"{key} = {step:g} s exceeds the CFL limit {CFL_NUMBER:g} h / c0 = "
        f"{limit:.4g} s (h = {scn.sph.h:g} m, c0 = sqrt(200 g max_depth) = "
        f"{scn.sound_speed0:.4g} m/s): the SPH pressure waves outrun the step and the "
        "fluid rings or blows up"
    )


Resolve = Callable[["Scenario", "Path | None"], "tuple[Scenario, list[Problem]]"]
"""What a run adds to a scenario's validation (orchestrator/loading.py): its controller
found and its parameters checked, relative paths made absolute from the scenario's
folder (None: the working directory); the resolved scenario and its problems. The
scenario model itself cannot load a controller: the field service loads scenarios too."""


def scenario_from_dict(
    data: dict[str, Any],
    source: str = "<scenario>",
    *,
    resolve: Resolve | None = None,
    base: Path | None = None,
) -> Scenario:
    """Validate a scenario given as a dict; errors are said at `source` (no lines)."""
    try:
        scn = Scenario.model_validate(data)
    except ValidationError as err:
        found = problems(err.errors(), Scenario, data)
        raise ScenarioError("\n".join(f"{source}: {p.text}" for p in found)) from None
    if resolve is not None:
        scn, found = resolve(scn, base)
        if found:
            raise ScenarioError("\n".join(f"{source}: {p.text}" for p in found))
    return scn


def find_scenario(name: str | Path) -> Path:
    """The scenario file `name` stands for: an existing path, else the shipped scenario
    of that name (fluidswarm.scenarios, with or without .toml) if `name` is a bare
    name; else ScenarioError listing the shipped ones."""
    path = Path(name)
    if path.exists():
        return path
    from fluidswarm import scenarios  # data only: the shipped files' folder

    if len(path.parts) == 1:
        shipped = scenarios.path(path.name)
        if shipped is not None:
            return shipped
    raise ScenarioError(
        f"{name}: no such scenario file, nor a shipped scenario of that name "
        f"(shipped: {', '.join(scenarios.names())})"
    )


def load_scenario(
    path: str | Path,
    overrides: Mapping[str, Any] | None = None,
    *,
    blame: Mapping[str, str] | None = None,
    check_cfl: bool = False,
    resolve: Resolve | None = None,
) -> Scenario:
    """Read a scenario file (or a shipped one by name, `find_scenario`), apply dotted-key
    overrides (``{"network.loss": 0.2}``) and validate.

    Errors name the file and the key's line, or the override that caused them: `blame`
    says what the user wrote for an override key (``{"seed": "--seed 7"}``; default
    ``--set KEY=VALUE``). check_cfl refuses a time step beyond the CFL limit
    (`cfl_problem`); without it the step is not checked, as the field service and the
    robots, which never integrate it, load a run's resolved file. `resolve` adds a run's
    checks of the controller (orchestrator/loading.py), said at their keys' lines."""
    path = find_scenario(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise ScenarioError(f"{path}: cannot read the scenario file: {err.strerror}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError(f"{_decode_where(path, err)}: not valid TOML: {err}") from None
    overrides = dict(overrides or {})
    said = {key: (blame or {}).get(key) or _set_text(key, v) for key, v in overrides.items()}
    for key, value in overrides.items():
        apply_override(data, key, value, said[key])
    where = _Where(str(path), text, said)
    try:
        scn = Scenario.model_validate(data)
    except ValidationError as err:
        found = problems(err.errors(), Scenario, data)
        raise ScenarioError("\n".join(where.say(p) for p in found)) from None
    if resolve is not None:
        scn, found = resolve(scn, path.resolve().parent)
        if found:
            raise ScenarioError("\n".join(where.say(p) for p in found))
    problem = cfl_problem(scn) if check_cfl else None
    if problem is not None:
        keys = [tuple(k.split(".")) for k in CFL_KEYS]
        key = problem.split(" ", 1)[0]
        advice = f"{problem}; use {key} <= {scn.dt_limit:.4g} or pass --allow-unstable"
        raise ScenarioError(where.say(Problem(tuple(key.split(".")), advice), keys))
    return scn


def placed(path: str | Path, said: Mapping[str, str], key: str, text: str) -> str:
    """`text` about the dotted `key` of the scenario file at `path` (or a shipped
    scenario's name), said where the key is: the override that set it (`said`: key ->
    what the user wrote), else the file and the key's line."""
    found = find_scenario(path)
    try:
        source = found.read_text()
    except OSError:
        source = ""
    parts = tomlkeys.split_key_text(key)
    where = _Where(str(found), source, dict(said))
    return where.say(Problem(parts[0] if parts else (key,), text))


class _Where:
    """Where a problem is, as its message starts: the override that set its key (or
    a key above or below it), else the file and the key's line (when the scan found
    it), noting the overrides that were applied."""

    def __init__(self, file: str, source: str, said: dict[str, str]):
        self.file, self.source, self.said = file, source, said

    def say(self, problem: Problem, related: list[tomlkeys.KeyPath] | None = None) -> str:
        keys = related or [problem.path]
        culprits = [
            text
            for key, text in self.said.items()
            if any(_nested(override_path(key) or tuple(key.split(".")), k) for k in keys)
        ]
        if culprits:
            return f"{', '.join(culprits)}: {problem.text}"
        # The source is scanned only when there is an error to place.
        line = tomlkeys.line_of(tomlkeys.key_lines(self.source), problem.path)
        where = f"{self.file}:{line}" if line is not None else self.file
        if self.said:
            where += f" (with {', '.join(self.said.values())})"
        return f"{where}: {problem.text}"


def _nested(a: tuple[str | int, ...], b: tuple[str | int, ...]) -> bool:
    """Whether one key is the other or lies inside it."""
    n = min(len(a), len(b))
    return n > 0 and a[:n] == b[:n]


def _decode_where(path: Path, err: tomllib.TOMLDecodeError) -> str:
    """`path:line` from tomllib's "(at line L, column C)", else the path."""
    m = re.search(r"\(at line (\d+), column \d+\)", str(err))
    return f"{path}:{m.group(1)}" if m else str(path)


def _set_text(key: str, value: Any) -> str:
    """How `--set` would say an override: ``--set network.loss=0.2``."""
    try:
        inline = tomli_w.dumps({"v": value}).strip().removeprefix("v = ")
    except (TypeError, ValueError):
        inline = str(value)
    return f"--set {key}={inline}" if "\n" not in inline else f"--set {key}={value!r}"


def override_path(key: str) -> tomlkeys.KeyPath:
    """The key path of an override's key: ``"controller.groups[0].count"`` ->
    ("controller", "groups", 0, "count"); a key that is not one gives ()."""
    found = tomlkeys.split_key_text(key.strip())
    return found[0] if found is not None and not found[1] else ()


def apply_override(data: dict[str, Any], key: str, value: Any, said: str | None = None) -> None:
    """Set ``data[a][b][c] = value`` for key ``"a.b.c"``, creating tables as needed; an
    index picks an element of an array of tables (``controller.groups[0].count``).
    Errors name the override as `said` (default ``--set KEY=VALUE``)."""
    said = said or _set_text(key, value)
    parts = override_path(key)
    if not parts or isinstance(parts[-1], int):
        raise ScenarioError(f"{said}: {key!r} is not a key (table.key, e.g. network.loss)")
    node: Any = data
    for i, p in enumerate(parts[:-1]):
        here = tomlkeys.key_text(parts[: i + 1])
        if isinstance(p, int):
            if not isinstance(node, list) or p >= len(node) or not isinstance(node[p], dict):
                has = f"{len(node)} entries" if isinstance(node, list) else "no entries"
                raise ScenarioError(
                    f"{said}: {here} does not exist ({tomlkeys.key_text(parts[:i])} has {has})"
                )
            node = node[p]
            continue
        nxt = node.setdefault(p, [] if isinstance(parts[i + 1], int) else {})
        if isinstance(parts[i + 1], int) and not isinstance(nxt, list):
            raise ScenarioError(f"{said}: {here} is not an array of tables, so it has no [i]")
        if not isinstance(parts[i + 1], int) and not isinstance(nxt, dict):
            held = "a list of tables" if isinstance(nxt, list) else shown(nxt)
            raise ScenarioError(
                f"{said}: {here} is not a table (it is {held}), so it has no key {parts[i + 1]}"
            )
        node = nxt
    node[parts[-1]] = value


def parse_override(text: str) -> tuple[str, Any]:
    """``"network.loss=0.2"`` -> ``("network.loss", 0.2)``; values are parsed as TOML,
    and one that is no TOML value is taken as a string (``sph.density=continuity``)."""
    if "=" not in text:
        raise ScenarioError(f"--set {text}: expected KEY=VALUE, e.g. --set network.loss=0.2")
    key, raw = text.split("=", 1)
    key = key.strip()
    if not key:
        raise ScenarioError(f"--set {text}: no key before '='")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return key, value
