"""The robot messages, strict both ways (docs/protocol.md has the byte layouts).

Per tick, hot: state (orchestrator -> robot), beacon (robot -> robots), control (robot
-> orchestrator), real-time control; once, a controller's failure (robot ->
orchestrator); at a compromise fault, a switch (orchestrator -> robot, authenticated
with the robot's slot secret). Beacons carry the run's controller's W floats and controls its M
telemetry floats: both counts are in every robot's assignment, and a payload of another
length is malformed. These are fixed-layout little-endian binaries
(`struct`): one robot with ~18 neighbours decodes ~20 of them per control step, and a
fixed layout costs a fraction of a msgpack map's decode and checks. Every payload starts
with a one-byte kind; its length must be exactly what its kind and counts say; every
float must be finite, every count within its cap. Anything else raises
`wire.MalformedMessage` naming the problem: receivers drop and count it.

Once per robot, cold: hello (robot -> orchestrator: its slot secret, or its refusal of
an assignment) and assignment (orchestrator -> robot: slot, start, time mode, and its
`RobotConfig` with a format version) are msgpack maps (common.wire).

Units: metres and seconds in the scenario's world frame; u in m/s^2.
Vectors are (x, y) tuples of floats: a robot's hot path has no numpy in it.
"""

from __future__ import annotations

import hmac
import itertools
import math
import struct
from typing import Any, NamedTuple

from fluidswarm.common import wire
from fluidswarm.common.channel import ChannelState, Zone
from fluidswarm.common.robotconfig import CONFIG_FORMAT, RobotConfig

Vec = tuple[float, float]

MAX_BEACON_FIELDS = 32
"""Floats a beacon may carry (agent.controller.MAX_BEACON_FIELDS; tested equal)."""
MAX_TELEMETRY = 32
"""Telemetry floats a control may carry (agent.controller.MAX_TELEMETRY; tested equal)."""
MAX_FAILURE_BYTES = 2048
"""The text of a controller failure, at most (the whole traceback is in the robot's log)."""
MAX_ASSIGN_BYTES = 64 * 1024
MAX_HELLO_BYTES = 1024
MODES = ("lockstep", "realtime")
KILLED = "killed"
"""The stop reason that makes a robot process die at once (a kill fault where the
orchestrator cannot signal the process itself, e.g. in another container)."""
READY_TICK = -1
"""The tick of the control a robot sends once it is subscribed and ready for tick 0."""
MAX_LATE_SENDERS = 1024
"""Senders a control may name in late_from (a robot hears a few dozen; keeps it small)."""
MAX_ZONES = 64
"""Channel zones or cuts one state may carry (a fault schedule rarely has more than a few)."""
MAX_BODIES = 256
"""At most this many sensed bodies in a state (the nearest; orchestrator.sim.sensing)."""
MAX_STOP_BYTES = 256
SECRET_BYTES = 16
"""A robot's slot secret: 128 random bits, drawn by the robot process when it starts."""
NO_SECRET = bytes(SECRET_BYTES)
"""The all-zero secret: well-formed, never accepted (no hello may announce it)."""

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
    "switches_refused",
)
"""What a real-time robot counts since it started (agent/realtime.py defines each)."""

# Kinds (first byte) of the binary messages.
STATE, STOP, BEACON, CONTROL, REALTIME_CONTROL, FAILURE = b"S", b"X", b"B", b"C", b"R", b"F"
SWITCH = b"W"
MAC_BYTES = 16
"""A switch's authentication tag: HMAC-SHA256 under the slot secret, cut to 128 bits."""
SENT = 1
"""A control's flags: bit 0, the robot broadcast a beacon at this step."""

