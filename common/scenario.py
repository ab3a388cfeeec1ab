"""The scenario model: what a TOML scenario file may say, its defaults and its validation.

Units: lengths in metres (the paper's h is the unit of everything spatial), times in
seconds, densities in kg/m^2 (2-D), angles in degrees. Coordinates are the world frame
of the scenario file: x to the right, y up.

Every default is the one in docs/model.md. Defaults that depend on
other keys (mass, max_depth, eta, comm_range, mesh_size) are filled in by the model
validators, so a loaded `Scenario` is always fully resolved and `to_toml()` writes
every value that was used.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

import tomli_w
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from fluidswarm.common.errors import ScenarioError

__all__ = ["Scenario", "ScenarioError", "load_scenario", "parse_override", "scenario_from_dict"]

Point = tuple[float, float]
PositiveFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegFloat = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Probability = Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)]
FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
FinitePoint = tuple[FiniteFloat, FiniteFloat]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Domain(_Model):
    """The world: an outer polygon (walls) and polygonal obstacles, grown by safety_margin."""

    outer: list[FinitePoint] = Field(min_length=3)
    obstacles: list[Annotated[list[FinitePoint], Field(min_length=3)]] = []
    safety_margin: NonNegFloat = 0.0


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
            raise ValueError("a closed polyline needs at least 3 points")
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


class SPH(_Model):
    """SPH constants, eqs. (2)-(8). None means 'derive from the other keys'."""

    h: PositiveFloat = 1.0
    mass: PositiveFloat | None = None  # default rho0 h^2 (d0 = h)
    rho0: PositiveFloat = 1000.0
    gamma: PositiveFloat = 7.0
    g: PositiveFloat = 9.81
    max_depth: PositiveFloat | None = None  # default (c1/c2)^2 / (2 g): c0 = 10 v_max
    alpha: NonNegFloat = 1.0
    beta: NonNegFloat = 1.0
    eta: PositiveFloat | None = None  # default 0.1 h
    density: Literal["summation", "continuity"] = "summation"  # A1
    sound_speed: Literal["per_robot", "constant"] = "per_robot"  # A2
    clip_negative_pressure: bool = False  # A3


class Control(_Model):
    """Control law (10)-(12): u = k a_SPH + c1 E/|E| - c2 v. A6."""

    c1: PositiveFloat = 1.0
    c2: PositiveFloat = 1.0
    k: PositiveFloat = 1.0
    comm_range: PositiveFloat | None = None  # default 2 h
    max_speed: PositiveFloat | None = None  # optional actuator limits (physics)
    max_accel: PositiveFloat | None = None
    period: PositiveFloat | None = None  # s, a multiple of time.dt; default time.dt


class Time(_Model):
    dt: PositiveFloat = 0.01
    duration: PositiveFloat = 60.0


class FieldSettings(_Model):
    mesh_size: PositiveFloat | None = None  # default h / 2 (target edge length)
    order: Literal[1, 2] = 2
    grid_spacing: PositiveFloat | None = None  # sampler grid; default h / 20
    query: Literal["tile", "point"] = "tile"  # how robots ask the field service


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
    """Localisation noise: Gaussian, per axis, drawn from keyed streams (seed, tick, robot)."""

    position_noise: NonNegFloat = 0.0  # m, standard deviation of each sensed coordinate
    velocity_noise: NonNegFloat = 0.0  # m/s, standard deviation of each sensed component


class Failure(_Model):
    """A fraction of the swarm killed at one time: a sweepable shorthand for a kill fault
    whose robots are picked by keyed draws (common.faults)."""

    fraction: Probability = 0.0
    at: NonNegFloat = 0.0  # s, simulated


class _Fault(_Model):
    at: NonNegFloat  # s, simulated: the fault acts from the first tick at or after it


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


class RestartFault(_Robots):
    """The robots (dead or alive) come back at `at` with empty state and rejoin."""

    kind: Literal["restart"]


class FreezeFault(_Robots):
    """The robots compute and send nothing for `duration` s (held at zero acceleration)."""

    kind: Literal["freeze"]
    duration: PositiveFloat


class FieldOutageFault(_Fault):
    """The field service is down for `duration` s; robots keep their last direction."""

    kind: Literal["field_outage"]
    duration: PositiveFloat


class ChannelFault(_Fault):
    """From `at` for `duration` s (default: to the end), links with an end in `region`
    ([[x0, y0], [x1, y1]], default everywhere) get this loss, latency, jitter."""

    kind: Literal["channel"]
    duration: PositiveFloat | None = None
    region: tuple[FinitePoint, FinitePoint] | None = None
    loss: Probability | None = None
    latency: int | None = Field(None, ge=0)
    jitter: int | None = Field(None, ge=0)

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

    @model_validator(mode="after")
    def _a_segment(self) -> PartitionFault:
        if self.line[0] == self.line[1]:
            raise ValueError("line needs two different end points")
        return self


Fault = Annotated[
    KillFault | RestartFault | FreezeFault | FieldOutageFault | ChannelFault | PartitionFault,
    Field(discriminator="kind"),
]
FAULT_KINDS = ("kill", "restart", "freeze", "field_outage", "channel", "partition")


class Scenario(_Model):
    name: str = Field(min_length=1, pattern=r"^[A-Za-z0-9_\-]+$")
    seed: int = Field(0, ge=0, lt=2**63)
    domain: Domain
    pattern: Pattern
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
                "mass": sph.mass if sph.mass is not None else sph.rho0 * h * h,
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
        if ctl.comm_range < 2.0 * h:
            raise ValueError(
                f"control.comm_range ({ctl.comm_range}) must be >= 2 h ({2.0 * h}): "
                "the SPH kernel reaches 2 h"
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

    def to_dict(self) -> dict[str, Any]:
        return self.model_dump(mode="json", exclude_none=True)

    def to_toml(self) -> str:
        return tomli_w.dumps(self.to_dict())


def _format_errors(err: ValidationError) -> str:
    lines = []
    for e in err.errors():
        loc = ".".join(str(p) for p in e["loc"] if not _is_union_tag(p))
        msg = e["msg"]
        if e["type"] == "extra_forbidden":
            msg = "unknown key"
        elif e["type"] == "missing":
            msg = "required key is missing"
        if msg.startswith("Value error, "):
            msg = msg[len("Value error, ") :]
        lines.append(f"{loc}: {msg}" if loc else msg)
    return "; ".join(lines)


def _is_union_tag(p: Any) -> bool:
    return isinstance(p, str) and p in {
        *("circle", "star", "polyline", "grid", "points", "random"),
        *FAULT_KINDS,
    }


def scenario_from_dict(data: dict[str, Any], source: str = "<scenario>") -> Scenario:
    try:
        return Scenario.model_validate(data)
    except ValidationError as err:
        raise ScenarioError(f"{source}: {_format_errors(err)}") from None


def load_scenario(path: str | Path, overrides: dict[str, Any] | None = None) -> Scenario:
    """Read, apply dotted-key overrides (``{"network.loss": 0.2}``), validate."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ScenarioError(f"{path}: no such scenario file") from None
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError(f"{path}: not valid TOML: {err}") from None
    for key, value in (overrides or {}).items():
        apply_override(data, key, value)
    return scenario_from_dict(data, str(path))


def apply_override(data: dict[str, Any], key: str, value: Any) -> None:
    """Set ``data[a][b][c] = value`` for key ``"a.b.c"``, creating tables as needed."""
    parts = key.split(".")
    node = data
    for p in parts[:-1]:
        nxt = node.setdefault(p, {})
        if not isinstance(nxt, dict):
            raise ScenarioError(f"--set {key}: {p} is not a table")
        node = nxt
    node[parts[-1]] = value


def parse_override(text: str) -> tuple[str, Any]:
    """``"network.loss=0.2"`` -> ``("network.loss", 0.2)``; values are parsed as TOML."""
    if "=" not in text:
        raise ScenarioError(f"--set {text!r}: expected key=value")
    key, raw = text.split("=", 1)
    key = key.strip()
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return key, value
