"""The physical world: double integrators (1), solid walls, finite robots, ground truth
and collision accounting.

Units: metres, seconds. Frame: the scenario's world frame. The walls and obstacles that
count for collisions are the physical ones (domain.outer, domain.obstacles), not the
ones grown by safety_margin: the margin is the controller's caution, a robot inside it
has not collided. Walls are solid and robots of `swarm.radius` > 0 do not overlap
(orchestrator.sim.contact); contacts are counted. Obstacle entries and domain exits are
still looked for along every step, and are 0 by construction: they would mean that the
contact model failed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from fluidswarm.common.movers import MoverPath
from fluidswarm.common.scenario import Scenario
from fluidswarm.orchestrator.sim.contact import CONTACT_SKIN_H, Walls, keep_off_walls, separate

CLOSE_PAIR_FRACTION = 0.2
"""Two robots closer than this many h are a close pair (the acceptance threshold)."""
WATCH_H = 0.5
"""A robot whose distance to the walls may be below its radius plus this many h gets the
exact wall tests (and counts in min_clearance) at every step."""


@dataclass
class CollisionLog:
    """What happened to the robots so far.

    obstacle_penetrations: steps in which a robot entered an obstacle (a robot that stays
    inside counts once); domain_exits: the same for leaving the outer polygon;
    close_pair_ticks: (pair, tick) instances closer than the close-pair distance;
    min_pair_distance: the smallest distance between two robots at any tick (metres; inf
    until two robots have been within the pair list's reach); min_dead_distance: the same
    between a robot alive at that tick and a dead one (inf while none is dead or near).
    """

    obstacle_penetrations: int = 0
    domain_exits: int = 0
    close_pair_ticks: int = 0
    min_pair_distance: float = float("inf")
    min_dead_distance: float = float("inf")
    min_wall_clearance: float = float("inf")
    wall_contacts: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    robot_contacts: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    mover_contacts: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    penetrating_robots: set[int] = field(default_factory=set)
    exiting_robots: set[int] = field(default_factory=set)

    def as_events(self) -> dict:
        return {
            "obstacle_penetrations": self.obstacle_penetrations,
            "domain_exits": self.domain_exits,
            "close_pair_ticks": self.close_pair_ticks,
            "min_pair_distance": self.min_pair_distance,
            "min_dead_distance": self.min_dead_distance,
            "min_wall_clearance": self.min_wall_clearance,
            "contacts": {
                "robot_wall": int(self.wall_contacts.sum()),
                "robot_robot": int(self.robot_contacts.sum()) // 2,
                "robot_mover": int(self.mover_contacts.sum()),
            },
            "penetrating_robots": sorted(self.penetrating_robots),
            "exiting_robots": sorted(self.exiting_robots),
        }


class Polygon:
    """A closed polygon for vectorised segment tests: edges (E, 2, 2), bounding box."""

    def __init__(self, vertices: np.ndarray) -> None:
        v = np.asarray(vertices, dtype=float)
        self.a = v
        self.b = np.roll(v, -1, axis=0)
        self.lo = v.min(axis=0)
        self.hi = v.max(axis=0)

    def distance(self, p: np.ndarray) -> np.ndarray:
        """Distance (M,) from points (M, 2) to the nearest point of the boundary, metres."""
        edge = self.b - self.a
        length2 = (edge * edge).sum(axis=1)
        rel = p[:, None, :] - self.a
        t = (rel * edge).sum(axis=2) / np.where(length2 > 0.0, length2, 1.0)
        off = rel - np.clip(t, 0.0, 1.0)[:, :, None] * edge
        return np.sqrt((off * off).sum(axis=2)).min(axis=1)

    def contains(self, p: np.ndarray) -> np.ndarray:
        """Even-odd rule: points (M, 2) strictly inside (boundary points either way)."""
        px, py = p[:, None, 0], p[:, None, 1]
        ax, ay, bx, by = self.a[:, 0], self.a[:, 1], self.b[:, 0], self.b[:, 1]
        straddle = (ay > py) != (by > py)
        with np.errstate(divide="ignore", invalid="ignore"):
            cross_x = ax + (py - ay) * (bx - ax) / (by - ay)
        crossings = straddle & (px < cross_x)
        return (np.count_nonzero(crossings, axis=1) & 1) == 1

    def crossed_by(self, p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
        """Segments p0 -> p1 (M, 2) that touch any edge (closed segments)."""
        ax, ay, bx, by = self.a[:, 0], self.a[:, 1], self.b[:, 0], self.b[:, 1]
        x0, y0, x1, y1 = p0[:, None, 0], p0[:, None, 1], p1[:, None, 0], p1[:, None, 1]
        o1 = (x1 - x0) * (ay - y0) - (y1 - y0) * (ax - x0)
        o2 = (x1 - x0) * (by - y0) - (y1 - y0) * (bx - x0)
        o3 = (bx - ax) * (y0 - ay) - (by - ay) * (x0 - ax)
        o4 = (bx - ax) * (y1 - ay) - (by - ay) * (x1 - ax)
        # The box overlap settles the collinear case (all four orientations zero).
        boxes = (
            (np.minimum(x0, x1) <= np.maximum(ax, bx))
            & (np.minimum(ax, bx) <= np.maximum(x0, x1))
            & (np.minimum(y0, y1) <= np.maximum(ay, by))
            & (np.minimum(ay, by) <= np.maximum(y0, y1))
        )
        hit = (o1 * o2 <= 0.0) & (o3 * o4 <= 0.0) & boxes
        return hit.any(axis=1)

    def crossings(self, p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
        """Segments p0 -> p1 (M, 2) that meet the boundary anywhere along their length.

        A robot's side of the boundary can only change on such a step; the bounding-box
        test keeps the exact test to the few segments near an edge.
        """
        lo = np.minimum(p0, p1)
        hi = np.maximum(p0, p1)
        elo = np.minimum(self.a, self.b)
        ehi = np.maximum(self.a, self.b)
        near = (
            (lo[:, None, 0] <= ehi[:, 0])
            & (hi[:, None, 0] >= elo[:, 0])
            & (lo[:, None, 1] <= ehi[:, 1])
            & (hi[:, None, 1] >= elo[:, 1])
        ).any(axis=1)
        hit = np.zeros(len(p0), bool)
        idx = np.flatnonzero(near)
        if len(idx):
            hit[idx] = self.crossed_by(p0[idx], p1[idx])
        return hit


@dataclass(frozen=True)
class Limits:
    """Optional actuator limits: |u| <= max_accel (m/s^2), |v| <= max_speed (m/s)."""

    max_speed: float | None
    max_accel: float | None


class World:
    """Ground truth of N point robots, eq. (1): dx/dt = v, dv/dt = u, symplectic Euler."""

    def __init__(self, scn: Scenario, x0: np.ndarray) -> None:
        self.dt = scn.time.dt
        self.limits = Limits(scn.control.max_speed, scn.control.max_accel)
        self.x = np.array(x0, dtype=float)
        self.v = np.zeros_like(self.x)
        self.close_distance = CLOSE_PAIR_FRACTION * scn.sph.h
        self.outer = Polygon(scn.domain.outer)
        self.obstacles = [Polygon(o) for o in scn.domain.obstacles]
        n = len(self.x)
        self.log = CollisionLog(
            wall_contacts=np.zeros(n, np.int64),
            robot_contacts=np.zeros(n, np.int64),
            mover_contacts=np.zeros(n, np.int64),
        )
        self._in_obstacle = self._inside_obstacles(self.x)
        self._outside = ~self.outer.contains(self.x)
        scale = max(1.0, float(np.abs(self.outer.a).max()))
        self._slack = 1e-9 * scale  # far above the rounding of distances and of motion
        self.walls = Walls([scn.domain.outer, *scn.domain.obstacles])
        self._clearance = self._wall_distance(self.x)
        self.radius = scn.swarm.radius
        self.reach = max(self.radius, CONTACT_SKIN_H * scn.sph.h)  # kept off the walls by
        self._watch = self.reach + WATCH_H * scn.sph.h
        self._on_wall = np.zeros(n, bool)
        self._on_mover = np.zeros(n, bool)
        self._touching: set[tuple[int, int]] = set()
        self.movers = [MoverPath(m) for m in scn.domain.movers]
        self.steps = 0  # steps integrated: the time of the movers is steps dt

    def _wall_distance(self, p: np.ndarray) -> np.ndarray:
        """A lower bound (M,) of each point's distance to every wall and obstacle edge."""
        return self.walls.closest(p)[0] - self._slack

    def _inside_obstacles(self, p: np.ndarray) -> np.ndarray:
        inside = np.zeros(len(p), bool)
        for poly in self.obstacles:
            inside |= poly.contains(p)
        return inside

    def step(self, u: np.ndarray) -> None:
        """Advance one dt under controls u (N, 2) and account for what the motion touched."""
        u = _clip_norm(u, self.limits.max_accel)
        v = _clip_norm(self.v + u * self.dt, self.limits.max_speed)
        x0 = self.x
        x1 = x0 + v * self.dt
        if self.radius > 0.0:
            x1, v = self._separate(x1, v)
        if self.movers:
            x1, v = self._movers(x0, x1, v)
        self.steps += 1
        move = x1 - x0
        # A robot whose travel since its last check is below its distance to every wall
        # less its reach cannot have touched one: only the others get the exact tests.
        self._clearance -= np.sqrt(move[:, 0] * move[:, 0] + move[:, 1] * move[:, 1])
        near = np.flatnonzero(self._clearance < self._watch)
        on_wall = np.zeros(len(x1), bool)
        if near.size:
            xn, vn, touched, dist = keep_off_walls(
                self.walls, x0[near], x1[near], v[near], self.reach
            )
            if touched.any():
                x1[near], v[near] = xn, vn
                on_wall[near] = touched
            self._account(near, x0[near], xn)
            exact = dist - self._slack  # _wall_distance(xn), measured by keep_off_walls
            self._clearance[near] = exact
            surface = float(exact.min()) + self._slack - self.radius
            self.log.min_wall_clearance = min(self.log.min_wall_clearance, surface)
        self.log.wall_contacts += on_wall & ~self._on_wall
        self._on_wall = on_wall
        self.v, self.x = v, x1

    def _movers(
        self, x0: np.ndarray, x1: np.ndarray, v: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The movers push what they meet in this step (orchestrator.sim.contact); a robot
        that ends inside one (squeezed against a wall) is put back on its surface."""
        t0, t1 = self.steps * self.dt, (self.steps + 1) * self.dt
        on = np.zeros(len(x1), bool)
        for mover in self.movers:
            before, after = mover.vertices(t0), mover.vertices(t1)
            shift = after[0] - before[0]
            lo = np.minimum(before.min(axis=0), after.min(axis=0)) - self._watch
            hi = np.maximum(before.max(axis=0), after.max(axis=0)) + self._watch
            box = ((x1 >= lo) & (x1 <= hi)).all(axis=1) | ((x0 >= lo) & (x0 <= hi)).all(axis=1)
            near = np.flatnonzero(box)
            if not near.size:
                continue
            walls = Walls([after])
            xn, vn, touched, dist = keep_off_walls(
                walls, x0[near], x1[near], v[near], self.reach, shift, shift / self.dt
            )
            inside = np.flatnonzero(Polygon(after).contains(xn))
            if inside.size:  # only if squeezed: take the way out nearest to it
                depth, foot = walls.closest(xn[inside])
                out = (foot - xn[inside]) / np.maximum(depth, 1e-300)[:, None]
                xn[inside] = foot + self.reach * out
                touched[inside] = True
                dist[inside] = walls.closest(xn[inside])[0]
            x1[near], v[near] = xn, vn
            on[near] |= touched
            gap = float(dist.min()) - self.radius
            self.log.min_wall_clearance = min(self.log.min_wall_clearance, gap)
        self.log.mover_contacts += on & ~self._on_mover
        self._on_mover = on
        return x1, v

    def _separate(self, x: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Robot-robot contacts (orchestrator.sim.contact.separate), counted as events."""
        x, v, touching = separate(x, v, self.radius)
        for i, j in touching - self._touching:
            self.log.robot_contacts[i] += 1
            self.log.robot_contacts[j] += 1
        self._touching = touching
        return x, v

    def _account(self, robots: np.ndarray, x0: np.ndarray, x1: np.ndarray) -> None:
        """Entries into obstacles and exits from the domain along the segments x0 -> x1
        of these robots.

        Every robot starts in the free space (the scenario is validated), so entering or
        leaving means meeting a boundary; a robot that stays inside counts once.
        """
        crossed = np.zeros(len(x0), bool)
        for poly in self.obstacles:
            crossed |= poly.crossings(x0, x1)
        if crossed.any():
            at = np.flatnonzero(crossed)
            idx = robots[at]
            entered = idx[~self._in_obstacle[idx]]
            self.log.obstacle_penetrations += len(entered)
            self.log.penetrating_robots.update(entered.tolist())
            self._in_obstacle[idx] = self._inside_obstacles(x1[at])
        crossed = self.outer.crossings(x0, x1)
        if crossed.any():
            at = np.flatnonzero(crossed)
            idx = robots[at]
            left = idx[~self._outside[idx]]
            self.log.domain_exits += len(left)
            self.log.exiting_robots.update(left.tolist())
            self._outside[idx] = ~self.outer.contains(x1[at])

    def account_pairs(self, d2: np.ndarray, mixed: np.ndarray | None = None) -> None:
        """Close pairs and the minimum distance, from the squared distances d2 (m^2) of
        this tick's candidate pairs (a superset of the pairs that can be close); `mixed`
        marks the pairs of an alive and a dead robot (None: nobody is dead)."""
        if not len(d2):
            return
        closest = float(d2.min())
        if closest < self.close_distance**2:
            self.log.close_pair_ticks += int(np.count_nonzero(d2 < self.close_distance**2))
        self.log.min_pair_distance = min(self.log.min_pair_distance, math.sqrt(closest))
        if mixed is not None and mixed.any():
            nearest = math.sqrt(float(d2[mixed].min()))
            self.log.min_dead_distance = min(self.log.min_dead_distance, nearest)


def _clip_norm(a: np.ndarray, limit: float | None) -> np.ndarray:
    """Rows of a (N, 2) scaled down to norm <= limit (unchanged when limit is None)."""
    if limit is None:
        return a
    n2 = a[:, 0] * a[:, 0] + a[:, 1] * a[:, 1]
    scale = np.where(n2 > limit * limit, limit / np.sqrt(np.maximum(n2, limit * limit)), 1.0)
    return a * scale[:, None]
