"""The world (orchestrator/physics.py): integration, actuator limits, and collision
accounting along each step's segment."""

from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry import LineString
from shapely.geometry import Polygon as ShapelyPolygon

from fluidswarm.common.scenario import scenario_from_dict
from fluidswarm.orchestrator.sim.physics import Polygon, World

OUTER = [[0, 0], [20, 0], [20, 10], [0, 10]]
OBSTACLE = [[8, 4], [12, 4], [12, 6], [8, 6]]


def world(points: list[list[float]], dt: float = 0.1, **control: float) -> World:
    scn = scenario_from_dict(
        {
            "name": "t",
            "domain": {"outer": OUTER, "obstacles": [OBSTACLE]},
            "pattern": {"kind": "circle", "center": [16, 5], "radius": 2.0, "band": 0.5},
            "swarm": {"count": len(points), "start": {"kind": "points", "points": points}},
            "time": {"dt": dt},
            "control": control,
        }
    )
    return World(scn, np.array(points, dtype=float))


def test_symplectic_euler() -> None:
    w = world([[1.0, 1.0], [2.0, 2.0]], dt=0.1)
    w.v[:] = [[1.0, 0.0], [0.0, -1.0]]
    u = np.array([[2.0, 0.0], [0.0, 4.0]])
    w.step(u)
    np.testing.assert_allclose(w.v, [[1.2, 0.0], [0.0, -0.6]])
    np.testing.assert_allclose(w.x, [[1.12, 1.0], [2.0, 1.94]])  # x uses the new v


def test_speed_and_acceleration_limits() -> None:
    w = world([[1.0, 1.0], [3.0, 3.0]], dt=0.1, max_speed=1.0, max_accel=2.0)
    w.step(np.array([[30.0, 40.0], [0.3, 0.4]]))
    np.testing.assert_allclose(w.v, [[0.12, 0.16], [0.03, 0.04]])  # |u| clipped to 2
    for _ in range(20):
        w.step(np.array([[30.0, 40.0], [0.0, 0.0]]))
    np.testing.assert_allclose(np.hypot(*w.v[0]), 1.0)
    np.testing.assert_allclose(w.v[1], [0.03, 0.04])


def test_a_step_through_an_obstacle_is_a_penetration() -> None:
    w = world([[7.0, 5.0], [7.0, 8.0]], dt=1.0)
    w.v[:] = [[6.0, 0.0], [6.0, 0.0]]  # robot 0 jumps from x=7 to x=13, over the box
    w.step(np.zeros((2, 2)))
    assert w.x[0, 0] == 13.0  # both end points outside the obstacle
    assert w.log.obstacle_penetrations == 1
    assert w.log.penetrating_robots == {0}


def test_staying_inside_counts_once_and_re_entering_again() -> None:
    w = world([[7.5, 5.0]], dt=1.0)
    w.v[:] = [[1.0, 0.0]]
    for _ in range(3):  # 8.5, 9.5, 10.5: inside from the first step on
        w.step(np.zeros((1, 2)))
    assert w.log.obstacle_penetrations == 1
    w.v[:] = [[-3.0, 0.0]]
    w.step(np.zeros((1, 2)))  # 7.5: out again
    w.v[:] = [[1.0, 0.0]]
    w.step(np.zeros((1, 2)))  # 8.5: in again
    assert w.log.obstacle_penetrations == 2


def test_leaving_the_domain() -> None:
    w = world([[19.5, 5.0], [1.0, 1.0]], dt=1.0)
    w.v[:] = [[1.0, 0.0], [0.0, 0.5]]
    w.step(np.zeros((2, 2)))
    assert w.log.domain_exits == 1 and w.log.exiting_robots == {0}
    w.step(np.zeros((2, 2)))
    assert w.log.domain_exits == 1  # still outside: not a new exit
    assert w.log.obstacle_penetrations == 0


def test_grazing_moves_near_walls_are_not_collisions() -> None:
    w = world([[7.9, 5.0], [0.1, 5.0]], dt=0.01)
    w.v[:] = [[0.0, 1.0], [0.0, -1.0]]
    for _ in range(50):
        w.step(np.zeros((2, 2)))
    assert w.log.obstacle_penetrations == 0 and w.log.domain_exits == 0


def test_close_pairs_and_minimum_distance() -> None:
    w = world([[1.0, 1.0], [1.1, 1.0], [3.0, 1.0]])
    w.account_pairs(np.array([0.1, 2.0, 1.9]) ** 2)
    assert w.log.close_pair_ticks == 1
    np.testing.assert_allclose(w.log.min_pair_distance, 0.1)
    w.account_pairs(np.array([0.15, 0.5]) ** 2)
    assert w.log.close_pair_ticks == 2
    np.testing.assert_allclose(w.log.min_pair_distance, 0.1)
    w.account_pairs(np.zeros(0))
    assert w.log.close_pair_ticks == 2


def test_polygon_tests_agree_with_shapely() -> None:
    rng = np.random.default_rng(5)
    ring = np.array([[0, 0], [6, 0], [6, 5], [3, 2], [0, 5]], dtype=float)  # not convex
    poly, ref = Polygon(ring), ShapelyPolygon(ring)
    p = rng.uniform(-1, 7, size=(2000, 2))
    inside = poly.contains(p)
    assert np.array_equal(inside, shapely.contains_xy(ref, p[:, 0], p[:, 1]))
    q = p + rng.normal(0, 1.0, size=p.shape)
    lines = shapely.linestrings(np.stack([p, q], axis=1))
    expect = shapely.intersects(lines, LineString(np.vstack([ring, ring[:1]])))
    assert np.array_equal(poly.crossings(p, q), expect)
    assert 100 < expect.sum() < 1900


def test_wall_distance_is_the_exact_distance_to_the_edges() -> None:
    rng = np.random.default_rng(5)
    p = rng.uniform([-5, -5], [25, 15], (500, 2))
    want = shapely.distance(ShapelyPolygon(OBSTACLE).exterior, shapely.points(p))
    np.testing.assert_allclose(Polygon(np.array(OBSTACLE, float)).distance(p), want, atol=1e-12)


def test_skipping_far_robots_finds_every_crossing_an_exhaustive_check_finds() -> None:
    """The clearance broad phase only skips segments that cannot touch a wall: random
    walks with steps from 1 mm to 3 m near the walls and the obstacle give the same log
    as testing every segment exactly."""
    rng = np.random.default_rng(6)
    start = rng.uniform([0.5, 0.5], [7.5, 9.5], (200, 2))
    w = world(start.tolist(), dt=1.0)
    outer, obstacle = Polygon(np.array(OUTER, float)), Polygon(np.array(OBSTACLE, float))
    inside, outside = obstacle.contains(start), ~outer.contains(start)
    entries = exits = 0
    for _ in range(300):
        x0 = w.x.copy()
        w.v = rng.standard_normal(x0.shape) * 10.0 ** rng.uniform(-3, 0.5, (len(x0), 1))
        w.step(np.zeros_like(x0))
        hit = obstacle.crossings(x0, w.x)
        entries += int((hit & ~inside).sum())
        inside[hit] = obstacle.contains(w.x[hit])
        hit = outer.crossings(x0, w.x)
        exits += int((hit & ~outside).sum())
        outside[hit] = ~outer.contains(w.x[hit])
    assert entries > 10 and exits > 10  # the walks really met the walls
    assert (w.log.obstacle_penetrations, w.log.domain_exits) == (entries, exits)
