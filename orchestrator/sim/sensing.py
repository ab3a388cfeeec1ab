"""What a robot senses: its own state with localisation noise, and the bodies around it.

The scenario's `[sensing]` table gives the standard deviations (position in m, velocity
in m/s, per axis) and the range (m) within which a robot senses bodies. Every noise draw
is a keyed Gaussian (common.streams) identified by (seed, tick, robot slot, axis), for a
body also by its rank in the robot's list: the same in both engines and for any batch of
robots. The orchestrator applies it: it owns the truth, and a robot only ever gets the
sensed values (its controller and its field query use them; its radio layer uses the
truth).

Bodies (docs/model.md, "(13) Sensed bodies") are the other robots, alive, dead or frozen
(positions only, no identities), and points of the physical walls, obstacles and movers
(where they are at the tick) every `boundary_spacing` h along their edges. Each robot
gets those within `range` of its true position, nearest first (ties by body index), at
most messages.MAX_BODIES, each with position noise. The in-process engine and the
lock-step state messages carry the same lists, so the robots' controllers get the same
bits either way.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from fluidswarm.agent.batch import Bodies
from fluidswarm.common import streams
from fluidswarm.common.messages import MAX_BODIES
from fluidswarm.common.movers import MoverPath
from fluidswarm.common.scenario import Scenario, Sensing

_AXES = np.arange(2)


def sense(
    sensing: Sensing, seed: int, tick: int, x: np.ndarray, v: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Sensed (x, v), each (N, 2), of the true x, v (N, 2) at `tick` (slots 0..N-1)."""
    if sensing.position_noise == 0.0 and sensing.velocity_noise == 0.0:
        return x, v
    slots = np.arange(len(x))[:, None]
    if sensing.position_noise > 0.0:
        x = x + sensing.position_noise * streams.normal(seed, "sensing/x", tick, slots, _AXES)
    if sensing.velocity_noise > 0.0:
        v = v + sensing.velocity_noise * streams.normal(seed, "sensing/v", tick, slots, _AXES)
    return x, v


def boundary_points(scn: Scenario) -> np.ndarray:
    """Points (M, 2), m, along every edge of domain.outer and of each obstacle (the
    physical ones, not grown by safety_margin): each edge's start vertex, then points at
    equal steps of at most `sensing.boundary_spacing` h to its end (the next edge's
    start)."""
    step = scn.sensing.boundary_spacing * scn.sph.h
    return ring_points([scn.domain.outer, *scn.domain.obstacles], step)


def ring_points(rings: list, step: float) -> np.ndarray:
    """Points (M, 2) every at most `step` m along the edges of closed rings."""
    out = []
    for ring in rings:
        v = np.asarray(ring, dtype=float)
        for a, b in zip(v, np.roll(v, -1, axis=0), strict=True):
            k = max(1, math.ceil(float(np.hypot(*(b - a))) / step))
            t = np.arange(k)[:, None] / k
            out.append(a + t * (b - a))
    return np.concatenate(out) if out else np.zeros((0, 2))


class BodySensor:
    """The bodies each robot senses at a tick: `sense(tick, true_x)` -> Bodies."""

    def __init__(self, scn: Scenario) -> None:
        self.range = scn.sensing.range
        self.noise = scn.sensing.position_noise
        self.seed = scn.seed
        self.dt = scn.time.dt
        self.walls = boundary_points(scn)
        self._walls = cKDTree(self.walls) if len(self.walls) else None  # built once
        step = scn.sensing.boundary_spacing * scn.sph.h
        self.movers = [(MoverPath(m), ring_points([m.polygon], step)) for m in scn.domain.movers]

    def sense(self, tick: int, true_x: np.ndarray) -> Bodies:
        """Every robot's bodies within range of its true position true_x (n, 2), m: the
        other robots, the walls' points, the movers' points where they are at `tick`.
        Bodies are indexed robots first, then walls, then movers (the ties' order)."""
        n = len(true_x)
        moving = [pts + path.offset(tick * self.dt) for path, pts in self.movers]
        points = np.concatenate([true_x, self.walls, *moving])
        reach = self.range * (1.0 + 1e-9)  # the exact cut is below, on d2
        robots = cKDTree(true_x)
        dynamic = cKDTree(np.concatenate([true_x, *moving])) if moving else robots
        near = robots.sparse_distance_matrix(dynamic, reach, output_type="ndarray")
        near["j"] = np.where(near["j"] < n, near["j"], near["j"] + len(self.walls))
        found = [near]
        if self._walls is not None:
            walls = robots.sparse_distance_matrix(self._walls, reach, output_type="ndarray")
            walls["j"] += n
            found.append(walls)
        pairs = np.concatenate(found)
        rows, cols = pairs["i"].astype(np.int64), pairs["j"].astype(np.int64)
        d = points[cols] - true_x[rows]
        d2 = d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]
        keep = (cols != rows) & (d2 <= self.range * self.range)  # exact range, not self
        rows, cols, d2 = rows[keep], cols[keep], d2[keep]
        order = np.lexsort((cols, d2, rows))  # per robot: nearest first, ties by index
        rows, cols = rows[order], cols[order]
        start = np.searchsorted(rows, np.arange(n))
        rank = np.arange(len(rows)) - start[rows]
        keep = rank < MAX_BODIES
        rows, cols, rank = rows[keep], cols[keep], rank[keep]
        k = int(rank.max()) + 1 if len(rank) else 0
        xy = np.zeros((2, k, n))
        valid = np.zeros((k, n), bool)
        sensed = points[cols]
        if self.noise > 0.0:
            key = (rows[:, None], rank[:, None], _AXES)
            sensed = sensed + self.noise * streams.normal(self.seed, "sensing/body", tick, *key)
        xy[:, rank, rows] = sensed.T
        valid[rank, rows] = True
        return Bodies(xy, valid)
