"""The world's half of a real-time step's timing: when it published each tick's states
and when it took each control, on request.

Off unless FLUIDSWARM_PROFILE names a file when the run starts (agent/profile.py: the
robots' half goes to the same file). Off, `from_env()` gives a `NoStepTimes`, whose
calls do nothing and read no clock. On, the run appends one JSON line at its end:

    {"role": "world", "published": [[tick, t_first, t_last], ...],
     "taken": [[slot, state_tick, t], ...]}

with every time in seconds of the machine's monotonic clock (time.monotonic, which
every process of the run reads alike): t_first before the tick's first state was
put, t_last after its last one. benchmarks/realtime_breakdown.py joins them with the
robots' records.
"""

from __future__ import annotations

import json
import os
import time
from typing import Protocol

from fluidswarm.agent.profile import ENV, append_line


class Times(Protocol):
    def publishing(self) -> None: ...
    def published(self, tick: int) -> None: ...
    def taken(self, slot: int, state_tick: int) -> None: ...
    def write(self) -> None: ...


class NoStepTimes:
    """Timing off: nothing is recorded."""

    def publishing(self) -> None:
        pass

    def published(self, tick: int) -> None:
        pass

    def taken(self, slot: int, state_tick: int) -> None:
        pass

    def write(self) -> None:
        pass


class StepTimes:
    """Timing on: the times of publications and takes, written to `target` at the end."""

    def __init__(self, target: str) -> None:
        self.target = target
        self._first = 0.0
        self.published_at: list[tuple[int, float, float]] = []
        self.taken_at: list[tuple[int, int, float]] = []

    def publishing(self) -> None:
        """A tick's states are about to be put."""
        self._first = time.monotonic()

    def published(self, tick: int) -> None:
        """... and now they are."""
        self.published_at.append((tick, self._first, time.monotonic()))

    def taken(self, slot: int, state_tick: int) -> None:
        self.taken_at.append((slot, state_tick, time.monotonic()))

    def write(self) -> None:
        """Append the record as one JSON line (one write: the robots append to it too)."""
        record = {"role": "world", "published": self.published_at, "taken": self.taken_at}
        append_line(self.target, json.dumps(record) + "\n")


def from_env() -> Times:
    """StepTimes writing to the file FLUIDSWARM_PROFILE names (not "1" or "stderr", which
    only the robots' logs can take), else NoStepTimes."""
    target = os.environ.get(ENV, "")
    return StepTimes(target) if target and target not in ("1", "stderr") else NoStepTimes()
