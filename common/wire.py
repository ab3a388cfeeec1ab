"""The wire protocol shared by every process: key expressions and strict msgpack payloads.

Every payload is one msgpack map with string keys. Decoding is strict because a payload
comes from another process that may be buggy or hostile: a size cap is checked before
decoding, then types (a bool is never a number), shapes and finiteness. Anything wrong
raises `MalformedMessage` with a message naming the problem; receivers count it in a
`MessageCounts` and carry on. docs/protocol.md is the language-neutral description.

Units: positions in metres in the scenario's world frame; the field potential V is
dimensionless (0 on the pattern band, 1 on walls and obstacles).
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from itertools import chain
from typing import TYPE_CHECKING, Any, NamedTuple, TypeVar

import msgpack

if TYPE_CHECKING:
    import numpy as np

PREFIX = "fluidswarm"
# A run name is one key-expression chunk; the same alphabet as a scenario name.
_RUN_NAME = re.compile(r"^[A-Za-z0-9_\-]+$")

MAX_POINTS = 65_536
"""Most points one field request may carry."""
MAX_REQUEST_BYTES = 2 * 1024 * 1024
"""Largest field request payload in bytes: 65,536 float64 pairs need ~1.25 MB."""
MAX_REPLY_BYTES = 4 * 1024 * 1024
"""Largest field reply a client accepts: 65,536 answers need ~1.9 MB."""

# Region codes of a field reply (docs/protocol.md has the table).
REGION_FREE = 0
REGION_BAND = 1
REGION_OBSTACLE = 2
REGION_OUTSIDE = 3


T = TypeVar("T")


class MalformedMessage(ValueError):
    """A payload that breaks the protocol. The message says what is wrong."""


class MessageCounts:
    """Accounting of one receiver: payloads used, payloads dropped as malformed, and
    well-formed payloads refused as not authentic (a wrong per-slot secret), counted by
    the slot they claim to come from."""

    def __init__(self) -> None:
        self.ok = 0
        self.malformed = 0
        self.last_error = ""
        self.refused: dict[int, int] = {}

    def take(self, decode: Callable[[bytes], T], payload: bytes) -> T | None:
        """decode(payload), counted as used; None, counted as malformed, if it is not
        one (the receiver drops it and carries on)."""
        try:
            message = decode(payload)
        except MalformedMessage as err:
            self.count_malformed(err)
            return None
        self.ok += 1
        return message

    def count_ok(self) -> None:
        self.ok += 1

    def count_malformed(self, err: MalformedMessage) -> None:
        self.malformed += 1
        self.last_error = str(err)

    def count_refused(self, slot: int) -> None:
        self.refused[slot] = self.refused.get(slot, 0) + 1

    def refused_by_slot(self, n: int) -> list[int]:
        """Refusals per claimed slot 0..n-1."""
        return [self.refused.get(i, 0) for i in range(n)]


# ---------------------------------------------------------------- key expressions


def _run(run: str) -> str:
    if not _RUN_NAME.match(run):
        raise ValueError(f"run name {run!r} must match {_RUN_NAME.pattern}")
    return f"{PREFIX}/{run}"


def _index(value: int, name: str, signed: bool = False) -> int:
    # Python or numpy integers (anything with __index__), never a bool or a float.
    if isinstance(value, bool) or not hasattr(type(value), "__index__"):
        raise ValueError(f"{name} must be an integer, not {type(value).__name__}")
    if not signed and value < 0:
        raise ValueError(f"{name} must be >= 0, not {value}")
    return int(value)


def is_key_chunk(text: str) -> bool:
    """Whether `text` can be one chunk of a key: a run name or a zenoh id."""
    return bool(_RUN_NAME.match(text))


def _zid(zid: str) -> str:
    if not _RUN_NAME.match(zid):
        raise ValueError(f"zenoh id {zid!r} must match {_RUN_NAME.pattern}")
    return zid


def join_key(run: str, zid: str) -> str:
    """Liveliness token of a robot process, named by its zenoh session id."""
    return f"{_run(run)}/join/{_zid(zid)}"


def join_pattern(run: str) -> str:
    """Every robot process's join token."""
    return f"{_run(run)}/join/*"


