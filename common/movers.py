"""Moving obstacles: where each one is at a time (docs/scenarios.md, `[[domain.movers]]`).

A mover is a polygon (m, relative to its reference point) whose reference point follows
its waypoints at a constant speed from its start time: before it, at the first waypoint;
after the last one, there (or, with `loop`, on round the closed path). A pure function of
the simulated time, so the physics, the sensing and the figures agree on it. Movers are
in the world (solid: orchestrator.sim.contact) and in sensing, not in the field: the
navigation field is the static one of the domain, as in the paper.
"""

from __future__ import annotations

import numpy as np

from fluidswarm.common.scenario import Mover


class MoverPath:
    """One mover's polygon and path: `offset(t)` (m) of its reference point at t (s)."""

    def __init__(self, mover: Mover) -> None:
        self.polygon = np.asarray(mover.polygon, dtype=float)
        pts = np.asarray(mover.waypoints, dtype=float)
        if mover.loop:
            pts = np.vstack([pts, pts[:1]])
        self.points = pts
        step = np.diff(pts, axis=0)
        self.length = np.hypot(step[:, 0], step[:, 1])
        self.along = np.concatenate([[0.0], np.cumsum(self.length)])  # m, at each waypoint
        self.speed = mover.speed
        self.start = mover.start
        self.loop = mover.loop

    def offset(self, t: float) -> np.ndarray:
        """The reference point (2,) at simulated time t (s)."""
        s = max(0.0, t - self.start) * self.speed
        total = float(self.along[-1])
        s = s % total if self.loop and total > 0.0 else min(s, total)
        i = min(int(np.searchsorted(self.along, s, side="right")) - 1, len(self.length) - 1)
        frac = (s - self.along[i]) / self.length[i] if self.length[i] > 0.0 else 0.0
        return self.points[i] + frac * (self.points[i + 1] - self.points[i])

    def vertices(self, t: float) -> np.ndarray:
        """The polygon (V, 2), m, at time t."""
        return self.polygon + self.offset(t)

    def departure(self) -> float:
        """The time (s) it reaches its last waypoint (inf with loop)."""
        return np.inf if self.loop else self.start + float(self.along[-1]) / self.speed