_STATE = struct.Struct("<cqq8dd2iHHHI")
"""kind, tick, heard tick, x, y, vx, vy, true x, y, heard x, y, channel loss, latency,
jitter, zones, cuts, bodies, field version; then the zones, the cuts, the bodies."""
_BODY = struct.Struct("<2d")
_ZONE = struct.Struct("<B4dd2i")
"""flags (1 rect, 2 loss, 4 latency, 8 jitter: which are set), rect x0 y0 x1 y1, loss,
latency, jitter (unset ones are 0)."""
_CUT = struct.Struct("<4d")
_BEACON_HEAD = struct.Struct("<cqI")
"""kind, tick, sender slot; then the controller's W beacon floats and the sender's true
x, y (the radio layer's trailer)."""
_CONTROL = struct.Struct("<cqII2dB4I16sBH")
"""kind, tick, slot, pid, ux, uy, flags, malformed, field_failures, late, switches
refused, secret, then the
counts of the telemetry floats and of the (sender, count) pairs that follow, in that
order."""
_LATE = struct.Struct("<II")
_REALTIME = struct.Struct(f"<cqqI2dB{len(REALTIME_COUNTS)}I16sB")
"""kind, loop, state_tick, slot, ux, uy, flags, the counts, secret, the count of the
telemetry floats that follow."""
_FAILURE = struct.Struct("<cqI16sH")
"""kind, tick, slot, secret, the length of the UTF-8 text that follows."""
_SWITCH = struct.Struct("<cqB16s")
"""kind, tick, program, MAC."""
_SIGNED = struct.Struct("<4sIqB")
"""What a switch's MAC covers: a domain tag, the slot, the tick, the program."""


class Hello(NamedTuple):
    """Robot process -> orchestrator on hello/<zid>, before its join token: the secret
    (SECRET_BYTES) that every control of the slot this process is given must carry. Robots
    cannot subscribe to hello or control keys (common/security.py), so only this process
    and the orchestrator know it (docs/security.md)."""

    secret: bytes


class Refusal(NamedTuple):
    """Robot process -> orchestrator on hello/<zid>: why it cannot take its assignment
    (e.g. a format version it does not know); it exits after sending it."""

    reason: str


class Assignment(NamedTuple):
    """Orchestrator -> robot process: its slot among n, its true start position x0 (m),
    so it can subscribe to its beacon cells before its first tick, the time mode
    ("lockstep" or "realtime"), for "realtime" the time scale (simulated seconds per wall
    second), the tick it starts at (0, or the tick of a restart: its controller's keyed
    draws in construction are those of that tick) and its RobotConfig. The robot gets no
    fault schedule: it learns of a channel change when it takes effect."""

    slot: int
    n: int
    x0: Vec
    config: RobotConfig
    mode: str = "lockstep"
    time_scale: float = 1.0
    start_tick: int = 0


class State(NamedTuple):
    """Orchestrator -> robot at tick k: sensed x, v for the controller; for the radio
    layer only, the true x now, the tick of the previous control step (heard_tick), the
    true x then and the channel of that step: the radio layer hears the beacons sent at
    heard_tick where the robot truly was then, through that channel (the orchestrator
    owns the channel and its faults); the field version of tick k, which the robot asks
    the field service for (common/fieldversions.py; 0 without movers in the field)."""

    tick: int
    heard_tick: int
    x: Vec
    v: Vec
    true_x: Vec
    heard_x: Vec
    channel: ChannelState
    bodies: tuple[Vec, ...] = ()
    field_version: int = 0


class Stop(NamedTuple):
    """Orchestrator -> robot, on the state key: the run is over."""

    reason: str


class Switch(NamedTuple):
    """Orchestrator -> robot, on the state key: from `tick` on, run program `program` (0:
    the robot's own controller; i >= 1: its assignment's `alternates[i - 1]`), a new
    instance of it constructed at `tick` (a compromise fault, or its restore). `mac`
    proves the orchestrator sent it: HMAC-SHA256 of the slot, tick and program under the
    robot's slot secret (`switch_mac`), which only the robot and the orchestrator know."""

    tick: int
    program: int
    mac: bytes


class Beacon(NamedTuple):
    """Robot -> robots: the beacon of `sender` at `tick` (its controller's W floats, in
    the controller's declared order), and the true position its radio layer attached
    (only the receiving radio layer reads it)."""

    tick: int
    sender: int
    beacon: tuple[float, ...]
    true_x: Vec