def hello_key(run: str, zid: str) -> str:
    """Robot process -> orchestrator, before its join token: the secret it will prove its
    slot with (only the orchestrator may subscribe: docs/security.md)."""
    return f"{_run(run)}/hello/{_zid(zid)}"


def hello_pattern(run: str) -> str:
    """Every robot process's hello."""
    return f"{_run(run)}/hello/*"


def assign_key(run: str, zid: str) -> str:
    """Orchestrator -> robot process: slot and parameters."""
    return f"{_run(run)}/assign/{_zid(zid)}"


def state_key(run: str, slot: int) -> str:
    """Orchestrator -> robot: tick, sensed state, true position for the radio."""
    return f"{_run(run)}/state/{_index(slot, 'slot')}"


def control_key(run: str, slot: int) -> str:
    """Robot -> orchestrator: the control of one tick."""
    return f"{_run(run)}/control/{_index(slot, 'slot')}"


def control_pattern(run: str) -> str:
    """Every robot's control."""
    return f"{_run(run)}/control/*"


def beacon_key(run: str, cx: int, cy: int) -> str:
    """Robot -> robots: the beacons sent from the spatial cell (cx, cy), published on the
    sender's cell and subscribed to as they are (no wildcard). The sender is in the
    beacon; a key per cell, not per cell and sender, keeps the router's tables at one
    entry per cell (docs/protocol.md, "Beacon cells")."""
    return f"{_run(run)}/beacon/{_index(cx, 'cx', signed=True)}/{_index(cy, 'cy', signed=True)}"


def field_key(run: str) -> str:
    """The field service's queryable."""
    return f"{_run(run)}/field"


VIEW_TOPICS = ("frame", "rate", "scene", "status")
"""The live view's keys (docs/view.md): frames and status from the orchestrator, rate
requests from viewers, the scene as the orchestrator's queryable."""


def view_key(run: str, topic: str) -> str:
    """A key of the live view of run `run`."""
    if topic not in VIEW_TOPICS:
        raise ValueError(f"view topic {topic!r} must be one of {', '.join(VIEW_TOPICS)}")
    return f"{_run(run)}/view/{topic}"


# ---------------------------------------------------------------- generic payloads


def encode(message: dict[str, Any]) -> bytes:
    """msgpack bytes of a map; Python floats are written as float64."""
    return msgpack.packb(message, use_bin_type=True)


def decode_map(payload: bytes | None, max_bytes: int) -> dict[str, Any]:
    """The msgpack map in `payload`, or MalformedMessage (size first, then syntax)."""
    if not payload:
        raise MalformedMessage("empty payload: expected a msgpack map")
    if len(payload) > max_bytes:
        raise MalformedMessage(f"payload is {len(payload)} bytes, the cap is {max_bytes}")
    try:
        # Non-string keys are let through to be named by the check below.
        message = msgpack.unpackb(payload, raw=False, strict_map_key=False)
    # msgpack raises ValueError subclasses, TypeError (unhashable keys) and others for
    # arbitrary bytes; every one of them means the same thing here.
    except Exception as err:
        detail = f": {err}" if str(err) else ""
        raise MalformedMessage(f"not valid msgpack ({type(err).__name__}{detail})") from None
    if not isinstance(message, dict):
        raise MalformedMessage(f"expected a msgpack map, got {kind_of(message)}")
    bad = [k for k in message if not isinstance(k, str)]
    if bad:
        raise MalformedMessage(f"map keys must be strings, got {kind_of(bad[0])}")
    return message


def require_keys(message: dict[str, Any], keys: set[str]) -> None:
    """MalformedMessage unless `message` has exactly `keys`."""
    missing = sorted(keys - message.keys())
    if missing:
        raise MalformedMessage(f"missing key(s): {', '.join(missing)}")
    extra = sorted(message.keys() - keys)
    if extra:
        raise MalformedMessage(f"unknown key(s): {', '.join(extra)}")


def finite_float(value: Any, name: str) -> float:
    """`value` as a float if it is a finite msgpack int or float (never a bool)."""
    if type(value) not in NUMBER:
        raise MalformedMessage(f"{name} must be a number, got {kind_of(value)}")
    number = float(value)
    if not math.isfinite(number):
        raise MalformedMessage(f"{name} must be finite, got {number}")
    return number


