"""Payloads of the robot keys (hello, assign, state, beacon, control), strict both ways.

The keys are common/wire.py's; the encoding rules are docs/protocol.md's (one msgpack map,
exact key set, finite float64 numbers, a bool is never a number). Every decoder raises
wire.MalformedMessage on anything else, so a receiver can count and drop it.

Units: metres and seconds in the scenario's world frame; rho in kg/m^2; u in m/s^2.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from fluidswarm.common import wire
from fluidswarm.common.faults import ChannelState, Zone

BEACON_WIDTH = 6
"""Numbers in a beacon: x, y, vx, vy, rho, P (agent.controller.BEACON_WIDTH; tested equal)."""

MAX_ASSIGN_BYTES = 1024 * 1024
"""An assignment carries the resolved scenario TOML (polygons included)."""
MAX_TICK_BYTES = 64 * 1024
"""A beacon or control payload is ~100 bytes, a state ~150 plus its channel's zones."""
MODES = ("lockstep", "realtime")
KILLED = "killed"
"""The stop reason that makes a robot process die at once (a kill fault where the
orchestrator cannot signal the process itself, e.g. in another container)."""
READY_TICK = -1
"""The tick of the control a robot sends once it is subscribed and ready for tick 0."""
MAX_LATE_SENDERS = 1024
"""Senders a control may name in late_from (a robot hears a few dozen; keeps it small)."""
SECRET_BYTES = 16
"""A robot's slot secret: 128 random bits, drawn by the robot process when it starts."""
NO_SECRET = bytes(SECRET_BYTES)
"""The all-zero secret: well-formed, never accepted (no hello may announce it)."""
MAX_HELLO_BYTES = 64


@dataclass(frozen=True)
class Hello:
    """Robot process -> orchestrator on hello/<zid>, before its join token: the secret
    (SECRET_BYTES) that every control of the slot this process is given must carry. Robots
    cannot subscribe to hello or control keys (common/security.py), so only this process
    and the orchestrator know it (docs/security.md)."""

    secret: bytes


@dataclass(frozen=True)
class Assignment:
    """Orchestrator -> robot process: its slot among n, the resolved scenario TOML text
    (without its [[faults]]: a robot does not know the schedule), its true start position
    (m), so it can subscribe to its beacon cells before its first tick, the time mode
    ("lockstep" or "realtime") and, for "realtime", the time scale: simulated seconds per
    wall second (a robot loops every dt / time_scale wall seconds; lock-step ignores it)."""

    slot: int
    n: int
    scenario: str
    x0: np.ndarray
    mode: str = "lockstep"
    time_scale: float = 1.0


@dataclass(frozen=True)
class State:
    """Orchestrator -> robot at tick k: sensed x, v (2,) for the controller; for the radio
    layer only, the true x (2,) now and at tick k-1, and the channel of tick k-1: the
    radio layer hears the beacons of tick k-1 where the robot truly was then, through
    that channel (the orchestrator owns the channel and its faults)."""

    tick: int
    x: np.ndarray
    v: np.ndarray
    true_x: np.ndarray
    heard_x: np.ndarray
    channel: ChannelState


@dataclass(frozen=True)
class Stop:
    """Orchestrator -> robot, on the state key: the run is over."""

    reason: str


@dataclass(frozen=True)
class Beacon:
    """Robot -> robots: the beacon (BEACON_WIDTH,) of `sender` at `tick`, and the true
    position (2,) its radio layer attached (only the receiving radio layer reads it)."""

    tick: int
    sender: int
    beacon: np.ndarray
    true_x: np.ndarray


@dataclass(frozen=True)
class Control:
    """Robot -> orchestrator: u (2,) of `tick` (READY_TICK: ready, u unused), the robot's
    density rho for the record, and its process's counters so far: its pid (so the
    orchestrator can kill it for real), payloads dropped as malformed, field queries that
    got no answer, beacons that came too late for their tick (in all, and per sender
    slot in late_from: (sender, count) pairs, ascending sender, counts > 0); and the
    secret of its hello, which proves the slot is its own (a control whose secret is not
    the slot's is refused)."""

    tick: int
    slot: int
    u: np.ndarray
    rho: float
    malformed: int
    pid: int = 0
    field_failures: int = 0
    late: int = 0
    secret: bytes = NO_SECRET
    late_from: tuple[tuple[int, int], ...] = ()