class Control(NamedTuple):
    """Robot -> orchestrator: u of `tick` (READY_TICK: ready, u unused), the controller's
    telemetry for the record, and its process's counters so far: its pid (so the
    orchestrator can kill it for real), payloads dropped as malformed, field queries that
    got no answer, beacons that came too late for their tick (in all, and per sender
    slot in late_from: (sender, count) pairs, ascending sender, counts > 0); the secret
    of its hello, which proves the slot is its own (a control whose secret is not the
    slot's is refused); whether it broadcast a beacon at this step (`sent`); the switches
    it refused (unauthentic, or for a program it does not have)."""

    tick: int
    slot: int
    u: Vec
    telemetry: tuple[float, ...]
    malformed: int
    pid: int = 0
    field_failures: int = 0
    late: int = 0
    secret: bytes = NO_SECRET
    late_from: tuple[tuple[int, int], ...] = ()
    sent: bool = True
    switches_refused: int = 0


class RealtimeControl(NamedTuple):
    """Robot -> orchestrator in real-time mode: u from the robot's loop iteration `loop`
    (also the sequence number of the beacon sent with it), computed from the newest state
    it had, of tick `state_tick`; its telemetry for the record; its cumulative counts
    (REALTIME_COUNTS, each an integer >= 0); the secret as in Control; whether it
    broadcast a beacon."""

    loop: int
    state_tick: int
    slot: int
    u: Vec
    telemetry: tuple[float, ...]
    counts: dict[str, int]
    secret: bytes = NO_SECRET
    sent: bool = True


class Failure(NamedTuple):
    """Robot -> orchestrator, on the control key: its controller failed at `tick` (it
    raised, or returned what cannot be used); `text` says how (the whole traceback is in
    the robot's log). The process exits after sending it; the run stops."""

    tick: int
    slot: int
    text: str
    secret: bytes = NO_SECRET


# ---------------------------------------------------------------- hello, assignment


def encode_hello(h: Hello | Refusal) -> bytes:
    if isinstance(h, Refusal):
        return wire.encode({"refused": h.reason})
    return wire.encode({"secret": _secret(h.secret)})


def decode_hello(payload: bytes | None) -> Hello | Refusal:
    """A hello or a refusal; the all-zero secret is malformed (it would be guessable)."""
    m = wire.decode_map(payload, MAX_HELLO_BYTES)
    if "refused" in m:
        wire.require_keys(m, {"refused"})
        if type(m["refused"]) is not str:
            raise wire.MalformedMessage("refused must be a string")
        return Refusal(m["refused"])
    wire.require_keys(m, {"secret"})
    secret = _secret(m["secret"])
    if secret == NO_SECRET:
        raise wire.MalformedMessage("secret must not be all zero")
    return Hello(secret)


def encode_assignment(a: Assignment) -> bytes:
    return wire.encode(
        {
            "format": CONFIG_FORMAT,
            "slot": a.slot,
            "n": a.n,
            "x0": [float(a.x0[0]), float(a.x0[1])],
            "mode": a.mode,
            "time_scale": float(a.time_scale),
            "start_tick": a.start_tick,
            "config": a.config.to_wire(),
        }
    )


class UnknownFormat(wire.MalformedMessage):
    """An assignment of a format version this program does not know."""


def decode_assignment(payload: bytes | None) -> Assignment:
    """An assignment; UnknownFormat (a MalformedMessage) if its format is not ours."""
    m = wire.decode_map(payload, MAX_ASSIGN_BYTES)
    if type(m.get("format")) is not int or m["format"] != CONFIG_FORMAT:
        raise UnknownFormat(
            f"assignment format {m.get('format')!r}, this robot knows format {CONFIG_FORMAT}"
        )
    wire.require_keys(
        m, {"format", "slot", "n", "x0", "mode", "time_scale", "start_tick", "config"}
    )
    n = wire.integer(m["n"], "n", 1)
    slot = wire.integer(m["slot"], "slot", 0)
    if slot >= n:
        raise wire.MalformedMessage(f"slot {slot} out of range for n = {n}")
    if m["mode"] not in MODES:
        raise wire.MalformedMessage(f"mode must be one of {MODES}, got {m['mode']!r}")
    time_scale = wire.at_least(m["time_scale"], "time_scale", 0.0, strict=True)
    x0 = m["x0"]
    if type(x0) is not list or len(x0) != 2:
        raise wire.MalformedMessage("x0 must be an array of 2 numbers")
    return Assignment(
        slot,
        n,
        (wire.finite_float(x0[0], "x0[0]"), wire.finite_float(x0[1], "x0[1]")),
        RobotConfig.from_wire(m["config"]),
        m["mode"],
        time_scale,
        wire.integer(m["start_tick"], "start_tick", 0),
    )


