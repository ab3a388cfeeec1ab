"""One frame of the live view: the robots' positions and states at a tick, with a few
live metrics (docs/view.md, "Frame"). Fixed layout, little-endian, so the page reads it
with typed arrays and no parser; decoded strictly, because it comes over the network.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field

import numpy as np

from fluidswarm.common.wire import MalformedMessage, decode_map, encode

MAGIC = b"FSV2"
HEADER = struct.Struct("<4sIdIHHfffI")
"""magic, tick, t (s), n, m movers, components, in-band fraction, ticks/s, control age p95
(ms), l links: 40 bytes, so the float32 arrays after it start 4-aligned."""
MAX_ROBOTS = 65_536
MAX_LINKS = 1 << 22
"""At most this many directed links in a frame (16 MiB of them)."""
MAX_MOVERS = 64
NO_COMPONENTS = 0xFFFF
"""The components field when it is not known."""
STATES = 4
"""State codes 0..3 (orchestrator.lab.states: in band, off band, dead, frozen)."""
MIN_HZ, MAX_HZ, DEFAULT_HZ = 0.5, 30.0, 4.0
"""Frames per second a viewer may ask for; the page asks DEFAULT_HZ unless told otherwise
(docs/view.md, "What it costs")."""
MAX_RATE_BYTES = 256


NO_LINKS = np.zeros((0, 2), np.uint16)
"""A frame without links: a replay, or real time (no orchestrator-side radio)."""


@dataclass(frozen=True)
class Frame:
    tick: int
    t: float  # s
    x: np.ndarray  # (n, 2) float32, m
    state: np.ndarray  # (n,) uint8
    movers: np.ndarray  # (m, 2) float32, m: each mover's reference point
    components: int | None = None
    in_band: float | None = None  # fraction
    ticks_per_second: float | None = None
    control_age_ms: float | None = None  # p95, real time only
    links: np.ndarray = field(default_factory=lambda: NO_LINKS)  # (l, 2) receiver, sender


def frame_bytes(n: int, m: int, links: int = 0) -> int:
    """The exact length of a frame of n robots, m movers and `links` directed links."""
    return HEADER.size + 9 * n + 8 * m + 4 * links


def _nan(value: float | None) -> float:
    return math.nan if value is None else float(value)


def encode_frame(f: Frame) -> bytes:
    n, m = len(f.state), len(f.movers)
    comps = NO_COMPONENTS if f.components is None else min(int(f.components), NO_COMPONENTS - 1)
    links = np.asarray(f.links, dtype="<u2").reshape(-1, 2)
    head = HEADER.pack(
        MAGIC, f.tick, f.t, n, m, comps,
        _nan(f.in_band), _nan(f.ticks_per_second), _nan(f.control_age_ms), len(links),
    )  # fmt: skip
    x = np.asarray(f.x, dtype="<f4")
    body = [x[:, 0].tobytes(), x[:, 1].tobytes(), np.asarray(f.movers, dtype="<f4").tobytes()]
    body += [links[:, 0].tobytes(), links[:, 1].tobytes()]  # 2-aligned: after the floats
    return b"".join([head, *body, np.asarray(f.state, dtype=np.uint8).tobytes()])


def _known(value: float) -> float | None:
    return None if math.isnan(value) else value


def decode_frame(payload: bytes, n_expected: int | None = None) -> Frame:
    """The frame in `payload`, or MalformedMessage naming what is wrong."""
    if len(payload) < HEADER.size:
        raise MalformedMessage(f"frame is {len(payload)} bytes, shorter than its header")
    magic, tick, t, n, m, comps, band, tps, age, nl = HEADER.unpack_from(payload)
    if magic != MAGIC:
        raise MalformedMessage(f"frame magic is {magic!r}, not {MAGIC!r}")
    if not 1 <= n <= MAX_ROBOTS or m > MAX_MOVERS or nl > MAX_LINKS:
        raise MalformedMessage(f"frame of {n} robots, {m} movers, {nl} links: out of range")
    if n_expected is not None and n != n_expected:
        raise MalformedMessage(f"frame of {n} robots in a run of {n_expected}")
    if len(payload) != (size := frame_bytes(n, m, nl)):
        raise MalformedMessage(
            f"frame of {n} robots, {m} movers and {nl} links is {len(payload)} bytes, not {size}"
        )
    if not math.isfinite(t):
        raise MalformedMessage(f"frame time {t} is not finite")
    floats = np.frombuffer(payload, "<f4", count=2 * n + 2 * m, offset=HEADER.size)
    if not np.isfinite(floats).all():
        raise MalformedMessage("frame has a coordinate that is not finite")
    at = HEADER.size + 8 * n + 8 * m
    ends = np.frombuffer(payload, "<u2", count=2 * nl, offset=at)
    if nl and int(ends.max()) >= n:
        raise MalformedMessage(f"frame has a link to robot {int(ends.max())} of {n}")
    state = np.frombuffer(payload, np.uint8, count=n, offset=at + 4 * nl)
    if (state >= STATES).any():
        raise MalformedMessage(f"frame has a robot state {int(state.max())} (0 to {STATES - 1})")
    for name, value in (("in-band fraction", band), ("ticks/s", tps), ("control age", age)):
        if math.isinf(value) or value < 0:
            raise MalformedMessage(f"frame's {name} is {value}")
    return Frame(
        tick=tick, t=t,
        x=np.column_stack([floats[:n], floats[n : 2 * n]]),
        state=state, movers=floats[2 * n :].reshape(m, 2),
        components=None if comps == NO_COMPONENTS else comps,
        in_band=_known(band), ticks_per_second=_known(tps), control_age_ms=_known(age),
        links=np.column_stack([ends[:nl], ends[nl:]]),
    )  # fmt: skip


def encode_rate(hz: float) -> bytes:
    """A viewer's request: frames at `hz` per second for the next few seconds."""
    return encode({"hz": float(hz)})


def decode_rate(payload: bytes) -> float:
    """The rate in a request (Hz, clipped to MIN_HZ..MAX_HZ), or MalformedMessage."""
    message = decode_map(payload, MAX_RATE_BYTES)
    hz = message.get("hz")
    if isinstance(hz, bool) or not isinstance(hz, int | float) or not math.isfinite(hz):
        raise MalformedMessage(f"rate request needs a finite number 'hz', got {hz!r}")
    if hz <= 0:
        raise MalformedMessage(f"rate request of {hz} Hz: must be > 0")
    return min(max(float(hz), MIN_HZ), MAX_HZ)