REALTIME_COUNTS = (
    "malformed",
    "received",
    "out_of_range",
    "reordered",
    "lost",
    "heard",
    "expired",
    "field_failures",
    "overruns",
    "skipped_states",
    "idle_loops",
)
"""What a real-time robot counts since it started (agent/realtime.py defines each)."""


@dataclass(frozen=True)
class RealtimeControl:
    """Robot -> orchestrator in real-time mode: u (2,) m/s^2 from the robot's loop
    iteration `loop` (also the sequence number of the beacon sent with it), computed from
    the newest state it had, of tick `state_tick`; its density rho for the record; and its
    cumulative counts (REALTIME_COUNTS, each an integer >= 0); the secret as in Control."""

    loop: int
    state_tick: int
    slot: int
    u: np.ndarray
    rho: float
    counts: dict[str, int]
    secret: bytes = NO_SECRET


def encode_hello(h: Hello) -> bytes:
    return wire.encode({"secret": _secret(h.secret)})


def decode_hello(payload: bytes | None) -> Hello:
    """A hello; the all-zero secret is malformed (it would be guessable)."""
    m = wire.decode_map(payload, MAX_HELLO_BYTES)
    wire.require_keys(m, {"secret"})
    secret = _secret(m["secret"])
    if secret == NO_SECRET:
        raise wire.MalformedMessage("secret must not be all zero")
    return Hello(secret)


def encode_assignment(a: Assignment) -> bytes:
    return wire.encode(
        {
            "slot": a.slot,
            "n": a.n,
            "scenario": a.scenario,
            "x0": _floats(a.x0, 2),
            "mode": a.mode,
            "time_scale": float(a.time_scale),
        }
    )


def decode_assignment(payload: bytes | None) -> Assignment:
    m = wire.decode_map(payload, MAX_ASSIGN_BYTES)
    wire.require_keys(m, {"slot", "n", "scenario", "x0", "mode", "time_scale"})
    n = _integer(m["n"], "n", 1)
    slot = _integer(m["slot"], "slot", 0)
    if slot >= n:
        raise wire.MalformedMessage(f"slot {slot} out of range for n = {n}")
    if type(m["scenario"]) is not str:
        raise wire.MalformedMessage("scenario must be a string (TOML text)")
    if m["mode"] not in MODES:
        raise wire.MalformedMessage(f"mode must be one of {MODES}, got {m['mode']!r}")
    time_scale = wire.finite_float(m["time_scale"], "time_scale")
    if time_scale <= 0.0:
        raise wire.MalformedMessage(f"time_scale must be > 0, got {time_scale}")
    x0 = _vector(m["x0"], "x0", 2)
    return Assignment(slot, n, m["scenario"], x0, m["mode"], time_scale)


def encode_state(
    tick: int,
    x: np.ndarray,
    v: np.ndarray,
    true_x: np.ndarray,
    heard_x: np.ndarray,
    channel: ChannelState,
) -> bytes:
    return wire.encode(
        {
            "tick": tick,
            "x": _floats(x, 2),
            "v": _floats(v, 2),
            "true_x": _floats(true_x, 2),
            "heard_x": _floats(heard_x, 2),
            "channel": channel.to_wire(),
        }
    )


def encode_stop(reason: str) -> bytes:
    return wire.encode({"stop": reason})


def decode_state(payload: bytes | None) -> State | Stop:
    m = wire.decode_map(payload, MAX_TICK_BYTES)
    if "stop" in m:
        wire.require_keys(m, {"stop"})
        if type(m["stop"]) is not str:
            raise wire.MalformedMessage("stop must be a string")
        return Stop(m["stop"])
    wire.require_keys(m, {"tick", "x", "v", "true_x", "heard_x", "channel"})
    return State(
        _integer(m["tick"], "tick", 0),
        _vector(m["x"], "x", 2),
        _vector(m["v"], "v", 2),
        _vector(m["true_x"], "true_x", 2),
        _vector(m["heard_x"], "heard_x", 2),
        decode_channel(m["channel"]),
    )