# ---------------------------------------------------------------- state, stop


def encode_state(
    tick: int,
    heard_tick: int,
    x: Vec,
    v: Vec,
    true_x: Vec,
    heard_x: Vec,
    channel: ChannelState,
    bodies: tuple[Vec, ...] = (),
    field_version: int = 0,
) -> bytes:
    """The state of one robot at `tick` (each vector two floats, m or m/s), with the
    sensed positions of the bodies around it (m, at most MAX_BODIES) and the tick's
    field version."""
    head = _STATE.pack(
        STATE,
        tick,
        heard_tick,
        x[0],
        x[1],
        v[0],
        v[1],
        true_x[0],
        true_x[1],
        heard_x[0],
        heard_x[1],
        channel.loss,
        channel.latency,
        channel.jitter,
        len(channel.zones),
        len(channel.cuts),
        len(bodies),
        field_version,
    )
    if channel.plain and not bodies:
        return head
    parts = [head]
    for z in channel.zones:
        flags = (
            (z.rect is not None)
            | (z.loss is not None) << 1
            | (z.latency is not None) << 2
            | (z.jitter is not None) << 3
        )
        (x0, y0), (x1, y1) = z.rect if z.rect is not None else ((0.0, 0.0), (0.0, 0.0))
        parts.append(
            _ZONE.pack(flags, x0, y0, x1, y1, z.loss or 0.0, z.latency or 0, z.jitter or 0)
        )
    parts += [_CUT.pack(a[0], a[1], b[0], b[1]) for a, b in channel.cuts]
    parts += [_BODY.pack(b[0], b[1]) for b in bodies]
    return b"".join(parts)


def encode_stop(reason: str) -> bytes:
    """A stop with its reason, cut to MAX_STOP_BYTES at a character boundary."""
    cut = reason.encode()[:MAX_STOP_BYTES].decode(errors="ignore")
    return STOP + cut.encode()


def switch_mac(secret: bytes, slot: int, tick: int, program: int) -> bytes:
    """The MAC of a switch of robot `slot` to `program` at `tick` under its slot secret."""
    signed = _SIGNED.pack(b"fsw1", slot, tick, program)
    return hmac.digest(secret, signed, "sha256")[:MAC_BYTES]


def encode_switch(secret: bytes, slot: int, tick: int, program: int) -> bytes:
    """A switch of robot `slot` (whose secret is `secret`) to `program` at `tick`."""
    return _SWITCH.pack(SWITCH, tick, program, switch_mac(secret, slot, tick, program))


def authentic_switch(s: Switch, secret: bytes, slot: int) -> bool:
    """True if `s` carries the MAC of robot `slot`'s secret (constant-time compare)."""
    return hmac.compare_digest(s.mac, switch_mac(secret, slot, s.tick, s.program))


