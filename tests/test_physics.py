"""The world (orchestrator/sim/physics.py, contact.py): integration, actuator limits,
solid walls (a robot stops at a wall and slides along it), robots of a radius that
touch without overlap, contact events, and the collision accounting."""

from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry import LineString
from shapely.geometry import Polygon as ShapelyPolygon

from fluidswarm.common.scenario import scenario_from_dict
from fluidswarm.orchestrator.sim.contact import CONTACT_SKIN_H
from fluidswarm.orchestrator.sim.physics import Polygon, World

OUTER = [[0, 0], [20, 0], [20, 10], [0, 10]]
OBSTACLE = [[8, 4], [12, 4], [12, 6], [8, 6]]


def world(
    points: list[list[float]], dt: float = 0.1, radius: float = 0.0, **control: float
) -> World:
    scn = scenario_from_dict(
        {
            "name": "t",
            "domain": {"outer": OUTER, "obstacles": [OBSTACLE]},
            "pattern": {"kind": "circle", "center": [16, 5], "radius": 2.0, "band": 0.5},
            "swarm": {
                "count": len(points),
                "start": {"kind": "points", "points": points},
                "radius": radius,
            },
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


def test_a_step_into_an_obstacle_stops_at_it() -> None:
    w = world([[7.0, 5.0], [7.0, 8.0]], dt=1.0)
    w.v[:] = [[6.0, 0.0], [6.0, 0.0]]  # robot 0 would jump from x=7 to x=13, over the box
    w.step(np.zeros((2, 2)))
    skin = CONTACT_SKIN_H * 1.0
    assert w.x[0].tolist() == [8.0 - skin, 5.0] and w.v[0].tolist() == [0.0, 0.0]
    assert w.x[1].tolist() == [13.0, 8.0]  # above the box: nothing in its way
    assert w.log.obstacle_penetrations == 0
    assert w.log.wall_contacts.tolist() == [1, 0]


def test_a_robot_slides_along_a_wall_and_its_contact_counts_once() -> None:
    w = world([[7.5, 5.0]], dt=1.0)
    w.v[:] = [[1.0, 0.2]]
    w.step(np.zeros((1, 2)))  # meets x = 8 at y = 5.1, slides the rest up: keeps vy
    np.testing.assert_allclose(w.x[0], [8.0, 5.2], atol=1e-5)
    assert w.v[0].tolist() == [0.0, 0.2]
    w.step(np.array([[0.5, 0.0]]))  # pressed on: slides up
    np.testing.assert_allclose(w.x[0], [8.0, 5.4], atol=1e-5)
    assert w.x[0, 0] < 8.0 and w.v[0, 0] == 0.0
    assert w.log.wall_contacts.tolist() == [1]
    w.v[:] = [[-1.0, 0.0]]
    w.step(np.zeros((1, 2)))  # off the wall
    w.v[:] = [[2.0, 0.0]]
    w.step(np.zeros((1, 2)))  # and on again: a second contact
    assert w.log.wall_contacts.tolist() == [2]
    assert w.log.obstacle_penetrations == 0


def test_the_domain_edge_is_a_wall() -> None:
    w = world([[19.5, 5.0], [1.0, 1.0]], dt=1.0)
    w.v[:] = [[1.0, 0.0], [0.0, 0.5]]
    w.step(np.zeros((2, 2)))
    assert w.x[0, 0] == 20.0 - CONTACT_SKIN_H and w.x[1].tolist() == [1.0, 1.5]
    w.step(np.array([[3.0, 0.0], [0.0, 0.0]]))
    assert w.x[0, 0] < 20.0
    assert w.log.domain_exits == 0 and w.log.obstacle_penetrations == 0


def test_robots_of_a_radius_touch_without_overlap() -> None:
    w = world([[2.0, 2.0], [4.0, 2.0], [2.0, 8.8]], dt=1.0, radius=0.5)
    w.v[:] = [[1.0, 0.0], [-0.6, 0.0], [0.0, 1.0]]
    w.step(np.zeros((3, 2)))
    # Head on: 3.0 and 3.4 would overlap; pushed apart to 2 r = 1 around their middle,
    # both with the mean normal velocity 0.2 m/s (perfectly inelastic).
    np.testing.assert_allclose(w.x[:2, 0], [2.7, 3.7])
    np.testing.assert_allclose(w.v[:2, 0], [0.2, 0.2])
    # Robot 2 would end at y = 9.8: held r = 0.5 off the wall at y = 10.
    np.testing.assert_allclose(w.x[2], [2.0, 9.5])
    assert w.v[2].tolist() == [0.0, 0.0]
    w.step(np.zeros((3, 2)))  # still touching: no new events
    assert w.log.robot_contacts.tolist() == [1, 1, 0]
    assert w.log.wall_contacts.tolist() == [0, 0, 1]
    assert np.hypot(*(w.x[1] - w.x[0])) >= 1.0 - 1e-12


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


def test_random_walks_never_enter_a_wall() -> None:
    """Random walks with steps from 1 mm to 3 m near the walls and the obstacle: every
    robot stays in the free space, at least its reach from every edge, nothing counts
    as an entry or exit, and the walls were met."""
    rng = np.random.default_rng(6)
    start = rng.uniform([0.5, 0.5], [7.5, 9.5], (200, 2))
    w = world(start.tolist(), dt=1.0)
    outer, obstacle = Polygon(np.array(OUTER, float)), Polygon(np.array(OBSTACLE, float))
    for _ in range(300):
        w.v = rng.standard_normal(w.x.shape) * 10.0 ** rng.uniform(-3, 0.5, (len(w.x), 1))
        w.step(np.zeros_like(w.x))
        assert outer.contains(w.x).all() and not obstacle.contains(w.x).any()
        gap = np.minimum(outer.distance(w.x), obstacle.distance(w.x))
        assert gap.min() >= w.reach * (1 - 1e-6)
    assert w.log.wall_contacts.sum() > 100  # the walks really met the walls
    assert (w.log.obstacle_penetrations, w.log.domain_exits) == (0, 0)
    assert 0.0 <= w.log.min_wall_clearance < 1e-5


def test_a_radius_changes_nothing_where_nothing_touches() -> None:
    rng = np.random.default_rng(3)
    start = (rng.uniform([1, 1], [7, 9], (30, 2)) // 1.0 + 0.5).tolist()  # 1 m apart at least
    start = [p for i, p in enumerate(start) if p not in start[:i]]
    a, b = world(start, dt=0.05), world(start, dt=0.05, radius=0.2)
    for _ in range(20):
        u = rng.normal(size=(len(start), 2)) * 0.1
        a.step(u)
        b.step(u)
    assert a.x.tobytes() == b.x.tobytes() and a.v.tobytes() == b.v.tobytes()
    assert b.log.robot_contacts.sum() == 0