def integer(value: Any, name: str, low: int) -> int:
    """`value` if it is an integer >= low (never a bool)."""
    if type(value) is not int:
        raise MalformedMessage(f"{name} must be an integer, got {kind_of(value)}")
    if value < low:
        raise MalformedMessage(f"{name} must be >= {low}, got {value}")
    return value


def boolean(value: Any, name: str) -> bool:
    if type(value) is not bool:
        raise MalformedMessage(f"{name} must be true or false, got {kind_of(value)}")
    return value


def at_least(value: Any, name: str, low: float, strict: bool = False) -> float:
    """A finite number >= low (> low if strict)."""
    v = finite_float(value, name)
    if v < low or (strict and v == low):
        raise MalformedMessage(f"{name} must be {'>' if strict else '>='} {low}, got {v}")
    return v


def probability(value: Any, name: str) -> float:
    v = finite_float(value, name)
    if not 0.0 <= v <= 1.0:
        raise MalformedMessage(f"{name} must be in [0, 1], got {v}")
    return v


NUMBER = frozenset({int, float})
"""The Python types of a msgpack number (bool is not one)."""


def kind_of(value: Any) -> str:
    names = {dict: "map", list: "array", str: "string", bytes: "binary", type(None): "nil"}
    return names.get(type(value), type(value).__name__)


# ---------------------------------------------------------------- field service
# Batch requests and replies are numpy arrays; numpy is imported when one is made, so
# that a robot process (which asks for one point, or a tile: common/fieldtile.py) never
# loads it.


def _numpy() -> Any:
    import numpy

    return numpy


MAX_FIELD_VERSION = 1 << 31


def with_version(request: dict[str, Any], version: int) -> dict[str, Any]:
    """A field request for field `version` (common/fieldversions.py): the key
    "version" unless it is 0 (a run without movers in its field has only version 0)."""
    return request | {"version": version} if version else request


def take_version(message: dict[str, Any]) -> int:
    """The field version a decoded request map asks for (default 0), removed from it."""
    version = message.pop("version", 0)
    if type(version) is not int or not 0 <= version < MAX_FIELD_VERSION:
        raise MalformedMessage(f"version must be an integer in [0, {MAX_FIELD_VERSION})")
    return version


def encode_point_request(x: float, y: float, version: int = 0) -> bytes:
    """A request for the field at one point (x, y), m, of field `version`: {"x", "y"}."""
    return encode(with_version({"x": float(x), "y": float(y)}, version))


def decode_point_reply(payload: bytes | None) -> tuple[float, float, float, int]:
    """A one-point field reply as (V, Ex, Ey, region) in plain Python numbers, as strictly
    checked as `decode_field_reply`."""
    message = decode_map(payload, MAX_REPLY_BYTES)
    require_keys(message, {"V", "E", "region"})
    e, region = message["E"], message["region"]
    if type(e) is not list or len(e) != 2:
        raise MalformedMessage("E must be an array of 2 numbers")
    if type(region) is not int or region not in _REGIONS:
        raise MalformedMessage(f"region codes must be integers {sorted(_REGIONS)}")
    return (
        finite_float(message["V"], "V"),
        finite_float(e[0], "E[0]"),
        finite_float(e[1], "E[1]"),
        region,
    )


class FieldRequest(NamedTuple):
    """Where the field is wanted: `xy` (n, 2) float64 metres; `batch` False for {x, y}."""

    xy: np.ndarray
    batch: bool


class FieldAnswer(NamedTuple):
    """Field values: V (n,), E (n, 2) unit direction (zero in the band), region (n,) int."""

    V: np.ndarray
    E: np.ndarray
    region: np.ndarray


def encode_field_request(xy: np.ndarray | tuple[float, float], batch: bool) -> bytes:
    """A request for one point (batch False, xy of shape (2,)) or for rows of xy (n, 2)."""
    np = _numpy()
    pts = np.asarray(xy, dtype=np.float64)
    if not batch:
        x, y = pts.reshape(2).tolist()
        return encode({"x": x, "y": y})
    return encode({"points": pts.reshape(-1, 2).tolist()})


def decode_field_request(payload: bytes | None) -> FieldRequest:
    """Parse `{"x", "y"}` or `{"points": [[x, y], ...]}` strictly (docs/protocol.md)."""
    return field_request(decode_map(payload, MAX_REQUEST_BYTES))


