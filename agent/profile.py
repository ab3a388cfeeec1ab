"""Where a robot's control step goes: CPU time of its Python thread per part, on request.

Off unless the environment variable FLUIDSWARM_PROFILE is set when the robot process
starts. Off, `from_env()` gives `OFF`, a `NullProfile` whose calls do nothing: no clock is
read, nothing is written, and the loop calls it as it would a `Profile`, with no test of
its own. On, it gives a `Profile`, and each call site `lap(part)` charges the time since
the previous lap to `part`: CPU time of the calling thread (`time.thread_time_ns`, so
the zenoh runtime's own threads are not in it) and wall time (`time.perf_counter_ns`; a
part that waits, the state's arrival or the field's round trip, shows it there). The
parts partition the loop: their sum is the loop's whole time on that thread.

A real-time robot (agent/realtime.py) has parts of its own (REALTIME_PARTS) and also
marks each step (`mark`): when it began to wait for a state, when it started its step
with one and when its control was sent, on the machine's monotonic clock, which the
world's own record (orchestrator/emulation/steptimes.py) reads too.

At stop the robot writes one JSON line (`Profile.report`): to its stderr (its log in the
run's processes/ folder) when the variable is "1" or "stderr", else appended to the file
the variable names (one write per robot, so many robots can share a file).
benchmarks/robot_tick_bench.py and benchmarks/realtime_breakdown.py read it.
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Callable, Mapping
from typing import Any, Protocol

ENV = "FLUIDSWARM_PROFILE"
PARTS = ("state", "beacons", "radio", "controller", "field", "publish", "other")
"""state: receive and decode the state; beacons: drain and decode the beacon cells; radio:
the radio layer (hear, inbox); controller: agent.controller.control; field: the field
query (a round trip); publish: encode and publish the beacon and the control; other: the
rest of the loop (beacon-cell subscriptions, bookkeeping)."""
REALTIME_PARTS = ("state", "beacons", "field", "controller", "subscribe", "publish")
"""A real-time robot's: state: wait for the newest state and decode it (its switches
too); beacons: drain the beacon cells into the radio layer; field: the field answer;
controller: the radio's inbox and the controller's step; subscribe: the beacon-cell
subscriptions; publish: the beacon, the counts and the control."""

Clock = Callable[[], int]


class Profiler(Protocol):
    """What the robot's loop calls: a `Profile`, or `OFF` (a `NullProfile`)."""

    def start(self) -> None: ...
    def lap(self, part: str) -> None: ...
    def tick(self) -> None: ...
    def mark(self, tick: int, waited: float, started: float, done: float) -> None: ...
    def write(self, **extra: Any) -> None: ...


class Profile:
    """Per-part CPU and wall nanoseconds and a tick count, accumulated by `lap` calls."""

    def __init__(
        self,
        target: str = "stderr",
        cpu_clock: Clock = time.thread_time_ns,
        wall_clock: Clock = time.perf_counter_ns,
        parts: tuple[str, ...] = PARTS,
    ) -> None:
        self.target = target  # where `write` goes: "1" or "stderr", else a file path
        self._cpu_clock = cpu_clock
        self._wall_clock = wall_clock
        self.cpu_ns = dict.fromkeys(parts, 0)
        self.wall_ns = dict.fromkeys(parts, 0)
        self.ticks = 0
        self.steps: list[tuple[int, float, float, float]] = []
        self._cpu = cpu_clock()
        self._wall = wall_clock()

    def start(self) -> None:
        """Begin a lap here without charging anything (e.g. at the top of the loop)."""
        self._cpu = self._cpu_clock()
        self._wall = self._wall_clock()

    def lap(self, part: str) -> None:
        """Charge the time since the previous lap (or start) to `part` (one of PARTS)."""
        cpu, wall = self._cpu_clock(), self._wall_clock()
        self.cpu_ns[part] += cpu - self._cpu
        self.wall_ns[part] += wall - self._wall
        self._cpu, self._wall = cpu, wall

    def tick(self) -> None:
        self.ticks += 1

    def mark(self, tick: int, waited: float, started: float, done: float) -> None:
        """A step with the state of `tick`: when the robot began to wait for it, started
        its step and sent its control (monotonic s)."""
        self.steps.append((tick, waited, started, done))

    def report(self, **extra: Any) -> dict[str, Any]:
        """The totals as plain data, with `extra` fields (e.g. the robot's slot)."""
        marked = {"steps": self.steps} if self.steps else {}
        return {
            **extra,
            "ticks": self.ticks,
            "cpu_ns": dict(self.cpu_ns),
            "wall_ns": dict(self.wall_ns),
            **marked,
        }

    def write(self, **extra: Any) -> None:
        """The report as one JSON line to stderr ("1", "stderr") or appended to the file
        `target` in one write."""
        line = json.dumps(self.report(**extra), sort_keys=True) + "\n"
        if self.target in ("1", "stderr"):
            print(f"profile {line}", end="", file=sys.stderr, flush=True)
            return
        append_line(self.target, line)


def append_line(target: str, line: str) -> None:
    """Append `line` to the file `target` in one write: the robots and the world share
    one file, and O_APPEND keeps each line whole."""
    fd = os.open(target, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        os.write(fd, line.encode())
    finally:
        os.close(fd)


class NullProfile:
    """Profiling off: every call does nothing (no clock read, nothing written)."""

    def start(self) -> None:
        pass

    def lap(self, part: str) -> None:
        pass

    def tick(self) -> None:
        pass

    def mark(self, tick: int, waited: float, started: float, done: float) -> None:
        pass

    def write(self, **extra: Any) -> None:
        pass


OFF = NullProfile()
"""The profiler of a robot that was not asked to profile."""


def from_env(
    environ: Mapping[str, str] = os.environ, parts: tuple[str, ...] = PARTS, **clocks: Clock
) -> Profiler:
    """A Profile of `parts` writing to ENV's value if ENV is set (non-empty) in `environ`,
    else OFF (no Profile is created and no clock is read)."""
    value = environ.get(ENV, "")
    return Profile(value, parts=parts, **clocks) if value else OFF
