"""The wall clock of real-time runs: tick k is due at t0 + k dt / time_scale.

time_scale is simulated seconds per wall second (1: real time). The clock never waits
for anyone: a tick that starts late starts at once and is counted (the physics fell
behind its schedule and catches up by running ticks back to back).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any


class WallClock:
    """A `Clock` (orchestrator.sim.engine) on a monotonic clock; clock and sleep (s) are
    injectable for tests."""

    def __init__(
        self,
        dt: float,
        time_scale: float,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.time_scale = time_scale
        self.period = dt / time_scale  # wall s per tick
        self.clock = clock
        self.sleep = sleep
        self.t0 = 0.0
        self.overruns = 0  # ticks that ended after the next tick was due
        self.max_lag = 0.0  # s a tick started after it was due, at most
        self.ticks = 0

    def start(self) -> None:
        self.t0 = self.clock()

    def due(self, tick: int) -> float:
        return self.t0 + tick * self.period

    def wait(self, tick: int) -> None:
        due, now = self.due(tick), self.clock()
        if now < due:
            self.sleep(due - now)
        else:
            self.max_lag = max(self.max_lag, now - due)

    def done(self, tick: int) -> None:
        self.ticks = tick + 1
        if self.clock() > self.due(tick) + self.period:
            self.overruns += 1

    def ledger(self) -> dict[str, Any]:
        return {
            "schedule": {
                "time_scale": self.time_scale,
                "period_ms": self.period * 1e3,
                "ticks": self.ticks,
                "scheduled_seconds": self.ticks * self.period,
                "wall_seconds": self.clock() - self.t0,
                "overruns": self.overruns,
                "max_lag_ms": self.max_lag * 1e3,
            }
        }
