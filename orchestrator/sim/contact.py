"""Solid walls and finite robots: the physics' contact model (docs/model.md, "(1)").

Inelastic, with no overlap. A robot of radius r (`swarm.radius`, m; 0 for points) never
comes closer than r to a wall or obstacle edge, and with r > 0 two robots never closer
than 2 r (centre to centre):
- **walls**: a step whose segment crosses an edge goes as far as the edge, then slides
  along it for what is left of the step less its normal part, set back along the
  edge's normal to r from it; a robot that ends closer than r to an edge (a
  corner, a push from another robot) is moved along the normal from the nearest edge
  point to r. Its velocity loses its component into the wall, keeps the tangential
  one (it slides). Points (r = 0) are held CONTACT_SKIN_H h off the edge, where the
  inside/outside tests are unambiguous.
- **robots** (r > 0): each pair closer than 2 r, in ascending (i, j), is pushed apart
  symmetrically along the line of centres to 2 r, and if they approach, both get the
  mean of their normal velocities (a perfectly inelastic collision); PASSES sweeps, then
  the walls (which win where both press).
Everything is numpy on the true state in the orchestrator, in a fixed order: both
engines run it, so they stay bit-identical; a step that touches nothing is unchanged
to the bit.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

CONTACT_SKIN_H = 1e-6
"""A robot of radius 0 is held this many h off a wall: its point is never on an edge."""
PASSES = 3
"""Sweeps of the robot-robot and nearest-edge corrections (corners need two)."""
TOUCH_M = 1e-9
"""A robot within its reach plus this (m) of a wall touches it: one riding on a wall (or
a mover) at exactly its reach stays in contact instead of flickering in and out."""


class Walls:
    """Every edge of the outer polygon and the obstacles: a, b (E, 2), m."""

    def __init__(self, rings: list[np.ndarray]) -> None:
        rings = [np.asarray(r, dtype=float) for r in rings]
        self.a = np.concatenate(rings)
        self.b = np.concatenate([np.roll(r, -1, axis=0) for r in rings])
        e = self.b - self.a
        self.edge = e
        self.length2 = (e * e).sum(axis=1)
        self.normal = np.column_stack([-e[:, 1], e[:, 0]]) / np.sqrt(self.length2)[:, None]

    def closest(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance (M,) from points p (M, 2) to the nearest edge point, and that point."""
        rel = p[:, None, :] - self.a  # (M, E, 2)
        t = np.clip((rel * self.edge).sum(axis=2) / self.length2, 0.0, 1.0)
        foot = self.a + t[:, :, None] * self.edge
        off = p[:, None, :] - foot
        d2 = (off * off).sum(axis=2)
        k = d2.argmin(axis=1)
        rows = np.arange(len(p))
        return np.sqrt(d2[rows, k]), foot[rows, k]

    def first_crossing(self, p0: np.ndarray, p1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For segments p0 -> p1 (M, 2): the fraction t (M,) at which each first meets an
        edge (inf if none) and that edge's index. Parallel edges never count: a robot
        held off every wall cannot move along one's line."""
        d = p1 - p0
        e = self.edge
        w = self.a - p0[:, None, :]  # (M, E, 2)
        denom = d[:, None, 0] * e[:, 1] - d[:, None, 1] * e[:, 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (w[:, :, 0] * e[:, 1] - w[:, :, 1] * e[:, 0]) / denom
            s = (w[:, :, 0] * d[:, None, 1] - w[:, :, 1] * d[:, None, 0]) / denom
        hit = (denom != 0.0) & (t >= 0.0) & (t <= 1.0) & (s >= 0.0) & (s <= 1.0)
        t = np.where(hit, t, np.inf)
        k = t.argmin(axis=1)
        return t[np.arange(len(p0)), k], k


def keep_off_walls(
    walls: Walls,
    x0: np.ndarray,
    x1: np.ndarray,
    v: np.ndarray,
    reach: float,
    shift: np.ndarray | None = None,
    wall_v: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Robots that moved x0 -> x1 (M, 2) with velocity v (M, 2), each at least `reach`
    (m) from every wall at x0: their positions and velocities after the walls, which
    of them touched one (M,) bool, and the distance (M,) from each new position to the
    walls (m), as Walls.closest. `shift` (2,), m: the walls moved by it in this step
    (a mover, at its new place in `walls`) with velocity wall_v (2,), m/s: the robot's
    motion relative to them is x0 + shift -> x1, and a robot they hit takes their
    normal velocity."""
    start = x0.copy() if shift is None else x0 + shift
    x, v = x1.copy(), v.copy()
    normal = np.zeros_like(x)
    touched = np.zeros(len(x), bool)
    for sweep in range(PASSES):
        t, k = walls.first_crossing(start, x)
        hit = np.flatnonzero(np.isfinite(t))
        if not hit.size:
            break
        d = x[hit] - start[hit]
        meet = start[hit] + t[hit, None] * d
        n = walls.normal[k[hit]]
        side = np.sign(((start[hit] - meet) * n).sum(axis=1))  # towards where it came from
        n = n * side[:, None]
        # What is left of the step slides along the wall (the slide may meet the next
        # wall at a corner: another sweep; in the last one the robot stops where it is).
        rest = (1.0 - t[hit, None]) * d
        slide = rest - (rest * n).sum(axis=1)[:, None] * n if sweep < PASSES - 1 else 0.0
        start[hit] = meet + reach * n
        x[hit] = start[hit] + slide
        normal[hit] = n
        touched[hit] = True
    for _ in range(PASSES):
        dist, foot = walls.closest(x)
        close = np.flatnonzero(dist < reach)
        if not close.size:
            break
        off = x[close] - foot[close]
        far = dist[close] > 0.0
        n = np.where(far[:, None], off / np.where(far, dist[close], 1.0)[:, None], 0.0)
        x[close] = foot[close] + reach * n
        normal[close] = n
        touched[close] = True
    dist, foot = walls.closest(x)
    riding = ~touched & (dist < reach + TOUCH_M)
    if riding.any():  # in contact without a correction: the normal from the nearest point
        off = x[riding] - foot[riding]
        normal[riding] = off / np.maximum(dist[riding], 1e-300)[:, None]
        touched |= riding
    vn = (v * normal).sum(axis=1)
    if wall_v is not None:
        vn -= (normal * wall_v).sum(axis=1)  # relative to the moving wall
    into = touched & (vn < 0.0)
    v[into] -= vn[into, None] * normal[into]
    return x, v, touched, dist


def separate(
    x: np.ndarray, v: np.ndarray, radius: float
) -> tuple[np.ndarray, np.ndarray, set[tuple[int, int]]]:
    """Robots at x (N, 2) with velocity v (N, 2) and radius r > 0: positions and
    velocities with no two closer than 2 r, and the pairs (i < j) that touched."""
    x, v = x.copy(), v.copy()
    touching: set[tuple[int, int]] = set()
    reach = 2.0 * radius
    for _ in range(PASSES):
        ij = cKDTree(x).query_pairs(reach, output_type="ndarray")
        if not len(ij):
            break
        ij = ij[np.lexsort((ij[:, 1], ij[:, 0]))]
        moved = False
        for i, j in ij.tolist():
            d = x[j] - x[i]
            dist = float(np.hypot(d[0], d[1]))
            if dist >= reach:
                continue
            n = d / dist if dist > 0.0 else np.array([1.0, 0.0])
            push = 0.5 * (reach - dist) * n
            x[i] -= push
            x[j] += push
            closing = float((v[j] - v[i]) @ n)
            if closing < 0.0:
                v[i] += 0.5 * closing * n
                v[j] -= 0.5 * closing * n
            touching.add((i, j))
            moved = True
        if not moved:
            break
    return x, v, touching