def decode_channel(m: Any) -> ChannelState:
    """A ChannelState map (common.faults.ChannelState.to_wire), every value checked."""
    if type(m) is not dict:
        raise wire.MalformedMessage("channel must be a map")
    wire.require_keys(m, {"loss", "latency", "jitter", "zones", "cuts"})
    if type(m["zones"]) is not list or type(m["cuts"]) is not list:
        raise wire.MalformedMessage("channel zones and cuts must be arrays")
    zones = []
    for i, z in enumerate(m["zones"]):
        if type(z) is not dict:
            raise wire.MalformedMessage(f"channel zone {i} must be a map")
        wire.require_keys(z, {"rect", "loss", "latency", "jitter"})
        rect = None
        if z["rect"] is not None:
            if type(z["rect"]) is not list or len(z["rect"]) != 2:
                raise wire.MalformedMessage(f"channel zone {i} rect must be two points")
            a, b = (_vector(c, f"zones[{i}].rect", 2) for c in z["rect"])
            rect = ((float(a[0]), float(a[1])), (float(b[0]), float(b[1])))
        zones.append(
            Zone(
                rect,
                None if z["loss"] is None else _probability(z["loss"], f"zones[{i}].loss"),
                None if z["latency"] is None else _integer(z["latency"], "latency", 0),
                None if z["jitter"] is None else _integer(z["jitter"], "jitter", 0),
            )
        )
    cuts = []
    for i, c in enumerate(m["cuts"]):
        if type(c) is not list or len(c) != 2:
            raise wire.MalformedMessage(f"channel cut {i} must be two points")
        a, b = (_vector(p, f"cuts[{i}]", 2) for p in c)
        cuts.append(((float(a[0]), float(a[1])), (float(b[0]), float(b[1]))))
    return ChannelState(
        _probability(m["loss"], "loss"),
        _integer(m["latency"], "latency", 0),
        _integer(m["jitter"], "jitter", 0),
        tuple(zones),
        tuple(cuts),
    )


def _probability(value: Any, name: str) -> float:
    p = wire.finite_float(value, name)
    if not 0.0 <= p <= 1.0:
        raise wire.MalformedMessage(f"{name} must be in [0, 1], got {p}")
    return p


def encode_beacon(tick: int, sender: int, beacon: np.ndarray, true_x: np.ndarray) -> bytes:
    return wire.encode(
        {
            "tick": tick,
            "sender": sender,
            "beacon": _floats(beacon, BEACON_WIDTH),
            "true_x": _floats(true_x, 2),
        }
    )


def decode_beacon(payload: bytes | None) -> Beacon:
    m = wire.decode_map(payload, MAX_TICK_BYTES)
    wire.require_keys(m, {"tick", "sender", "beacon", "true_x"})
    return Beacon(
        _integer(m["tick"], "tick", 0),
        _integer(m["sender"], "sender", 0),
        _vector(m["beacon"], "beacon", BEACON_WIDTH),
        _vector(m["true_x"], "true_x", 2),
    )


def encode_control(c: Control) -> bytes:
    return wire.encode(
        {
            "tick": c.tick,
            "slot": c.slot,
            "u": _floats(c.u, 2),
            "rho": float(c.rho),
            "malformed": c.malformed,
            "pid": c.pid,
            "field_failures": c.field_failures,
            "late": c.late,
            "secret": _secret(c.secret),
            "late_from": [[int(s), int(n)] for s, n in c.late_from],
        }
    )


