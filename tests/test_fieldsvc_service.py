"""The zenoh field service as a real process on loopback: `fluidswarm fieldsvc --listen`.

Valid single and batch queries must agree bit for bit with the library; every malformed
kind gets an error reply naming the problem; the service keeps answering afterwards and
exits cleanly on SIGTERM with its counters.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zenoh
from loopback import free_endpoint

from fluidswarm import fieldsvc
from fluidswarm.common import geometry, wire, zenohconf
from fluidswarm.common.scenario import load_scenario
from fluidswarm.fieldsvc import Field
from fluidswarm.fieldsvc.service import FieldService
from fluidswarm.orchestrator.commands.fieldsvc import configure

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = ROOT / "scenarios" / "fig2_field.toml"
RUN = "svctest"
KEY = wire.field_key(RUN)
START_TIMEOUT_S = 120.0  # meshing and solving fig2 takes seconds; a loaded CI box more


class Service:
    """The subprocess and a client session of it."""

    def __init__(self, proc: subprocess.Popen[str], session: zenoh.Session) -> None:
        self.proc = proc
        self.session = session
        self.values = 1  # _connect's successful probe
        self.errors = 0

    def ask(self, payload: bytes | None) -> zenoh.Reply:
        """The one reply to a query carrying `payload`."""
        replies = list(self.session.get(KEY, payload=payload, timeout=10.0))
        assert len(replies) == 1, f"expected one reply, got {len(replies)}"
        self.values += replies[0].ok is not None
        self.errors += replies[0].err is not None
        return replies[0]

    def ok(self, payload: bytes | None) -> dict:
        reply = self.ask(payload)
        assert reply.ok is not None, reply.err.payload.to_string()
        return msgpack.unpackb(reply.ok.payload.to_bytes())

    def error(self, payload: bytes | None) -> str:
        reply = self.ask(payload)
        assert reply.err is not None, "a malformed request got a value reply"
        return reply.err.payload.to_string()


def _connect(proc: subprocess.Popen[str], endpoint: str) -> zenoh.Session:
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        assert proc.poll() is None, f"fieldsvc exited with {proc.returncode}"
        try:
            session = zenoh.open(zenohconf.client_config([endpoint], timeout_ms=500))
        except zenoh.ZError:
            continue
        # The router may be up a moment before the queryable is declared.
        while time.monotonic() < deadline and proc.poll() is None:
            if any(r.ok for r in session.get(KEY, payload=_single(1.0, 1.0), timeout=1.0)):
                return session
            time.sleep(0.05)
        session.close()
    raise AssertionError("fieldsvc did not start answering in time")


@pytest.fixture(scope="module")
def field(field_cache: Path) -> Field:
    # Solved here and cached, so the service below loads it instead of solving again.
    return Field.from_scenario(load_scenario(SCENARIO), cache_dir=field_cache)


@pytest.fixture(scope="module")
def service(field: Field, field_cache: Path) -> Iterator[Service]:
    endpoint = free_endpoint()
    cmd = [sys.executable, "-m", "fluidswarm.orchestrator.cli", "fieldsvc", str(SCENARIO)]
    proc = subprocess.Popen(
        [*cmd, "--listen", endpoint, "--run", RUN],
        cwd=ROOT,
        env={**os.environ, "FLUIDSWARM_CACHE": str(field_cache)},
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        session = _connect(proc, endpoint)
        try:
            yield Service(proc, session)
        finally:
            session.close()
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.communicate(timeout=30)


def _single(x: float, y: float) -> bytes:
    return msgpack.packb({"x": x, "y": y})


def _probes() -> tuple[list[tuple[float, float]], list[int]]:
    """One point per region, taken from the scenario's geometry so edits to it keep working."""
    scn = load_scenario(SCENARIO)
    curve, _ = geometry.pattern_curve(scn)
    obstacle = geometry.grown_obstacles(scn).representative_point()
    xmin, ymin, _, _ = geometry.outer_polygon(scn).bounds
    points = [
        tuple(geometry.start_positions(scn)[0]),  # a robot's start: free space
        tuple(curve[0]),  # on the pattern curve: the band
        (obstacle.x, obstacle.y),
        (xmin - 3.0, ymin - 3.0),  # beyond the walls
    ]
    regions = [wire.REGION_FREE, wire.REGION_BAND, wire.REGION_OBSTACLE, wire.REGION_OUTSIDE]
    return [(float(x), float(y)) for x, y in points], regions


