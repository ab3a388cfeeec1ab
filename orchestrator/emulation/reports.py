"""What each robot process last reported with its control (the counts its message and
radio layers keep), and the deadline misses the lock-step counted for it."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fluidswarm.common import messages


@dataclass
class RobotReports:
    """Per slot (n,): the robot's pid, malformed messages, refused switches, field
    failures and late beacons (with `late_from`: per receiver, (sender, count) pairs) as
    last reported; deadline misses as counted here."""

    n: int
    pids: np.ndarray = field(init=False)
    malformed: np.ndarray = field(init=False)
    switches_refused: np.ndarray = field(init=False)
    field_failures: np.ndarray = field(init=False)
    late: np.ndarray = field(init=False)
    late_from: list[tuple[tuple[int, int], ...]] = field(init=False)
    deadline_misses: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        n = self.n
        self.pids = np.zeros(n, np.int64)
        self.malformed = np.zeros(n, np.int64)
        self.switches_refused = np.zeros(n, np.int64)
        self.field_failures = np.zeros(n, np.int64)
        self.late = np.zeros(n, np.int64)
        self.late_from = [()] * n
        self.deadline_misses = np.zeros(n, np.int64)

    def take(self, taken: list[messages.Control]) -> None:
        """What these controls (one per slot at most) report."""
        slots = [c.slot for c in taken]
        self.malformed[slots] = [c.malformed for c in taken]
        self.switches_refused[slots] = [c.switches_refused for c in taken]
        self.pids[slots] = [c.pid for c in taken]
        self.field_failures[slots] = [c.field_failures for c in taken]
        self.late[slots] = [c.late for c in taken]
        for c in taken:
            self.late_from[c.slot] = c.late_from
