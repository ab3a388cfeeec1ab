"""What the world lets a robot sense (orchestrator.sim.sensing, docs/model.md "(13)"):
the bodies within range of its true position, nearest first, itself never, the dead
too, the walls as points every boundary_spacing h; their noise is keyed; a negative
range is refused by name; with sensing on, survivors keep away from the dead."""

from __future__ import annotations

import numpy as np
from test_scenario import error_of, with_change

from fluidswarm import scenarios
from fluidswarm.common.scenario import load_scenario
from fluidswarm.orchestrator.sim.inproc import inproc_engine
from fluidswarm.orchestrator.sim.sensing import BodySensor, boundary_points

FIG3 = scenarios.path("fig3_circle_obstacle")


def fig3(**sensing: float):
    return load_scenario(FIG3, {f"sensing.{k}": v for k, v in sensing.items()})


def test_walls_are_points_along_every_edge() -> None:
    scn = fig3(range=1.5, boundary_spacing=0.5)
    pts = boundary_points(scn)
    # Outer 4 x 40 m and the obstacle's 2 x 3 + 2 x 8 m, at 0.5 m: 320 + 44 points.
    assert pts.shape == (320 + 44, 2)
    assert {tuple(p) for p in scn.domain.outer} <= {tuple(p) for p in pts.tolist()}
    gaps = np.hypot(*np.diff(pts[:80], axis=0).T)
    assert np.allclose(gaps, 0.5)


def test_a_robot_senses_what_is_within_range_nearest_first() -> None:
    sensor = BodySensor(fig3(range=1.5))
    x = np.array([[10.0, 10.0], [10.5, 10.0], [11.0, 10.0], [12.6, 10.0], [0.7, 20.0]])
    bodies = sensor.sense(0, x)
    assert bodies.robot(0) == ((10.5, 10.0), (11.0, 10.0))  # not itself, not 12.6 (> 1.5)
    assert bodies.robot(3) == ()
    # A robot 0.7 m from the west wall senses its points, the nearest (0.7, 0) first.
    near_wall = bodies.robot(4)
    assert near_wall[0] == (0.0, 20.0) and all(b[0] == 0.0 for b in near_wall)
    assert len(near_wall) == 5  # y = 19, 19.5, 20, 20.5, 21: within 1.5 m
    d = [np.hypot(bx - 0.7, by - 20.0) for bx, by in near_wall]
    assert d == sorted(d)


def test_body_noise_is_keyed_by_tick_robot_and_rank() -> None:
    sensor = BodySensor(fig3(range=1.5, position_noise=0.05))
    x = np.array([[10.0, 10.0], [10.5, 10.0], [20.0, 20.0], [20.5, 20.0]])
    a, b = sensor.sense(3, x), sensor.sense(3, x)
    assert np.array_equal(a.xy, b.xy)
    assert not np.array_equal(a.xy, sensor.sense(4, x).xy)
    # The first pair alone senses what it sensed with the second pair beside it.
    alone = sensor.sense(3, x[:2])
    assert alone.robot(0) == a.robot(0) and alone.robot(1) == a.robot(1)
    assert a.robot(0)[0] != (10.5, 10.0)


def test_a_negative_range_is_refused_by_name() -> None:
    msg = error_of(with_change("sensing.range", -1.0))
    assert msg == "test.toml: sensing.range must be greater than or equal to 0, got -1.0"


def test_survivors_keep_away_from_the_dead_when_they_sense_them(shipped_field) -> None:
    """20 robots of fig3 drive into the 4 killed at tick 0 without sensing, not with it."""
    base = {"swarm.count": 20, "swarm.start.rows": 5, "swarm.start.cols": 4}
    base |= {"time.duration": 5, "faults": [{"kind": "kill", "at": 0.0, "robots": [4, 9, 14, 19]}]}
    field = shipped_field("fig3_circle_obstacle")
    nearest = {}
    for r in (0.0, 1.5):
        scn = load_scenario(FIG3, base | {"sensing.range": r})
        nearest[r] = inproc_engine(scn, field).run().events["min_dead_distance"]
    assert nearest[0.0] < 0.5 <= nearest[1.5]