def decode_state(payload: bytes | None) -> State | Stop | Switch:
    """A state, a stop or a switch (all come on the state key). A switch is only
    well-formed here: whether it is authentic is the robot's check (`authentic_switch`)."""
    if not payload:
        raise wire.MalformedMessage("empty payload: expected a state, a stop or a switch")
    kind = payload[:1]
    if kind == SWITCH:
        if len(payload) != _SWITCH.size:
            raise wire.MalformedMessage(f"switch of {len(payload)} bytes, expected {_SWITCH.size}")
        _, tick, program, mac = _SWITCH.unpack(payload)
        if tick < 0:
            raise wire.MalformedMessage(f"switch tick must be >= 0, got {tick}")
        return Switch(tick, program, mac)
    if kind == STOP:
        if len(payload) > 1 + MAX_STOP_BYTES:
            raise wire.MalformedMessage(f"stop reason over {MAX_STOP_BYTES} bytes")
        try:
            return Stop(payload[1:].decode())
        except UnicodeDecodeError:
            raise wire.MalformedMessage("stop reason is not UTF-8") from None
    if kind != STATE:
        raise wire.MalformedMessage(
            f"expected a state (S), stop (X) or switch (W), got kind {kind!r}"
        )
    if len(payload) < _STATE.size:
        raise wire.MalformedMessage(f"state of {len(payload)} bytes, at least {_STATE.size}")
    f = _STATE.unpack_from(payload)
    tick, heard_tick, zones, cuts, nbodies = f[1], f[2], f[14], f[15], f[16]
    if zones > MAX_ZONES or cuts > MAX_ZONES:
        raise wire.MalformedMessage(f"a state carries at most {MAX_ZONES} zones and cuts")
    if nbodies > MAX_BODIES:
        raise wire.MalformedMessage(f"a state carries at most {MAX_BODIES} bodies, got {nbodies}")
    at_bodies = _STATE.size + zones * _ZONE.size + cuts * _CUT.size
    size = at_bodies + nbodies * _BODY.size
    if len(payload) != size:
        raise wire.MalformedMessage(f"state of {len(payload)} bytes, expected {size}")
    _finite(f[3:12], "state")
    if tick < 0 or heard_tick >= tick:
        raise wire.MalformedMessage(
            f"tick must be >= 0 and heard_tick < tick, got tick {tick}, heard_tick {heard_tick}"
        )
    channel = ChannelState(
        _probability(f[11], "channel loss"),
        _natural(f[12], "channel latency"),
        _natural(f[13], "channel jitter"),
        _zones(payload, _STATE.size, zones),
        _cuts(payload, _STATE.size + zones * _ZONE.size, cuts),
    )
    bodies = ()
    if nbodies:
        flat = struct.unpack_from(f"<{2 * nbodies}d", payload, at_bodies)
        _finite(flat, "state bodies")
        bodies = tuple(zip(flat[0::2], flat[1::2], strict=True))
    return State(
        tick, heard_tick, (f[3], f[4]), (f[5], f[6]), (f[7], f[8]), (f[9], f[10]), channel, bodies,
        f[17],
    )  # fmt: skip


def _zones(payload: bytes, at: int, count: int) -> tuple[Zone, ...]:
    out = []
    for i in range(count):
        flags, x0, y0, x1, y1, loss, latency, jitter = _ZONE.unpack_from(payload, at)
        at += _ZONE.size
        if flags > 15:
            raise wire.MalformedMessage(f"zone {i}: unknown flags {flags}")
        _finite((x0, y0, x1, y1, loss), f"zone {i}")
        out.append(
            Zone(
                ((x0, y0), (x1, y1)) if flags & 1 else None,
                _probability(loss, f"zone {i} loss") if flags & 2 else None,
                _natural(latency, f"zone {i} latency") if flags & 4 else None,
                _natural(jitter, f"zone {i} jitter") if flags & 8 else None,
            )
        )
    return tuple(out)


def _cuts(payload: bytes, at: int, count: int) -> tuple[tuple[Vec, Vec], ...]:
    out = []
    for i in range(count):
        x0, y0, x1, y1 = _CUT.unpack_from(payload, at + i * _CUT.size)
        _finite((x0, y0, x1, y1), f"cut {i}")
        out.append(((x0, y0), (x1, y1)))
    return tuple(out)


# ---------------------------------------------------------------- beacon

_beacon_structs: dict[int, struct.Struct] = {}


def _beacon_struct(width: int) -> struct.Struct:
    """kind, tick, sender, `width` beacon floats, true x, y."""
    st = _beacon_structs.get(width)
    if st is None:
        if not 0 <= width <= MAX_BEACON_FIELDS:
            raise ValueError(f"a beacon carries 0 to {MAX_BEACON_FIELDS} floats, not {width}")
        st = _beacon_structs[width] = struct.Struct(f"<cqI{width + 2}d")
    return st


_FLOATS = [struct.Struct(f"<{m}d") for m in range(MAX_TELEMETRY + 1)]
"""m little-endian float64: a control's telemetry (m <= MAX_TELEMETRY, checked first)."""


def encode_beacon(tick: int, sender: int, beacon: tuple[float, ...], true_x: Vec) -> bytes:
    return _beacon_struct(len(beacon)).pack(BEACON, tick, sender, *beacon, true_x[0], true_x[1])