def decode_control(payload: bytes | None) -> Control:
    m = wire.decode_map(payload, MAX_TICK_BYTES)
    keys = {"tick", "slot", "u", "rho", "malformed", "pid", "field_failures", "late", "secret"}
    wire.require_keys(m, keys | {"late_from"})
    return Control(
        _integer(m["tick"], "tick", READY_TICK),
        _integer(m["slot"], "slot", 0),
        _vector(m["u"], "u", 2),
        wire.finite_float(m["rho"], "rho"),
        _integer(m["malformed"], "malformed", 0),
        _integer(m["pid"], "pid", 0),
        _integer(m["field_failures"], "field_failures", 0),
        _integer(m["late"], "late", 0),
        _secret(m["secret"]),
        _late_from(m["late_from"]),
    )


def _late_from(value: object) -> tuple[tuple[int, int], ...]:
    """(sender, count) pairs: at most MAX_SLOTS, senders ascending, counts >= 1."""
    if not isinstance(value, list) or len(value) > MAX_LATE_SENDERS:
        raise wire.MalformedMessage(f"late_from: expected a list of at most {MAX_LATE_SENDERS}")
    pairs = []
    for item in value:
        if not isinstance(item, list) or len(item) != 2:
            raise wire.MalformedMessage("late_from: expected [sender, count] pairs")
        sender = _integer(item[0], "late_from sender", 0)
        pairs.append((sender, _integer(item[1], "late_from count", 1)))
    if any(a[0] >= b[0] for a, b in itertools.pairwise(pairs)):
        raise wire.MalformedMessage("late_from: senders must be ascending and distinct")
    return tuple(pairs)


def encode_realtime_control(c: RealtimeControl) -> bytes:
    return wire.encode(
        {
            "loop": c.loop,
            "state_tick": c.state_tick,
            "slot": c.slot,
            "u": _floats(c.u, 2),
            "rho": float(c.rho),
            "counts": {k: int(c.counts[k]) for k in REALTIME_COUNTS},
            "secret": _secret(c.secret),
        }
    )


def decode_realtime_control(payload: bytes | None) -> RealtimeControl:
    m = wire.decode_map(payload, MAX_TICK_BYTES)
    wire.require_keys(m, {"loop", "state_tick", "slot", "u", "rho", "counts", "secret"})
    counts = m["counts"]
    if type(counts) is not dict or set(map(type, counts)) - {str}:
        raise wire.MalformedMessage("counts must be a map with string keys")
    wire.require_keys(counts, set(REALTIME_COUNTS))
    return RealtimeControl(
        _integer(m["loop"], "loop", 0),
        _integer(m["state_tick"], "state_tick", 0),
        _integer(m["slot"], "slot", 0),
        _vector(m["u"], "u", 2),
        wire.finite_float(m["rho"], "rho"),
        {k: _integer(counts[k], f"counts.{k}", 0) for k in REALTIME_COUNTS},
        _secret(m["secret"]),
    )


def _secret(value: Any) -> bytes:
    """A slot secret: exactly SECRET_BYTES as a msgpack bin (a str is not one)."""
    if type(value) is not bytes or len(value) != SECRET_BYTES:
        got = f"{len(value)} bytes" if type(value) is bytes else wire._kind(value)
        raise wire.MalformedMessage(f"secret must be a binary of {SECRET_BYTES} bytes, got {got}")
    return value


def _floats(a: np.ndarray, n: int) -> list[float]:
    return np.asarray(a, dtype=np.float64).reshape(n).tolist()


def _integer(value: Any, name: str, low: int) -> int:
    if type(value) is not int:
        raise wire.MalformedMessage(f"{name} must be an integer, got {wire._kind(value)}")
    if value < low:
        raise wire.MalformedMessage(f"{name} must be >= {low}, got {value}")
    return value


def _vector(value: Any, name: str, n: int) -> np.ndarray:
    """n finite numbers as float64 (n,). Beacons arrive by the dozen per tick: the happy
    path is set-of-types and map checks at C speed; the slow path names the culprit."""
    if type(value) is not list or len(value) != n:
        raise wire.MalformedMessage(f"{name} must be an array of {n} numbers")
    if set(map(type, value)) - _NUMBER or not all(map(math.isfinite, value)):
        for i, c in enumerate(value):
            wire.finite_float(c, f"{name}[{i}]")
    return np.array(value, dtype=np.float64)


_NUMBER = frozenset({int, float})
