"""What a robot is told: its controller (where to load it, its parameters), its radio,
its beacon cells and its field queries, resolved from the scenario by the orchestrator
and sent in the robot's assignment (docs/protocol.md, "Assignment"). A robot process
never reads a scenario: it needs neither the scenario model nor its validation
(pydantic), nor any geometry.

The in-process engine builds its robots from the same `RobotConfig.from_scenario`, so the
two engines compute with the same numbers by construction.

Units: metres, seconds.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, NamedTuple

from fluidswarm.common import cells, wire
from fluidswarm.common.channel import ChannelState

if TYPE_CHECKING:
    from fluidswarm.common.scenario import Scenario

CONFIG_FORMAT = 5
"""The assignment's format version: a robot refuses an assignment of a format it does
not know (docs/protocol.md). Raised whenever a field is added, removed or changes meaning."""
FIELD_QUERIES = ("tile", "point")
MAX_PROGRAMS = 255
"""Controllers a robot may be switched between (common.messages.Switch): its own
(program 0) and at most 254 alternates (programs 1 ...)."""


class ControllerConfig(NamedTuple):
    """The run's controller as a robot is told it: where to load it from (`use`: a
    shipped name or package.module:Class; or `file`, an absolute path, with `cls` the
    class in it), the sha256 of its source (a robot whose copy differs refuses), its
    parameter values, and its declarations (the beacon's and the telemetry's names,
    whether it uses the field), which the robot checks against the class it loaded."""

    use: str
    file: str
    cls: str
    sha256: str
    params: dict[str, Any]
    beacon: tuple[str, ...]
    telemetry: tuple[str, ...]
    uses_field: bool

    @classmethod
    def of(
        cls,
        controller: Any,
        spec: Any,
        sha256: str,
        params: dict[str, Any],
        layout: tuple[tuple[str, ...], tuple[str, ...]] | None = None,
    ) -> ControllerConfig:
        """From a controller class, its agent.controllers.Spec, hash and parameters; a
        controller that adopts_layout is told the run's `layout` (beacon, telemetry)."""
        beacon, telemetry = tuple(controller.beacon), tuple(controller.telemetry)
        if getattr(controller, "adopts_layout", False) and layout is not None:
            beacon, telemetry = layout
        return cls(
            spec.use,
            spec.file,
            spec.cls,
            sha256,
            dict(params),
            beacon,
            telemetry,
            bool(controller.uses_field),
        )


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
    swarm size, its start position, the time mode and its start tick, which the
    assignment carries).

    controller: the run's controller; radio: its radio model; cell_size, reach: its
    beacon cells (common.cells), m; field_query: "tile" (fetch a tile of the field
    service's grid and interpolate locally; a new tile only when the robot leaves the
    old one) or "point" (one query per control step), read only when the controller
    uses the field; dt: the physics tick (s); period: the control period in ticks (it
    computes at ticks 0, period, 2 period, ...); sensing_range: how far it senses
    bodies (m; 0: none); honest: the run's own controller, for a robot that runs or may
    be switched to a controller that adopts the run's layout (agent.controller.Robot
    .honest_controller); alternates: the controllers the run's compromise faults switch
    robots to, in [[faults]] order (a Switch to program i runs alternates[i - 1]), each
    loaded and checked with the assignment."""

    controller: ControllerConfig
    radio: RadioModel
    cell_size: float
    reach: float
    field_query: str = "tile"
    dt: float = 0.01
    period: int = 1
    sensing_range: float = 0.0
    honest: ControllerConfig | None = None
    alternates: tuple[ControllerConfig, ...] = ()

    @classmethod
    def from_scenario(
        cls,
        scn: Scenario,
        controller: ControllerConfig,
        honest: ControllerConfig | None = None,
        alternates: tuple[ControllerConfig, ...] = (),
    ) -> RobotConfig:
        comm = scn.control.comm_range
        return cls(
            controller,
            RadioModel.from_scenario(scn),
            cells.cell_size(comm),
            cells.reach(comm),
            scn.field.query,
            scn.time.dt,
            scn.period_ticks,
            scn.sensing.range,
            honest,
            alternates,
        )

    def to_wire(self) -> dict[str, Any]:
        c, r, h = self.controller, self.radio, self.honest
        return {
            "controller": _controller_wire(c),
            "honest": None if h is None else _controller_wire(h),
            "alternates": [_controller_wire(a) for a in self.alternates],
            "radio": r._asdict() | {"burst": None if r.burst is None else r.burst._asdict()},
            "cell_size": self.cell_size,
            "reach": self.reach,
            "field_query": self.field_query,
            "dt": self.dt,
            "period": self.period,
            "sensing_range": self.sensing_range,
        }

    @classmethod
    def from_wire(cls, m: Any) -> RobotConfig:
        """Strict: every key present, nothing else, every value of its type and range."""
        top = _table(m, "config", cls)
        controller = _controller_from_wire(top["controller"], "config.controller")
        honest = None
        if top["honest"] is not None:
            honest = _controller_from_wire(top["honest"], "config.honest")
        given = top["alternates"]
        if type(given) is not list or len(given) >= MAX_PROGRAMS:
            raise wire.MalformedMessage(
                f"config.alternates must be a list of at most {MAX_PROGRAMS - 1} controllers"
            )
        alternates = tuple(
            _controller_from_wire(a, f"config.alternates[{i}]") for i, a in enumerate(given)
        )
        r = _table(top["radio"], "config.radio", RadioModel)
        burst = None
        if r["burst"] is not None:
            b = _table(r["burst"], "config.radio.burst", Burst)
            burst = Burst(*(wire.probability(b[f], f"config.radio.burst.{f}") for f in b))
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
            wire.at_least(top["dt"], "config.dt", 0.0, strict=True),
            wire.integer(top["period"], "config.period", 1),
            wire.at_least(top["sensing_range"], "config.sensing_range", 0.0),
            honest,
            alternates,
        )


def _controller_wire(c: ControllerConfig) -> dict[str, Any]:
    return c._asdict() | {"beacon": list(c.beacon), "telemetry": list(c.telemetry)}


def _controller_from_wire(m: Any, name: str) -> ControllerConfig:
    """A ControllerConfig from its map `m` at `name` (config.controller, config.honest)."""
    c = _table(m, name, ControllerConfig)
    for f in ("use", "file", "cls", "sha256"):
        if type(c[f]) is not str:
            raise wire.MalformedMessage(f"{name}.{f} must be a string")
    params = c["params"]
    if type(params) is not dict or not all(
        type(k) is str and type(v) in (bool, int, float, str) for k, v in params.items()
    ):
        raise wire.MalformedMessage(f"{name}.params must map names to booleans, numbers or strings")
    names = {}
    for f in ("beacon", "telemetry"):
        v = c[f]
        if type(v) is not list or not all(type(x) is str for x in v) or len(v) > 32:
            raise wire.MalformedMessage(f"{name}.{f} must be a list of names")
        names[f] = tuple(v)
    return ControllerConfig(
        c["use"],
        c["file"],
        c["cls"],
        c["sha256"],
        params,
        names["beacon"],
        names["telemetry"],
        wire.boolean(c["uses_field"], f"{name}.uses_field"),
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
