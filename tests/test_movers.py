"""Moving obstacles (common/movers.py, docs/scenarios.md `[[domain.movers]]`):
the path in time, a mover that pushes a robot standing in its way (no overlap, the
robot takes its normal velocity, one contact), the sensed points that move with it;
the refusals, by key and value, of a path that leaves the domain, a robot that starts
inside a mover, and a robot radius that does not fit the start."""

from __future__ import annotations

import numpy as np
import pytest
from test_physics import OBSTACLE, OUTER

from fluidswarm import scenarios
from fluidswarm.common.errors import ScenarioError
from fluidswarm.common.movers import MoverPath
from fluidswarm.common.scenario import Mover, load_scenario, scenario_from_dict
from fluidswarm.orchestrator.sim.physics import Polygon, World
from fluidswarm.orchestrator.sim.sensing import BodySensor

BOX = [[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]]


def test_a_mover_waits_goes_and_stops_or_loops() -> None:
    path = MoverPath(Mover(polygon=BOX, waypoints=[[2, 2], [6, 2], [6, 5]], speed=2.0, start=1.0))
    assert path.offset(0.0).tolist() == [2.0, 2.0] == path.offset(1.0).tolist()
    assert path.offset(2.0).tolist() == [4.0, 2.0]
    assert path.offset(3.5).tolist() == [6.0, 3.0]
    assert path.offset(100.0).tolist() == [6.0, 5.0] and path.departure() == 4.5
    loop = MoverPath(Mover(polygon=BOX, waypoints=[[2, 2], [6, 2], [6, 5]], speed=2.0, loop=True))
    assert loop.offset(6.0).tolist() == [2.0, 2.0]  # 4 + 3 + 5 m round: back at the start
    np.testing.assert_allclose(loop.offset(7.0), [4.0, 2.0])
    assert loop.departure() == np.inf
    assert path.vertices(2.0).tolist()[0] == [3.5, 1.5]


def world(points: list[list[float]], mover: dict, dt: float = 0.1) -> World:
    scn = scenario_from_dict(
        {
            "name": "t",
            "domain": {"outer": OUTER, "obstacles": [OBSTACLE], "movers": [mover]},
            "pattern": {"kind": "circle", "center": [16, 5], "radius": 2.0, "band": 0.5},
            "swarm": {"count": len(points), "start": {"kind": "points", "points": points}},
            "time": {"dt": dt},
        }
    )
    return World(scn, np.array(points, dtype=float))


def test_a_mover_pushes_a_robot_in_its_way_without_overlap() -> None:
    mover = {"polygon": BOX, "waypoints": [[2.0, 8.0], [2.0, 1.0]], "speed": 1.0}
    w = world([[2.0, 5.0], [5.0, 5.0]], mover)
    path = MoverPath(Mover(**mover))
    for k in range(40):  # 4 s: the box comes down 4 m, onto robot 0 from 7.5 - 5 = 2.5 s on
        w.step(np.zeros((2, 2)))
        box = Polygon(path.vertices((k + 1) * 0.1))
        assert not box.contains(w.x).any()
    bottom = path.offset(4.0)[1] - 0.5
    assert w.x[0, 1] < bottom and bottom - w.x[0, 1] < 1e-5  # carried on its lower face
    np.testing.assert_allclose(w.v[0], [0.0, -1.0])  # with the mover's velocity
    assert w.x[1].tolist() == [5.0, 5.0]
    assert w.log.mover_contacts.tolist() == [1, 0]
    assert w.log.obstacle_penetrations == 0 and w.log.domain_exits == 0


def test_the_mover_is_sensed_where_it_is() -> None:
    scn = load_scenario(
        scenarios.path("fig3_circle_obstacle"),
        {
            "sensing.range": 1.0,
            "domain.movers": [{"polygon": BOX, "waypoints": [[30, 30], [30, 10]], "speed": 1.0}],
        },
    )
    sensor = BodySensor(scn)
    x = np.array([[30.0, 28.0], [10.0, 10.0]])
    assert sensor.sense(0, x).robot(0) == ()  # the box is 1.5 m above
    near = sensor.sense(100, x).robot(0)  # 1 s later its lower face is at 28.5
    assert near and near[0] == (30.0, 28.5) and all(b[1] == 28.5 for b in near)


@pytest.mark.parametrize(
    "mover, match",
    [
        (
            {"polygon": BOX, "waypoints": [[30, 30], [30, 0.2]], "speed": 0.5},
            r"domain.movers\[0\].waypoints: the mover leaves the domain between waypoints "
            r"0 \(30, 30\) and 1 \(30, 0.2\)",
        ),
        (
            {"polygon": BOX, "waypoints": [[3.56, 20], [30, 10]], "speed": 0.5},
            r"swarm.start: robot 38 at \(3.56, 20\) starts inside domain.movers\[0\]",
        ),
        (
            {"polygon": BOX, "waypoints": [[30, 30], [30, 10]], "speed": -1.0},
            r"domain.movers\[0\].speed must be greater than 0, got -1.0",
        ),
    ],
)
def test_bad_movers_are_refused_by_key_and_value(mover: dict, match: str) -> None:
    with pytest.raises(ScenarioError, match=match):
        load_scenario(scenarios.path("fig3_circle_obstacle"), {"domain.movers": [mover]})


@pytest.mark.parametrize(
    "change, match",
    [
        ({"swarm.radius": 0.7}, r"swarm.radius \(0.7 m\) is larger than half the start spacing"),
        (
            {
                "swarm.radius": 0.3,
                "swarm.count": 2,
                "swarm.start": {"kind": "points", "points": [[5, 5], [5.5, 5]]},
            },
            r"swarm.radius: robots 0 and 1 overlap at the start \(0.5 m apart, 2 x "
            r"swarm.radius = 0.6 m\)",
        ),
        (
            {
                "swarm.radius": 0.3,
                "swarm.count": 2,
                "swarm.start": {"kind": "points", "points": [[0.2, 5], [5.5, 5]]},
            },
            r"swarm.radius: robot 0 at \(0.2, 5\) starts 0.2 m from a wall, closer than "
            r"swarm.radius \(0.3 m\)",
        ),
        ({"swarm.radius": -1.0}, r"swarm.radius must be greater than or equal to 0, got -1.0"),
    ],
)
def test_a_radius_that_does_not_fit_is_refused_by_key_and_value(change: dict, match: str) -> None:
    with pytest.raises(ScenarioError, match=match):
        load_scenario(scenarios.path("fig3_circle_obstacle"), change)
