"""Counter-based keyed random streams.

Every random draw in fluidswarm is a pure function of (run seed, purpose, identity of
the draw): for the radio, the identity is (tick, sender slot, receiver slot). Nothing
depends on a process-global RNG, on how many draws were made before, or on the order
in which messages arrived, so a batch of one robot and a batch of all robots draw
the same numbers.

Why hand-written: numpy's Philox/SFC64 are counter-based internally but expose a
sequential Generator; building one per draw costs ~20 us, and the engine needs
hundreds of thousands of draws per second, elementwise over arrays of keys. This is
the SplitMix64 finaliser (Steele, Lea & Flood 2014) applied to a chained hash of the
key words: a well-studied 64-bit mixer that passes BigCrush when used as a counter
hash. Vectorised in numpy uint64 arithmetic (wrapping multiplication).
"""

from __future__ import annotations

import functools
import zlib

import numpy as np

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S30, _S27, _S31 = np.uint64(30), np.uint64(27), np.uint64(31)
_TWO53 = float(2**53)


@functools.cache
def purpose_id(name: str) -> int:
    """A stable 32-bit identifier for a named stream ("loss", "burst", "latency", ...)."""
    return zlib.crc32(name.encode())


def _mix(z: np.ndarray) -> np.ndarray:
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    return z ^ (z >> _S31)


def hash64(seed: int, purpose: str, *words: np.ndarray | int) -> np.ndarray:
    """64-bit hash of (seed, purpose, words...), elementwise over broadcast arrays."""
    arrays = np.broadcast_arrays(*(np.asarray(w, dtype=np.int64) for w in words))
    with np.errstate(over="ignore"):
        z = np.full(arrays[0].shape, np.uint64(seed & 0xFFFFFFFFFFFFFFFF), dtype=np.uint64)
        z = _mix(z + _GOLDEN * np.uint64(purpose_id(purpose) + 1))
        for w in arrays:
            z = _mix(z + _GOLDEN + w.astype(np.uint64))
    return z


def uniform(seed: int, purpose: str, *words: np.ndarray | int) -> np.ndarray:
    """Uniform draws in [0, 1), 53-bit resolution, one per element of the broadcast keys."""
    z = hash64(seed, purpose, *words)
    return (z >> np.uint64(11)).astype(np.float64) / _TWO53


def normal(seed: int, purpose: str, *words: np.ndarray | int) -> np.ndarray:
    """Standard normal draws (Box-Muller on two keyed uniforms)."""
    u1 = uniform(seed, purpose + "/1", *words)
    u2 = uniform(seed, purpose + "/2", *words)
    return np.sqrt(-2.0 * np.log1p(-u1)) * np.cos(2.0 * np.pi * u2)


def integers(seed: int, purpose: str, low: int, high: int, *words: np.ndarray | int) -> np.ndarray:
    """Integers uniform in [low, high] inclusive."""
    span = high - low + 1
    z = hash64(seed, purpose, *words)
    return low + (z % np.uint64(span)).astype(np.int64)


# One draw in plain Python integers: the same function bit for bit (tests/test_streams.py),
# ~20x cheaper than numpy's per-call overhead for the one robot of a robot process.
_MASK = 0xFFFFFFFFFFFFFFFF
_GOLDEN_INT, _M1_INT, _M2_INT = int(_GOLDEN), int(_M1), int(_M2)


def _mix_one(z: int) -> int:
    z = ((z ^ (z >> 30)) * _M1_INT) & _MASK
    z = ((z ^ (z >> 27)) * _M2_INT) & _MASK
    return z ^ (z >> 31)


def hash64_one(seed: int, purpose: str, *words: int) -> int:
    """`hash64` of one key, as a Python int in [0, 2^64)."""
    z = _mix_one((seed & _MASK) + _GOLDEN_INT * (purpose_id(purpose) + 1) & _MASK)
    for w in words:
        z = _mix_one((z + _GOLDEN_INT + (int(w) & _MASK)) & _MASK)
    return z


def uniform_one(seed: int, purpose: str, *words: int) -> float:
    """`uniform` of one key."""
    return (hash64_one(seed, purpose, *words) >> 11) / _TWO53