def field_request(message: dict[str, Any]) -> FieldRequest:
    """The point request in a decoded request map."""
    np = _numpy()
    if "points" in message:
        require_keys(message, {"points"})
        points = message["points"]
        if type(points) is list and len(points) > MAX_POINTS:
            raise MalformedMessage(f"{len(points)} points, the cap is {MAX_POINTS} per request")
        return FieldRequest(_pairs(points, "points"), batch=True)
    require_keys(message, {"x", "y"})
    xy = np.array([[finite_float(message["x"], "x"), finite_float(message["y"], "y")]])
    return FieldRequest(xy, batch=False)


def encode_field_reply(answer: FieldAnswer, batch: bool) -> bytes:
    """`{"V", "E", "region"}` with scalars (single point) or arrays (batch)."""
    np = _numpy()
    if not batch:
        return encode(
            {
                "V": float(answer.V[0]),
                "E": answer.E[0].astype(np.float64).tolist(),
                "region": int(answer.region[0]),
            }
        )
    return encode(
        {
            "V": answer.V.astype(np.float64).tolist(),
            "E": answer.E.astype(np.float64).tolist(),
            "region": answer.region.astype(np.int64).tolist(),
        }
    )


def decode_field_reply(payload: bytes | None) -> FieldAnswer:
    """A field reply as arrays; a single-point reply gives arrays of one row."""
    np = _numpy()
    message = decode_map(payload, MAX_REPLY_BYTES)
    require_keys(message, {"V", "E", "region"})
    v, e, region = message["V"], message["E"], message["region"]
    if type(v) is not list:
        v, e, region = [v], [e], [region]
    if not (type(e) is list and type(region) is list and len(v) == len(e) == len(region)):
        raise MalformedMessage("V, E and region must be arrays of the same length")
    if set(map(type, region)) - {int} or any(r not in _REGIONS for r in region):
        raise MalformedMessage(f"region codes must be integers {sorted(_REGIONS)}")
    return FieldAnswer(
        V=_numbers(v, "V"), E=_pairs(e, "E"), region=np.array(region, dtype=np.int64)
    )


_REGIONS = frozenset({REGION_FREE, REGION_BAND, REGION_OBSTACLE, REGION_OUTSIDE})


def _pairs(rows: Any, name: str) -> np.ndarray:
    """An array of [a, b] number pairs as a finite (n, 2) float64 array."""
    np = _numpy()
    if type(rows) is not list:
        raise MalformedMessage(f"{name} must be an array, got {kind_of(rows)}")
    # Set-of-types checks run at C speed; the scans only run to name a bad element.
    if set(map(type, rows)) - {list} or set(map(len, rows)) - {2}:
        i = next(i for i, p in enumerate(rows) if type(p) is not list or len(p) != 2)
        raise MalformedMessage(f"{name}[{i}] must be an array of 2 numbers, got {kind_of(rows[i])}")
    flat = list(chain.from_iterable(rows))
    if set(map(type, flat)) - NUMBER:
        k = next(k for k, c in enumerate(flat) if type(c) not in NUMBER)
        got = kind_of(flat[k])
        raise MalformedMessage(f"{name}[{k // 2}][{k % 2}] must be a number, got {got}")
    out = np.array(flat, dtype=np.float64).reshape(-1, 2)
    bad = np.flatnonzero(~np.isfinite(out).all(axis=1))
    if bad.size:
        i = int(bad[0])
        raise MalformedMessage(f"{name}[{i}] must be finite, got {out[i].tolist()}")
    return out


def _numbers(values: list[Any], name: str) -> np.ndarray:
    """A flat array of finite numbers as float64."""
    np = _numpy()
    if set(map(type, values)) - NUMBER:
        i = next(i for i, c in enumerate(values) if type(c) not in NUMBER)
        raise MalformedMessage(f"{name}[{i}] must be a number, got {kind_of(values[i])}")
    out = np.array(values, dtype=np.float64)
    bad = np.flatnonzero(~np.isfinite(out))
    if bad.size:
        i = int(bad[0])
        raise MalformedMessage(f"{name}[{i}] must be finite, got {out[i]}")
    return out
