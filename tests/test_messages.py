"""The robot messages (common/messages.py): every kind round-trips exactly, and every way
a payload can be wrong (kind, length, counts, numbers, ranges, secret, format version)
is a MalformedMessage naming the problem, never another exception."""

from __future__ import annotations

import itertools
import struct

import numpy as np
import pytest

from fluidswarm.agent import controller
from fluidswarm.agent.controllers.sph import Sph
from fluidswarm.agent.lockstep import LockstepRobot
from fluidswarm.common import messages, wire
from fluidswarm.common.faults import ChannelState, Zone
from fluidswarm.common.robotconfig import CONFIG_FORMAT, RobotConfig
from fluidswarm.orchestrator.loading import load, robot_config

SECRET = bytes(range(1, messages.SECRET_BYTES + 1))
CONFIG = robot_config(load("fig3_circle_obstacle"))
ZONED = ChannelState(
    0.25,
    2,
    1,
    zones=(Zone(((0.0, 1.0), (5.0, 6.0)), 0.5, None, 3), Zone(None, None, 4, None)),
    cuts=(((1.0, -2.0), (1.0, 2.0)),),
)
COUNTS = {k: i for i, k in enumerate(messages.REALTIME_COUNTS)}


BODIES = ((1.0, 1.5), (-2.0, 0.25), (3.0, 3.0))
SENSING = robot_config(load("fig3_circle_obstacle", {"sensing": {"range": 1.5}}))


def state(channel: ChannelState = ZONED, bodies: tuple = ()) -> bytes:
    x, v, true_x, heard_x = (1.5, -2.0), (0.25, 0.0), (1.0, 2.0), (3.0, 4.0)
    return messages.encode_state(7, 2, x, v, true_x, heard_x, channel, bodies)


def control(**changes: object) -> messages.Control:
    c = messages.Control(4, 2, (0.5, -1.0), (1000.5,), 3, 99, 1, 2, SECRET, ((1, 2), (7, 1)))
    return c._replace(**changes)


def test_every_message_round_trips_exactly() -> None:
    for channel, bodies in itertools.product((ChannelState(0.1, 0, 0), ZONED), ((), BODIES)):
        back = messages.decode_state(state(channel, bodies))
        assert back == messages.State(
            7, 2, (1.5, -2.0), (0.25, 0.0), (1.0, 2.0), (3.0, 4.0), channel, bodies
        )
    assert messages.decode_state(messages.encode_stop("run over")) == messages.Stop("run over")
    b = messages.Beacon(5, 3, (1.0, 2.0, 0.1, -0.2, 1010.0, 55.0), (1.5, 2.5))
    assert messages.decode_beacon(messages.encode_beacon(b.tick, 3, b.beacon, b.true_x)) == b
    for width in (0, 1, messages.MAX_BEACON_FIELDS):
        b = messages.Beacon(5, 3, tuple(float(i) for i in range(width)), (1.5, 2.5))
        payload = messages.encode_beacon(b.tick, 3, b.beacon, b.true_x)
        assert messages.decode_beacon(payload, width) == messages.decode_beacon(payload) == b
    for c in (
        control(),
        control(late_from=()),
        control(telemetry=()),
        control(telemetry=(1.0, -2.0, 3.5), sent=False),
    ):
        assert messages.decode_control(messages.encode_control(c), len(c.telemetry)) == c
    for tele, sent in (((999.0,), True), ((), False), ((1.0, 2.0), True)):
        r = messages.RealtimeControl(9, 8, 2, (0.5, 0.25), tele, COUNTS, SECRET, sent)
        assert messages.decode_realtime_control(messages.encode_realtime_control(r)) == r
    f = messages.Failure(12, 3, "step raised ZeroDivisionError: division by zero", SECRET)
    for decode in (messages.decode_control, messages.decode_realtime_control):
        assert decode(messages.encode_failure(f), 1) == f
    long = messages.Failure(0, 1, "é" * messages.MAX_FAILURE_BYTES, SECRET)
    assert len(messages.decode_failure(messages.encode_failure(long)).text.encode()) <= 2048
    assert messages.decode_hello(messages.encode_hello(messages.Hello(SECRET))).secret == SECRET
    refusal = messages.Refusal("assignment format 9")
    assert messages.decode_hello(messages.encode_hello(refusal)) == refusal
    for config in (CONFIG, SENSING):
        a = messages.Assignment(3, 81, (1.0, 2.0), config, "realtime", 0.5, 5)
        assert messages.decode_assignment(messages.encode_assignment(a)) == a
    assert SENSING.sensing_range == 1.5 and CONFIG.sensing_range == 0.0
    assert CONFIG.controller.use == "sph" and CONFIG.controller.beacon == Sph.beacon


