"""The wire protocol's key builders and its strict msgpack validation (common/wire.py)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import msgpack
import numpy as np
import pytest

from fluidswarm.common import wire, zenohconf


def test_keys_follow_the_architecture_table() -> None:
    assert wire.join_key("r1", "abc123") == "fluidswarm/r1/join/abc123"
    assert wire.join_pattern("r1") == "fluidswarm/r1/join/*"
    assert wire.assign_key("r1", "abc123") == "fluidswarm/r1/assign/abc123"
    assert wire.state_key("r1", 7) == "fluidswarm/r1/state/7"
    assert wire.control_key("r1", 7) == "fluidswarm/r1/control/7"
    assert wire.control_pattern("r1") == "fluidswarm/r1/control/*"
    assert wire.beacon_key("r1", -2, 3) == "fluidswarm/r1/beacon/-2/3"
    assert wire.field_key("fig2_field") == "fluidswarm/fig2_field/field"
    assert wire.hello_key("r1", "abc123") == "fluidswarm/r1/hello/abc123"
    assert wire.hello_pattern("r1") == "fluidswarm/r1/hello/*"
    assert wire.state_key("r1", np.int64(4)) == "fluidswarm/r1/state/4"


@pytest.mark.parametrize("run", ["", "a/b", "a*", "x$y", "r?", "r#1"])
def test_run_names_that_are_not_one_key_chunk_are_refused(run: str) -> None:
    with pytest.raises(ValueError, match="run name"):
        wire.field_key(run)


@pytest.mark.parametrize("slot", [-1, 1.0, True, "3"])
def test_slots_must_be_non_negative_integers(slot: object) -> None:
    with pytest.raises(ValueError, match="slot"):
        wire.state_key("r", slot)  # type: ignore[arg-type]


def test_single_and_batch_requests_round_trip_exactly() -> None:
    rng = np.random.default_rng(3)
    xy = rng.uniform(-50, 50, size=(100, 2))
    batch = wire.decode_field_request(wire.encode_field_request(xy, batch=True))
    assert batch.batch and batch.xy.dtype == np.float64
    assert np.array_equal(batch.xy, xy)
    single = wire.decode_field_request(wire.encode_field_request(xy[0], batch=False))
    assert not single.batch and np.array_equal(single.xy, xy[:1])


def test_integers_are_accepted_as_coordinates() -> None:
    req = wire.decode_field_request(msgpack.packb({"points": [[1, -2], [3.5, 4]]}))
    assert req.xy.tolist() == [[1.0, -2.0], [3.5, 4.0]]
    assert wire.decode_field_request(msgpack.packb({"x": 2, "y": 0})).xy.tolist() == [[2, 0]]


def test_float32_coordinates_are_accepted() -> None:
    payload = msgpack.packb({"x": 1.5, "y": 0.25}, use_single_float=True)
    assert payload[3] == 0xCA  # really a float32 on the wire
    assert wire.decode_field_request(payload).xy.tolist() == [[1.5, 0.25]]


def test_an_empty_batch_is_valid() -> None:
    req = wire.decode_field_request(msgpack.packb({"points": []}))
    assert req.batch and req.xy.shape == (0, 2)


def _nested(depth: int) -> bytes:
    return b"\x91" * depth + b"\x01"


MALFORMED = {
    "nothing": (b"", "empty payload"),
    "not msgpack": (b"\xc1", "not valid msgpack"),
    "truncated": (msgpack.packb({"x": 1.0, "y": 2.0})[:-3], "not valid msgpack"),
    "trailing bytes": (msgpack.packb({"x": 1.0, "y": 2.0}) + b"\x00", "not valid msgpack"),
    "deep nesting": (_nested(100_000), "not valid msgpack"),
    "not a map": (msgpack.packb([1.0, 2.0]), "expected a msgpack map, got array"),
    "integer keys": (msgpack.packb({1: 2.0}), "keys must be strings"),
    "binary keys": (msgpack.packb({b"x": 1.0, b"y": 2.0}), "keys must be strings"),
    "missing y": (msgpack.packb({"x": 1.0}), "missing key"),
    "extra key": (msgpack.packb({"x": 1.0, "y": 2.0, "z": 0}), "unknown key"),
    "points and x": (msgpack.packb({"points": [[1, 2]], "x": 1.0}), "unknown key"),
    "bool": (msgpack.packb({"x": True, "y": 2.0}), "x must be a number, got bool"),
    "string": (msgpack.packb({"x": 1.0, "y": "2"}), "y must be a number, got string"),
    "nil": (msgpack.packb({"x": None, "y": 2.0}), "x must be a number, got nil"),
    "nan": (msgpack.packb({"x": math.nan, "y": 2.0}), "x must be finite"),
    "inf": (msgpack.packb({"x": 1.0, "y": -math.inf}), "y must be finite"),
    "points a map": (msgpack.packb({"points": {"a": 1}}), "points must be an array"),
    "short pair": (msgpack.packb({"points": [[1, 2], [3]]}), r"points\[1\] must be an array"),
    "triple": (msgpack.packb({"points": [[1, 2, 3]]}), r"points\[0\] must be an array"),
    "scalar row": (msgpack.packb({"points": [1.0, 2.0]}), r"points\[0\] must be an array"),
    "bool in batch": (msgpack.packb({"points": [[0, 0], [1, False]]}), r"points\[1\]\[1\]"),
    "nan in batch": (
        msgpack.packb({"points": [[0, 0], [math.nan, 1]]}),
        r"points\[1\] must be fin",
    ),
    "ext type": (msgpack.packb({"x": msgpack.ExtType(5, b"ab"), "y": 1.0}), "must be a number"),
    "too many": (msgpack.packb({"points": [[0, 0]] * (wire.MAX_POINTS + 1)}), "the cap is 65536"),
    "too big": (b"\x00" * (wire.MAX_REQUEST_BYTES + 1), "bytes, the cap is"),
}


@pytest.mark.parametrize("kind", sorted(MALFORMED))
def test_malformed_requests_are_refused_with_a_message(kind: str) -> None:
    payload, message = MALFORMED[kind]
    with pytest.raises(wire.MalformedMessage, match=message):
        wire.decode_field_request(payload)


def test_the_point_cap_itself_is_allowed() -> None:
    req = wire.decode_field_request(msgpack.packb({"points": [[0.5, 1.5]] * wire.MAX_POINTS}))
    assert req.xy.shape == (wire.MAX_POINTS, 2)
    full = wire.encode_field_request(np.full((wire.MAX_POINTS, 2), math.pi), batch=True)
    assert len(full) <= wire.MAX_REQUEST_BYTES


def test_random_bytes_never_raise_anything_but_malformed() -> None:
    rng = np.random.default_rng(11)
    for _ in range(2000):
        with pytest.raises(wire.MalformedMessage):
            wire.decode_field_request(rng.bytes(int(rng.integers(1, 64))))


def test_replies_round_trip_bit_for_bit() -> None:
    rng = np.random.default_rng(5)
    answer = wire.FieldAnswer(
        V=rng.random(10), E=rng.normal(size=(10, 2)), region=rng.integers(0, 4, size=10)
    )
    got = wire.decode_field_reply(wire.encode_field_reply(answer, batch=True))
    assert np.array_equal(got.V, answer.V) and np.array_equal(got.E, answer.E)
    assert np.array_equal(got.region, answer.region)
    one = wire.decode_field_reply(wire.encode_field_reply(answer, batch=False))
    assert one.V.tolist() == [answer.V[0]] and one.E.tolist() == [answer.E[0].tolist()]
    assert msgpack.unpackb(wire.encode_field_reply(answer, batch=False))["region"] == int(
        answer.region[0]
    )


@pytest.mark.parametrize(
    "reply",
    [
        {"V": 0.5, "E": [1.0, 0.0]},
        {"V": [0.5], "E": [[1.0, 0.0]], "region": [0, 1]},
        {"V": 0.5, "E": [1.0, 0.0], "region": 9},
        {"V": 0.5, "E": [1.0, 0.0], "region": True},
        {"V": 0.5, "E": [1.0], "region": 0},
        {"V": math.inf, "E": [1.0, 0.0], "region": 0},
    ],
)
def test_malformed_replies_are_refused(reply: dict) -> None:
    with pytest.raises(wire.MalformedMessage):
        wire.decode_field_reply(msgpack.packb(reply))


def test_message_counts_keep_the_last_error() -> None:
    counts = wire.MessageCounts()
    counts.count_ok()
    counts.count_malformed(wire.MalformedMessage("x must be finite"))
    assert (counts.ok, counts.malformed, counts.last_error) == (1, 1, "x must be finite")


def test_zenoh_configs_set_the_platform_lessons() -> None:
    router = zenohconf.router_config(["tcp/127.0.0.1:7999"], lease_ms=2000)
    assert router.get_json("mode") == '"router"'
    assert router.get_json("listen/endpoints") == '["tcp/127.0.0.1:7999"]'
    assert router.get_json("scouting/multicast/enabled") == "false"
    assert router.get_json("transport/shared_memory/enabled") == "false"
    assert int(router.get_json("transport/unicast/max_sessions")) > 1000
    assert router.get_json("transport/link/tx/lease") == "2000"
    client = zenohconf.client_config()
    assert client.get_json("mode") == '"client"'
    assert client.get_json("connect/endpoints") == f'["{zenohconf.DEFAULT_ENDPOINT}"]'
    assert client.get_json("connect/timeout_ms") == "-1"
    assert '"period_init_ms":50' in client.get_json("connect/retry").replace(" ", "")
    assert client.get_json("scouting/multicast/enabled") == "false"
    for conf in (client, zenohconf.router_config()):
        assert conf.get_json("transport/link/tx/lease") == str(zenohconf.LEASE_MS)
        assert conf.get_json("transport/link/tx/lease") == "30000"
        queue = json.loads(conf.get_json("transport/link/tx/queue/size"))
        assert queue["data"] == zenohconf.DATA_QUEUE_BATCHES > 2
        assert queue["control"] == 2


def test_a_robot_gets_its_zenoh_runtime_unless_one_is_set() -> None:
    env: dict[str, str] = {}
    assert zenohconf.robot_runtime(env) == zenohconf.ROBOT_RUNTIME
    assert env == {zenohconf.RUNTIME_ENV: zenohconf.ROBOT_RUNTIME}
    mine = {zenohconf.RUNTIME_ENV: "(rx: (worker_threads: 3))"}
    assert zenohconf.robot_runtime(mine) == "(rx: (worker_threads: 3))"
    for runtime in ("rx", "tx", "acc", "net"):
        assert f"{runtime}: (handover: app)" in zenohconf.ROBOT_RUNTIME


@pytest.mark.processes
def test_zenoh_accepts_the_robot_runtime_and_sender_puts_arrive() -> None:
    """zenoh parses ZENOH_RUNTIME when a process opens its first session and panics on a
    bad one: a fresh interpreter with the robot's runtime opens a session, and puts of a
    `Sender` (declared key expression, no publisher) reach a subscriber."""
    code = (
        "import zenoh\n"
        "from fluidswarm.common import zenohconf\n"
        "with zenoh.open(zenohconf.router_config(['unixsock-stream/' + SOCK])) as s:\n"
        "    sub = s.declare_subscriber('t/k', zenoh.handlers.FifoChannel(8))\n"
        "    out = zenohconf.Sender(s, 't/k', zenohconf.PUT)\n"
        "    out.put(b'one')\n"
        "    got = sub.handler.recv()\n"
        "    assert got.payload.to_bytes() == b'one', got\n"
        "    assert str(got.key_expr) == 't/k'\n"
        "    out.undeclare()\n"
        "print('ok')\n"
    )
    with tempfile.TemporaryDirectory() as tmp:
        sock = str(Path(tmp) / "r.sock")
        env = os.environ | {zenohconf.RUNTIME_ENV: zenohconf.ROBOT_RUNTIME}
        done = subprocess.run(
            [sys.executable, "-c", f"SOCK = {sock!r}\n" + code],
            env=env,
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip() == "ok"


def test_message_counts_count_refusals_by_claimed_slot() -> None:
    counts = wire.MessageCounts()
    for slot in (3, 3, 0):
        counts.count_refused(slot)
    assert counts.refused_by_slot(5) == [1, 0, 0, 2, 0]
    assert (counts.ok, counts.malformed) == (0, 0)