PROBES, PROBE_REGIONS = _probes()
FREE_POINT = PROBES[0]


def test_wire_region_codes_are_the_libraries() -> None:
    assert (wire.REGION_FREE, wire.REGION_BAND, wire.REGION_OBSTACLE, wire.REGION_OUTSIDE) == (
        fieldsvc.REGION_FREE,
        fieldsvc.REGION_BAND,
        fieldsvc.REGION_OBSTACLE,
        fieldsvc.REGION_OUTSIDE,
    )


@pytest.mark.processes
def test_single_queries_agree_with_the_library(service: Service, field: Field) -> None:
    V, E, region = field.sample(np.array(PROBES))
    assert region.tolist() == PROBE_REGIONS, "the probes should cover every region"
    for i, (x, y) in enumerate(PROBES):
        got = service.ok(_single(x, y))
        assert set(got) == {"V", "E", "region"}
        assert type(got["V"]) is float and got["V"] == V[i]
        assert got["E"] == [E[i, 0], E[i, 1]]
        assert type(got["region"]) is int and got["region"] == region[i]


@pytest.mark.processes
def test_integer_coordinates_are_served(service: Service, field: Field) -> None:
    x, y = round(FREE_POINT[0]), round(FREE_POINT[1])
    V, _, _ = field.sample(np.array([[float(x), float(y)]]))
    assert service.ok(msgpack.packb({"x": x, "y": y}))["V"] == V[0]


@pytest.mark.processes
def test_batch_queries_agree_with_the_library_bit_for_bit(service: Service, field: Field) -> None:
    xmin, ymin, xmax, ymax = geometry.outer_polygon(load_scenario(SCENARIO)).bounds
    xy = np.random.default_rng(7).uniform((xmin - 2, ymin - 2), (xmax + 2, ymax + 2), (5000, 2))
    got = service.ok(wire.encode_field_request(xy, batch=True))
    V, E, region = field.sample(xy)
    assert np.array_equal(np.array(got["V"], dtype=np.float64), V)
    assert np.array_equal(np.array(got["E"], dtype=np.float64), E)
    assert got["region"] == region.tolist()


@pytest.mark.processes
def test_a_batch_at_the_point_cap_is_served(service: Service) -> None:
    xy = np.random.default_rng(8).uniform(0.0, 1.0, size=(wire.MAX_POINTS, 2))
    got = service.ok(wire.encode_field_request(xy, batch=True))
    assert len(got["V"]) == len(got["E"]) == len(got["region"]) == wire.MAX_POINTS


MALFORMED: dict[str, tuple[bytes | None, str]] = {
    "no payload": (None, "empty payload"),
    "not msgpack": (b"GET /field HTTP/1.1\r\n", "not valid msgpack"),
    "random bytes": (bytes(range(256)) * 3, "malformed request"),
    "not a map": (msgpack.packb([1.0, 2.0]), "expected a msgpack map"),
    "missing key": (msgpack.packb({"x": 1.0}), "missing key(s): y"),
    "unknown key": (msgpack.packb({"x": 1.0, "y": 1.0, "z": 1.0}), "unknown key(s): z"),
    "string": (msgpack.packb({"x": "1.0", "y": 1.0}), "x must be a number, got string"),
    "bool": (msgpack.packb({"x": 1.0, "y": True}), "y must be a number, got bool"),
    "nested garbage": (
        msgpack.packb({"points": [[[1.0, 2.0], {"a": None}]]}),
        "points[0][0] must be a number, got array",
    ),
    "deep nesting": (b"\x81\xa6points" + b"\x91" * 50_000 + b"\x00", "not valid msgpack"),
    "points not array": (msgpack.packb({"points": "0,0"}), "points must be an array"),
    "nan": (_single(math.nan, 1.0), "x must be finite"),
    "inf": (_single(1.0, math.inf), "y must be finite"),
    "inf in batch": (
        msgpack.packb({"points": [[0, 0], [0, -math.inf]]}),
        "points[1] must be finite",
    ),
    "over the cap": (
        msgpack.packb({"points": [[1.0, 1.0]] * (wire.MAX_POINTS + 1)}),
        f"cap is {wire.MAX_POINTS}",
    ),
    "too many bytes": (b"\xc4" + b"\x00" * wire.MAX_REQUEST_BYTES, "bytes, the cap is"),
}