def test_the_caps_are_the_controller_interface_s() -> None:
    assert messages.MAX_BEACON_FIELDS == controller.MAX_BEACON_FIELDS
    assert messages.MAX_TELEMETRY == controller.MAX_TELEMETRY
    with pytest.raises(ValueError, match="0 to 32 floats"):
        messages.encode_beacon(1, 2, (0.0,) * 33, (0.0, 0.0))


def test_the_fixed_layouts_are_small() -> None:
    """What a robot decodes ~20 times per control step: no keys, no per-field tags."""
    assert len(messages.encode_beacon(1, 2, (0.0,) * 6, (0.0, 0.0))) == 77
    assert len(state(ChannelState(0.0, 0, 0))) == 107
    assert len(state(ChannelState(0.0, 0, 0), BODIES)) == 107 + 16 * 3
    assert len(messages.encode_control(control(late_from=(), telemetry=()))) == 69
    assert len(messages.encode_control(control(late_from=()))) == 69 + 8
    assert len(messages.encode_switch(SECRET, 3, 10, 1)) == 26


def mutated(payload: bytes, at: int, fmt: str, value: object) -> bytes:
    b = bytearray(payload)
    struct.pack_into(fmt, b, at, value)
    return bytes(b)


@pytest.mark.parametrize(
    "payload, match",
    [
        (b"", "empty"),
        (b"Q" + state()[1:], "kind"),
        (state()[:-1], "bytes"),
        (state() + b"\0", "bytes"),
        (mutated(state(), 1, "<q", -1), "tick"),
        (mutated(state(), 9, "<q", 7), "heard_tick"),
        (mutated(state(), 17, "<d", float("nan")), "finite"),
        (mutated(state(), 81, "<d", 1.5), "loss"),
        (mutated(state(), 89, "<i", -1), "latency"),
        (mutated(state(), 97, "<H", 65), "at most"),
        (mutated(state(), 107, "<B", 16), "flags"),
        (mutated(state(bodies=BODIES), 101, "<H", 257), "at most 256 bodies"),
        (mutated(state(bodies=BODIES), 101, "<H", 2), "bytes"),
        (state(bodies=BODIES)[:-8], "bytes"),
        (mutated(state(bodies=BODIES), len(state()) + 24, "<d", float("inf")), "bodies"),
        (b"X" + b"\xff\xfe", "UTF-8"),
        (messages.encode_switch(SECRET, 3, 10, 1)[:-1], "switch of 25 bytes"),
        (messages.encode_switch(SECRET, 3, 10, 1) + b"\0", "switch of 27 bytes"),
        (mutated(messages.encode_switch(SECRET, 3, 10, 1), 1, "<q", -2), "switch tick"),
    ],
)
def test_a_bad_state_is_malformed(payload: bytes, match: str) -> None:
    with pytest.raises(wire.MalformedMessage, match=match):
        messages.decode_state(payload)


def test_a_switch_is_authentic_only_under_its_slot_s_secret() -> None:
    """The MAC covers the slot, the tick and the program: a switch cannot be forged
    without the secret, nor replayed for another robot, tick or program."""
    s = messages.decode_state(messages.encode_switch(SECRET, 3, 10, 1))
    assert s == messages.Switch(10, 1, s.mac) and messages.authentic_switch(s, SECRET, 3)
    other = bytes(16 - len(b"x")) + b"x"
    assert not messages.authentic_switch(s, other, 3)
    assert not messages.authentic_switch(s, SECRET, 4)
    assert not messages.authentic_switch(s._replace(tick=11), SECRET, 3)
    assert not messages.authentic_switch(s._replace(program=2), SECRET, 3)


def test_bad_beacons_and_controls_are_malformed() -> None:
    beacon = messages.encode_beacon(1, 2, (0.0,) * 6, (0.0, 0.0))
    for bad in (beacon[:-1], beacon + b"\0", b"C" + beacon[1:], mutated(beacon, 13, "<d", np.inf)):
        with pytest.raises(wire.MalformedMessage):
            messages.decode_beacon(bad, 6)
    # A beacon of another controller's layout (one float more or less): never misread.
    for width in (5, 7):
        with pytest.raises(wire.MalformedMessage, match=f"{width} floats"):
            messages.decode_beacon(beacon, width)
    c = messages.encode_control(control())  # one telemetry float, then two late pairs
    cases = [
        c[:-1],
        c + b"\0\0\0\0",
        mutated(c, 1, "<q", -2),  # below READY_TICK
        mutated(c, 17, "<d", float("inf")),
        mutated(c, 33, "<B", 2),  # an unknown flag
        mutated(c, 69, "<d", float("nan")),  # the telemetry
        mutated(c, 66, "<B", 2),  # two telemetry floats announced, one there
        mutated(c, 67, "<H", messages.MAX_LATE_SENDERS + 1),
        mutated(c, 77, "<I", 9),  # senders not ascending
        mutated(c, 81, "<I", 0),  # a count of 0
    ]
    for bad in cases:
        with pytest.raises(wire.MalformedMessage):
            messages.decode_control(bad, 1)
    with pytest.raises(wire.MalformedMessage, match="telemetry"):
        messages.decode_control(c, 2)  # the run's controller reports two
    r = messages.encode_realtime_control(
        messages.RealtimeControl(9, 8, 2, (0.5, 0.25), (999.0,), COUNTS, SECRET)
    )
    for bad in (r[:-1], mutated(r, 1, "<q", -1), mutated(r, 21, "<d", float("nan"))):
        with pytest.raises(wire.MalformedMessage):
            messages.decode_realtime_control(bad, 1)
    f = messages.encode_failure(messages.Failure(3, 1, "boom", SECRET))
    for bad in (f[:-1], f + b"x", mutated(f, 1, "<q", -5), f[:-4] + b"\xff\xfe\xfd\xfc"):
        with pytest.raises(wire.MalformedMessage):
            messages.decode_control(bad, 1)