def decode_beacon(payload: bytes | None, width: int | None = None) -> Beacon:
    """A beacon of `width` floats (the run's controller's; None: whatever its length
    says, for tools that watch the bus)."""
    # The hot path of a robot (a dozen per control step): one length test, one unpack,
    # one sum for finiteness; the slow paths only run to name the problem.
    if width is None:
        width = (len(payload or b"") - _BEACON_HEAD.size) // 8 - 2
        if not 0 <= width <= MAX_BEACON_FIELDS:
            width = 0  # then the length test below names the problem
    st = _beacon_struct(width)
    if not payload or len(payload) != st.size or payload[0] != _BEACON_KIND:
        raise wire.MalformedMessage(
            f"expected a beacon of {st.size} bytes ({width} floats) starting with B, got "
            f"{len(payload or b'')} bytes"
        )
    f = st.unpack(payload)
    if not _isfinite(sum(f[3:])):
        _finite(f[3:], "beacon")
    if f[1] < 0:
        raise wire.MalformedMessage(f"tick must be >= 0, got {f[1]}")
    return Beacon(f[1], f[2], f[3:-2], (f[-2], f[-1]))


_BEACON_KIND = BEACON[0]
_isfinite = math.isfinite


# ---------------------------------------------------------------- controls


def encode_control(c: Control) -> bytes:
    head = _CONTROL.pack(
        CONTROL,
        c.tick,
        c.slot,
        c.pid,
        c.u[0],
        c.u[1],
        SENT if c.sent else 0,
        c.malformed,
        c.field_failures,
        c.late,
        c.switches_refused,
        _secret(c.secret),
        len(c.telemetry),
        len(c.late_from),
    )
    tele = _FLOATS[len(c.telemetry)].pack(*c.telemetry)
    return head + tele + b"".join(_LATE.pack(s, n) for s, n in c.late_from)


def decode_control(payload: bytes | None, telemetry: int | None = None) -> Control | Failure:
    """A control with `telemetry` floats (the run's controller's; None: any number), or a
    robot's Failure."""
    if payload and payload[:1] == FAILURE:
        return decode_failure(payload)
    if not payload or payload[:1] != CONTROL or len(payload) < _CONTROL.size:
        raise wire.MalformedMessage(
            f"expected a control of at least {_CONTROL.size} bytes starting with C"
        )
    f = _CONTROL.unpack_from(payload)
    m, late = f[12], f[13]
    if m > MAX_TELEMETRY or (telemetry is not None and m != telemetry):
        want = f"{telemetry}" if telemetry is not None else f"at most {MAX_TELEMETRY}"
        raise wire.MalformedMessage(f"control with {m} telemetry values, expected {want}")
    if late > MAX_LATE_SENDERS:
        raise wire.MalformedMessage(f"late_from: at most {MAX_LATE_SENDERS} senders, got {late}")
    size = _CONTROL.size + 8 * m + late * _LATE.size
    if len(payload) != size:
        raise wire.MalformedMessage(f"control of {len(payload)} bytes, expected {size}")
    if f[6] > SENT:
        raise wire.MalformedMessage(f"control flags {f[6]}: unknown bits")
    tele = _FLOATS[m].unpack_from(payload, _CONTROL.size)
    if not math.isfinite(f[4] + f[5] + sum(tele)):
        _finite((f[4], f[5], *tele), "control")
    if f[1] < READY_TICK:
        raise wire.MalformedMessage(f"tick must be >= {READY_TICK}, got {f[1]}")
    pairs: tuple[tuple[int, int], ...] = ()
    if late:
        pairs = tuple(_LATE.iter_unpack(payload[_CONTROL.size + 8 * m :]))
        if any(n < 1 for _, n in pairs) or any(a[0] >= b[0] for a, b in itertools.pairwise(pairs)):
            raise wire.MalformedMessage("late_from: senders ascending and distinct, counts >= 1")
    return Control(
        f[1], f[2], (f[4], f[5]), tele, f[7], f[3], f[8], f[9], f[11], pairs, bool(f[6] & SENT),
        f[10],
    )  # fmt: skip


