"""Payloads of the lock-step keys (assign, state, beacon, control), strict both ways.

The keys are common/wire.py's; the encoding rules are docs/protocol.md's (one msgpack map,
exact key set, finite float64 numbers, a bool is never a number). Every decoder raises
wire.MalformedMessage on anything else, so a receiver can count and drop it.

Units: metres and seconds in the scenario's world frame; rho in kg/m^2; u in m/s^2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from common import wire

BEACON_WIDTH = 6
"""Numbers in a beacon: x, y, vx, vy, rho, P (agent.controller.BEACON_WIDTH; tested equal)."""

MAX_ASSIGN_BYTES = 1024 * 1024
"""An assignment carries the resolved scenario TOML (polygons included)."""
MAX_TICK_BYTES = 1024
"""A state, beacon or control payload is ~100 bytes."""
READY_TICK = -1
"""The tick of the control a robot sends once it is subscribed and ready for tick 0."""


@dataclass(frozen=True)
class Assignment:
    """Orchestrator -> robot process: its slot among n, the resolved scenario TOML text
    and its true start position (m), so it can subscribe to its beacon cells before tick 0."""

    slot: int
    n: int
    scenario: str
    x0: np.ndarray


@dataclass(frozen=True)
class State:
    """Orchestrator -> robot at tick k: sensed x, v (2,) for the controller, true x (2,)
    for the radio layer only."""

    tick: int
    x: np.ndarray
    v: np.ndarray
    true_x: np.ndarray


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
    density rho for the record, and how many payloads the robot has dropped as malformed."""

    tick: int
    slot: int
    u: np.ndarray
    rho: float
    malformed: int


def encode_assignment(a: Assignment) -> bytes:
    return wire.encode({"slot": a.slot, "n": a.n, "scenario": a.scenario, "x0": _floats(a.x0, 2)})


def decode_assignment(payload: bytes | None) -> Assignment:
    m = wire.decode_map(payload, MAX_ASSIGN_BYTES)
    wire.require_keys(m, {"slot", "n", "scenario", "x0"})
    n = _integer(m["n"], "n", 1)
    slot = _integer(m["slot"], "slot", 0)
    if slot >= n:
        raise wire.MalformedMessage(f"slot {slot} out of range for n = {n}")
    if type(m["scenario"]) is not str:
        raise wire.MalformedMessage("scenario must be a string (TOML text)")
    return Assignment(slot, n, m["scenario"], _vector(m["x0"], "x0", 2))


def encode_state(tick: int, x: np.ndarray, v: np.ndarray, true_x: np.ndarray) -> bytes:
    return wire.encode(
        {"tick": tick, "x": _floats(x, 2), "v": _floats(v, 2), "true_x": _floats(true_x, 2)}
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
    wire.require_keys(m, {"tick", "x", "v", "true_x"})
    return State(
        _integer(m["tick"], "tick", 0),
        _vector(m["x"], "x", 2),
        _vector(m["v"], "v", 2),
        _vector(m["true_x"], "true_x", 2),
    )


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
        }
    )


def decode_control(payload: bytes | None) -> Control:
    m = wire.decode_map(payload, MAX_TICK_BYTES)
    wire.require_keys(m, {"tick", "slot", "u", "rho", "malformed"})
    return Control(
        _integer(m["tick"], "tick", READY_TICK),
        _integer(m["slot"], "slot", 0),
        _vector(m["u"], "u", 2),
        wire.finite_float(m["rho"], "rho"),
        _integer(m["malformed"], "malformed", 0),
    )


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