def test_random_bytes_never_raise_anything_but_malformed() -> None:
    rng = np.random.default_rng(2)
    decoders = [
        messages.decode_state,
        messages.decode_beacon,
        lambda p: messages.decode_beacon(p, 6),
        messages.decode_control,
        messages.decode_realtime_control,
        messages.decode_hello,
        messages.decode_assignment,
    ]
    seeds = [
        state(),
        messages.encode_control(control()),
        messages.encode_beacon(1, 2, (0.0,) * 6, (0.0, 0.0)),
    ]
    for _ in range(400):
        if rng.random() < 0.5:
            payload = rng.bytes(int(rng.integers(0, 200)))
        else:  # a real payload with a few bytes flipped
            b = bytearray(seeds[int(rng.integers(len(seeds)))])
            for i in rng.integers(0, len(b), size=3):
                b[i] ^= int(rng.integers(1, 256))
            payload = bytes(b)
        for decode in decoders:
            try:
                decode(payload)
            except wire.MalformedMessage:
                pass


@pytest.mark.parametrize("secret", [None, "0123456789abcdef", SECRET[:-1], SECRET + b"x", 7])
def test_a_wrong_secret_in_a_hello_is_malformed(secret: object) -> None:
    with pytest.raises(wire.MalformedMessage, match="secret"):
        messages.decode_hello(wire.encode({"secret": secret}))
    with pytest.raises(wire.MalformedMessage, match="zero"):
        messages.decode_hello(messages.encode_hello(messages.Hello(messages.NO_SECRET)))


def test_an_assignment_of_another_format_is_refused_by_name() -> None:
    good = wire.decode_map(
        messages.encode_assignment(messages.Assignment(0, 4, (0.0, 0.0), CONFIG)), 1 << 20
    )
    with pytest.raises(
        messages.UnknownFormat, match=f"format 99, this robot knows format {CONFIG_FORMAT}"
    ):
        messages.decode_assignment(wire.encode(good | {"format": 99}))
    for change in (
        {"slot": 4},
        {"mode": "fast"},
        {"time_scale": 0.0},
        {"start_tick": -1},
        {"x0": [0.0]},
        {"extra": 1},
    ):
        with pytest.raises(wire.MalformedMessage):
            messages.decode_assignment(wire.encode(good | change))


@pytest.mark.parametrize(
    "path, value, match",
    [
        (("controller", "use"), 3, "config.controller.use"),
        (("controller", "params"), [1], "config.controller.params"),
        (("controller", "params"), {"k": [1.0]}, "config.controller.params"),
        (("controller", "beacon"), "x", "config.controller.beacon"),
        (("controller", "uses_field"), 1, "uses_field"),
        (("radio", "loss"), 1.5, "config.radio.loss"),
        (("radio", "max_age"), 0, "max_age"),
        (("field_query",), "both", "field_query"),
        (("period",), 0, "config.period"),
        (("dt",), -0.01, "config.dt"),
        (("controller",), 1.0, "config.controller must be a map"),
    ],
)
def test_a_bad_config_names_its_key(path: tuple[str, ...], value: object, match: str) -> None:
    m = CONFIG.to_wire()
    node = m
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    with pytest.raises(wire.MalformedMessage, match=match):
        RobotConfig.from_wire(m)
    m = CONFIG.to_wire()
    del m["radio"]["seed"]
    with pytest.raises(wire.MalformedMessage, match="missing seed"):
        RobotConfig.from_wire(m)


def test_a_robot_counts_late_beacons_per_sender() -> None:
    robot = LockstepRobot(CONFIG, 0, Sph)
    robot.tick = 5
    for sender, tick in [(3, 4), (3, 2), (9, 4), (9, 5), (0, 1)]:
        robot.buffer(messages.Beacon(tick, sender, (1.0,) * 6, (0.0, 0.0)))
    assert robot.late == 3 and robot.late_from == {3: 2, 9: 1}  # its own beacon is dropped
