"""What a robot is told: the parameters of its controller, its radio, its beacon cells and
its field queries, resolved from the scenario by the orchestrator and sent in the robot's
assignment (docs/protocol.md, "Assignment"). A robot process never reads a scenario: it
needs neither the scenario model nor its validation (pydantic), nor any geometry.

The in-process engine builds its robots from the same `RobotConfig.from_scenario`, so the
two engines compute with the same numbers by construction.

Units: metres, seconds, kg/m^2 (2-D densities), m/s^2 (controls).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, NamedTuple

from fluidswarm.common import cells, wire
from fluidswarm.common.channel import ChannelState

if TYPE_CHECKING:
    from fluidswarm.common.scenario import Scenario

CONFIG_FORMAT = 2
"""The assignment's format version: a robot refuses an assignment of a format it does
not know (docs/protocol.md). Raised whenever a field is added, removed or changes meaning."""
FIELD_QUERIES = ("tile", "point")


class SphParams(NamedTuple):
    """The SPH constants of a scenario, resolved (eqs. (2)-(8), choices A1-A3;
    docs/model.md). b is the Tait stiffness B = 200 rho0 g H / gamma (6), kg/s^2;
    c0 = sqrt(200 g H) (7), m/s."""

    h: float
    mass: float
    rho0: float
    gamma: int
    b: float
    c0: float
    alpha: float
    beta: float
    eta: float
    summation_density: bool  # A1
    per_robot_sound_speed: bool  # A2
    clip_negative_pressure: bool  # A3

    @classmethod
    def from_scenario(cls, scn: Scenario) -> SphParams:
        s = scn.sph
        if s.gamma != int(s.gamma):
            # (rho/rho0)^gamma and ^((gamma-1)/2) must be products and square roots to be
            # bit-identical in every batch; a fractional gamma would need pow().
            raise ValueError(f"sph.gamma must be a whole number, not {s.gamma}")
        depth = 200.0 * s.g * s.max_depth
        return cls(
            h=s.h,
            mass=s.mass,
            rho0=s.rho0,
            gamma=int(s.gamma),
            b=s.rho0 * depth / s.gamma,
            c0=math.sqrt(depth),
            alpha=s.alpha,
            beta=s.beta,
            eta=s.eta,
            summation_density=s.density == "summation",
            per_robot_sound_speed=s.sound_speed == "per_robot",
            clip_negative_pressure=s.clip_negative_pressure,
        )


class Repulsion(NamedTuple):
    """The boundary force (13) of sensed bodies: they repel closer than `distance` (m)
    with strength D (m^2/s^2)."""

    distance: float
    strength: float


class ControllerParams(NamedTuple):
    """Everything the control law needs besides the robot's state: SPH constants, the
    gains of (10)-(12) (A6), the control period dt (s), the step of the continuity
    form's density integration (A1), and the repulsion of sensed bodies (13): None when
    the robot senses none (`sensing.range` 0), and then (13) is not computed at all."""

    sph: SphParams
    k: float
    c1: float
    c2: float
    dt: float
    repulsion: Repulsion | None = None

    @classmethod
    def from_scenario(cls, scn: Scenario) -> ControllerParams:
        c = scn.control
        # The density memory integrates over one control step: dt when every tick is one.
        dt = scn.time.dt if scn.period_ticks == 1 else scn.period_ticks * scn.time.dt
        repulsion = None
        if scn.sensing.range > 0.0:
            assert c.repulsion_strength is not None  # resolved by the validator
            repulsion = Repulsion(c.repulsion_distance * scn.sph.h, c.repulsion_strength)
        return cls(SphParams.from_scenario(scn), c.k, c.c1, c.c2, dt, repulsion)


class Burst(NamedTuple):
    """Gilbert-Elliott chain of a link: per-tick transition probabilities, bad-state loss."""

    p_good_to_bad: float
    p_bad_to_good: float
    loss_bad: float

    @property
    def p_bad_stationary(self) -> float:
        """Stationary probability of the bad state (good if the chain never moves)."""
        total = self.p_good_to_bad + self.p_bad_to_good
        return self.p_good_to_bad / total if total > 0 else 0.0

    @property
    def decay(self) -> float:
        """lambda = 1 - p_gb - p_bg, the second eigenvalue of the transition matrix."""
        return 1.0 - self.p_good_to_bad - self.p_bad_to_good


class RadioModel(NamedTuple):
    """The [network] table plus the run seed and the communication range (m); latency,
    jitter and max_age in ticks (lock-step), latency_ms and jitter_ms in wall ms (real
    time)."""

    seed: int
    comm_range: float
    loss: float
    burst: Burst | None
    latency: int
    jitter: int
    max_age: int
    latency_ms: float = 0.0
    jitter_ms: float = 0.0

    @classmethod
    def from_scenario(cls, scn: Scenario) -> RadioModel:
        n = scn.network
        burst = None if n.burst is None else Burst(**n.burst.model_dump())
        return cls(
            scn.seed,
            scn.control.comm_range,
            n.loss,
            burst,
            n.latency,
            n.jitter,
            n.max_beacon_age,
            n.latency_ms,
            n.jitter_ms,
        )

    @property
    def channel(self) -> ChannelState:
        """The channel of the [network] table alone (no fault active)."""
        return ChannelState(self.loss, self.latency, self.jitter)


class RobotConfig(NamedTuple):
    """The whole of what a robot process is told about the run (besides its slot, the
    swarm size, its start position and the time mode, which the assignment carries).

    cell_size, reach: its beacon cells (common.cells), m; field_query: "tile" (fetch a
    tile of the field service's grid and interpolate locally; a new tile only when the
    robot leaves the old one) or "point" (one query per control step)."""

    controller: ControllerParams
    radio: RadioModel
    cell_size: float
    reach: float
    field_query: str = "tile"

    @classmethod
    def from_scenario(cls, scn: Scenario) -> RobotConfig:
        comm = scn.control.comm_range
        return cls(
            ControllerParams.from_scenario(scn),
            RadioModel.from_scenario(scn),
            cells.cell_size(comm),
            cells.reach(comm),
            scn.field.query,
        )

    def to_wire(self) -> dict[str, Any]:
        c, r = self.controller, self.radio
        return {
            "controller": c._asdict()
            | {
                "sph": c.sph._asdict(),
                "repulsion": None if c.repulsion is None else c.repulsion._asdict(),
            },
            "radio": r._asdict() | {"burst": None if r.burst is None else r.burst._asdict()},
            "cell_size": self.cell_size,
            "reach": self.reach,
            "field_query": self.field_query,
        }

    @classmethod
    def from_wire(cls, m: Any) -> RobotConfig:
        """Strict: every key present, nothing else, every value of its type and range."""
        top = _table(m, "config", cls)
        c = _table(top["controller"], "config.controller", ControllerParams)
        s = _table(c["sph"], "config.controller.sph", SphParams)
        r = _table(top["radio"], "config.radio", RadioModel)
        burst = None
        if r["burst"] is not None:
            b = _table(r["burst"], "config.radio.burst", Burst)
            burst = Burst(*(wire.probability(b[f], f"config.radio.burst.{f}") for f in b))
        sph = SphParams(
            **{
                f: wire.at_least(s[f], f"config.controller.sph.{f}", 0.0, strict=True)
                for f in ("h", "mass", "rho0", "b", "c0")
            },
            gamma=wire.integer(s["gamma"], "config.controller.sph.gamma", 1),
            alpha=wire.at_least(s["alpha"], "config.controller.sph.alpha", 0.0),
            beta=wire.at_least(s["beta"], "config.controller.sph.beta", 0.0),
            eta=wire.at_least(s["eta"], "config.controller.sph.eta", 0.0, strict=True),
            **{
                f: wire.boolean(s[f], f"config.controller.sph.{f}")
                for f in ("summation_density", "per_robot_sound_speed", "clip_negative_pressure")
            },
        )
        gains = ("k", "c1", "c2", "dt")
        repulsion = None
        if c["repulsion"] is not None:
            rep = _table(c["repulsion"], "config.controller.repulsion", Repulsion)
            repulsion = Repulsion(
                *(
                    wire.at_least(rep[f], f"config.controller.repulsion.{f}", 0.0, strict=True)
                    for f in Repulsion._fields
                )
            )
        controller = ControllerParams(
            sph,
            *(wire.at_least(c[f], f"config.controller.{f}", 0.0, strict=True) for f in gains),
            repulsion,
        )
        radio = RadioModel(
            seed=wire.integer(r["seed"], "config.radio.seed", 0),
            comm_range=wire.at_least(r["comm_range"], "config.radio.comm_range", 0.0, strict=True),
            loss=wire.probability(r["loss"], "config.radio.loss"),
            burst=burst,
            latency=wire.integer(r["latency"], "config.radio.latency", 0),
            jitter=wire.integer(r["jitter"], "config.radio.jitter", 0),
            max_age=wire.integer(r["max_age"], "config.radio.max_age", 1),
            latency_ms=wire.at_least(r["latency_ms"], "config.radio.latency_ms", 0.0),
            jitter_ms=wire.at_least(r["jitter_ms"], "config.radio.jitter_ms", 0.0),
        )
        if top["field_query"] not in FIELD_QUERIES:
            raise wire.MalformedMessage(
                f"config.field_query must be one of {FIELD_QUERIES}, got {top['field_query']!r}"
            )
        return cls(
            controller,
            radio,
            wire.at_least(top["cell_size"], "config.cell_size", 0.0, strict=True),
            wire.at_least(top["reach"], "config.reach", 0.0, strict=True),
            top["field_query"],
        )


def _table(m: Any, name: str, kind: type) -> dict[str, Any]:
    if type(m) is not dict:
        raise wire.MalformedMessage(f"{name} must be a map, got {wire.kind_of(m)}")
    keys = set(kind._fields)
    missing, extra = sorted(keys - m.keys()), sorted(m.keys() - keys)
    if missing or extra:
        what = (f"missing {', '.join(missing)}" if missing else "") + (
            f"{'; ' if missing else ''}unknown {', '.join(map(str, extra))}" if extra else ""
        )
        raise wire.MalformedMessage(f"{name}: {what}")
    return {f: m[f] for f in kind._fields}