@pytest.mark.processes
def test_each_malformed_kind_gets_an_error_and_the_service_survives(
    service: Service, field: Field
) -> None:
    for kind, (payload, expected) in MALFORMED.items():
        message = service.error(payload)
        assert message.startswith("malformed request: "), (kind, message)
        assert expected in message, (kind, message)
    V, _, _ = field.sample(np.array([FREE_POINT]))
    assert service.ok(_single(*FREE_POINT))["V"] == V[0]


def _random_structure(rng: np.random.Generator, depth: int = 0) -> object:
    kind = int(rng.integers(0, 9 if depth < 4 else 6))
    leaves = [None, True, float(rng.normal()), int(rng.integers(-9, 9)), "x", b"\x00"]
    if kind < 6:
        return leaves[kind]
    if kind == 6:
        return [_random_structure(rng, depth + 1) for _ in range(int(rng.integers(0, 4)))]
    keys = ["x", "y", "points", "V"]
    return {str(rng.choice(keys)): _random_structure(rng, depth + 1) for _ in range(2)}


@pytest.mark.processes
def test_random_payloads_each_get_one_reply(service: Service, field: Field) -> None:
    rng = np.random.default_rng(13)
    for i in range(300):
        if i % 2:
            payload = rng.bytes(int(rng.integers(1, 200)))
        else:
            payload = msgpack.packb(_random_structure(rng))
        reply = service.ask(payload)
        if reply.err is not None:
            assert reply.err.payload.to_string().startswith("malformed request: ")
    V, _, _ = field.sample(np.array([FREE_POINT]))
    assert service.ok(_single(*FREE_POINT))["V"] == V[0]


@pytest.mark.processes
def test_sigterm_stops_it_cleanly_with_counts(service: Service) -> None:
    # Runs last (pytest keeps file order) because it ends the module's service.
    service.error(b"")
    service.ok(_single(*FREE_POINT))
    service.proc.send_signal(signal.SIGTERM)
    out, _ = service.proc.communicate(timeout=30)
    assert service.proc.returncode == 0, out
    assert f"serving {KEY}" in out
    assert f"served {service.values} (0 tiles), malformed {service.errors}, failed 0" in out


class _BrokenField:
    def sample(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        raise RuntimeError("grid lost")


def test_a_failing_field_gives_an_internal_error_reply() -> None:
    svc = FieldService(_BrokenField(), KEY)  # type: ignore[arg-type]
    ok, body = svc.answer(_single(1.0, 2.0))
    assert not ok and body.decode() == "internal error: RuntimeError: grid lost"
    assert (svc.counts.ok, svc.counts.malformed, svc.failed) == (0, 0, 1)


def test_connect_and_listen_exclude_each_other() -> None:
    parser = argparse.ArgumentParser()
    configure(parser)
    args = parser.parse_args([str(SCENARIO), "--listen", "tcp/127.0.0.1:1"])
    assert args.listen == ["tcp/127.0.0.1:1"] and args.connect is None and args.run is None
    with pytest.raises(SystemExit):
        parser.parse_args([str(SCENARIO), "--listen", "tcp/a:1", "--connect", "tcp/b:1"])