def encode_realtime_control(c: RealtimeControl) -> bytes:
    head = _REALTIME.pack(
        REALTIME_CONTROL,
        c.loop,
        c.state_tick,
        c.slot,
        c.u[0],
        c.u[1],
        SENT if c.sent else 0,
        *(c.counts[k] for k in REALTIME_COUNTS),
        _secret(c.secret),
        len(c.telemetry),
    )
    return head + _FLOATS[len(c.telemetry)].pack(*c.telemetry)


def decode_realtime_control(
    payload: bytes | None, telemetry: int | None = None
) -> RealtimeControl | Failure:
    """A real-time control with `telemetry` floats (None: any number), or a Failure."""
    if payload and payload[:1] == FAILURE:
        return decode_failure(payload)
    if not payload or len(payload) < _REALTIME.size or payload[:1] != REALTIME_CONTROL:
        raise wire.MalformedMessage(
            f"expected a real-time control of at least {_REALTIME.size} bytes starting with R"
        )
    f = _REALTIME.unpack_from(payload)
    m = f[-1]
    if m > MAX_TELEMETRY or (telemetry is not None and m != telemetry):
        want = f"{telemetry}" if telemetry is not None else f"at most {MAX_TELEMETRY}"
        raise wire.MalformedMessage(f"real-time control with {m} telemetry values, expected {want}")
    if len(payload) != _REALTIME.size + 8 * m:
        raise wire.MalformedMessage(
            f"real-time control of {len(payload)} bytes, expected {_REALTIME.size + 8 * m}"
        )
    if f[6] > SENT:
        raise wire.MalformedMessage(f"control flags {f[6]}: unknown bits")
    tele = _FLOATS[m].unpack_from(payload, _REALTIME.size)
    _finite((f[4], f[5], *tele), "real-time control")
    if f[1] < 0 or f[2] < 0:
        raise wire.MalformedMessage("loop and state_tick must be >= 0")
    counts = dict(zip(REALTIME_COUNTS, f[7:-2], strict=True))
    return RealtimeControl(f[1], f[2], f[3], (f[4], f[5]), tele, counts, f[-2], bool(f[6] & SENT))


def encode_failure(f: Failure) -> bytes:
    """A failure, its text cut to MAX_FAILURE_BYTES at a character boundary."""
    text = f.text.encode()[:MAX_FAILURE_BYTES].decode(errors="ignore").encode()
    return _FAILURE.pack(FAILURE, f.tick, f.slot, _secret(f.secret), len(text)) + text


def decode_failure(payload: bytes) -> Failure:
    if len(payload) < _FAILURE.size:
        raise wire.MalformedMessage(f"failure of {len(payload)} bytes, at least {_FAILURE.size}")
    _, tick, slot, secret, n = _FAILURE.unpack_from(payload)
    if n > MAX_FAILURE_BYTES or len(payload) != _FAILURE.size + n:
        raise wire.MalformedMessage(f"failure of {len(payload)} bytes with a text of {n}")
    if tick < READY_TICK:
        raise wire.MalformedMessage(f"tick must be >= {READY_TICK}, got {tick}")
    try:
        text = payload[_FAILURE.size :].decode()
    except UnicodeDecodeError:
        raise wire.MalformedMessage("failure text is not UTF-8") from None
    return Failure(tick, slot, text, secret)


# ---------------------------------------------------------------- checks


def _finite(values: tuple[float, ...], what: str) -> None:
    # One sum covers the common case; a sum that overflows is re-checked one by one.
    if math.isfinite(sum(values)):
        return
    for i, v in enumerate(values):
        if not math.isfinite(v):
            raise wire.MalformedMessage(f"{what}: number {i} is not finite ({v})")


def _probability(value: float, name: str) -> float:
    if not 0.0 <= value <= 1.0:
        raise wire.MalformedMessage(f"{name} must be in [0, 1], got {value}")
    return value


def _natural(value: int, name: str) -> int:
    if value < 0:
        raise wire.MalformedMessage(f"{name} must be >= 0, got {value}")
    return value


def _secret(value: Any) -> bytes:
    """A slot secret: exactly SECRET_BYTES of binary."""
    if type(value) is not bytes or len(value) != SECRET_BYTES:
        got = f"{len(value)} bytes" if type(value) is bytes else wire.kind_of(value)
        raise wire.MalformedMessage(f"secret must be a binary of {SECRET_BYTES} bytes, got {got}")
    return value
