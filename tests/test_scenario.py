"""Scenario files: every shipped one loads, defaults resolve, and every validation rule
gives an error that names the key and the problem."""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path

import numpy as np
import pytest

from fluidswarm.agent.radio import Radio, RadioModel
from fluidswarm.common import geometry
from fluidswarm.common.scenario import (
    Network,
    ScenarioError,
    load_scenario,
    parse_override,
    scenario_from_dict,
)

SCENARIOS = sorted(Path(__file__).resolve().parent.parent.joinpath("scenarios").glob("*.toml"))

BASE = {
    "name": "t",
    "seed": 3,
    "domain": {
        "outer": [[0, 0], [40, 0], [40, 40], [0, 40]],
        "obstacles": [[[15.5, 16], [18.5, 16], [18.5, 24], [15.5, 24]]],
    },
    "pattern": {"kind": "circle", "center": [30, 20], "radius": 6.5, "band": 1.0},
    "swarm": {
        "count": 81,
        "start": {"kind": "grid", "origin": [2, 16], "rows": 9, "cols": 9, "spacing": 1.0},
    },
}


def with_change(path: str, value, base=BASE) -> dict:
    data = copy.deepcopy(base)
    node = data
    keys = path.split(".")
    for k in keys[:-1]:
        node = node[int(k)] if isinstance(node, list) else node.setdefault(k, {})
    node[keys[-1]] = value
    return data


def error_of(data: dict) -> str:
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(data, "test.toml")
    return str(info.value)


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.stem)
def test_shipped_scenarios_load(path: Path) -> None:
    scn = load_scenario(path)
    assert scn.name == path.stem
    assert len(geometry.start_positions(scn)) == scn.swarm.count


def test_defaults_are_resolved_from_equations_md() -> None:
    scn = scenario_from_dict(BASE)
    assert scn.sph.mass == pytest.approx(scn.sph.rho0 * scn.sph.h**2)
    assert scn.sph.eta == pytest.approx(0.1 * scn.sph.h)
    assert scn.control.comm_range == pytest.approx(2 * scn.sph.h)
    v_max = scn.control.c1 / scn.control.c2
    assert scn.sound_speed0 == pytest.approx(10 * v_max)
    assert (scn.sph.density, scn.sph.sound_speed, scn.sph.clip_negative_pressure) == (
        "summation",
        "per_robot",
        False,
    )


def test_resolved_toml_round_trips() -> None:
    scn = scenario_from_dict(BASE)
    again = scenario_from_dict(tomllib.loads(scn.to_toml()))
    assert again == scn
    assert "mass" in tomllib.loads(scn.to_toml())["sph"]


def test_override_sets_nested_key_and_is_validated(tmp_path: Path) -> None:
    src = Path(SCENARIOS[0])
    key, value = parse_override("network.loss=0.25")
    assert (key, value) == ("network.loss", 0.25)
    scn = load_scenario(src, {key: value})
    assert scn.network.loss == 0.25
    with pytest.raises(ScenarioError, match=r"network\.loss"):
        load_scenario(src, {"network.loss": 1.5})


def test_unknown_key() -> None:
    msg = error_of(with_change("sph.hh", 1.0))
    assert "sph.hh" in msg and "unknown key" in msg


def test_unknown_top_level_table() -> None:
    msg = error_of(with_change("physics", {"x": 1}))
    assert "physics" in msg and "unknown key" in msg


def test_wrong_type() -> None:
    msg = error_of(with_change("sph.h", "one"))
    assert "sph.h" in msg and "number" in msg


def test_wrong_range() -> None:
    msg = error_of(with_change("sph.h", -1.0))
    assert "sph.h" in msg and "greater than 0" in msg
    msg = error_of(with_change("network.loss", 2.0))
    assert "network.loss" in msg and "less than or equal to 1" in msg


def test_missing_required_key() -> None:
    data = copy.deepcopy(BASE)
    del data["pattern"]["radius"]
    msg = error_of(data)
    assert "pattern.radius" in msg and "missing" in msg


def test_bad_enum_names_choices() -> None:
    msg = error_of(with_change("sph.density", "magic"))
    assert "sph.density" in msg and "summation" in msg


def test_self_intersecting_outer_polygon() -> None:
    msg = error_of(with_change("domain.outer", [[0, 0], [40, 40], [40, 0], [0, 40]]))
    assert "domain.outer" in msg and "self-intersecting" in msg


def test_self_intersecting_obstacle() -> None:
    bowtie = [[15, 16], [18, 24], [18, 16], [15, 24]]
    msg = error_of(with_change("domain.obstacles", [bowtie]))
    assert "domain.obstacles[0]" in msg and "self-intersecting" in msg


def test_obstacle_outside_domain() -> None:
    msg = error_of(with_change("domain.obstacles", [[[38, 16], [45, 16], [45, 24], [38, 24]]]))
    assert "domain.obstacles[0]" in msg and "outside the domain" in msg


def test_band_crossing_obstacle() -> None:
    msg = error_of(with_change("domain.obstacles", [[[22, 18], [24, 18], [24, 22], [22, 22]]]))
    assert "pattern.band" in msg and "crosses" in msg and "obstacles[0]" in msg


def test_band_leaving_domain() -> None:
    msg = error_of(with_change("pattern.radius", 15.0))
    assert "pattern.band" in msg and "leaves the domain" in msg


def test_band_filling_interior() -> None:
    data = with_change("pattern.band", 3.0, with_change("pattern.radius", 2.5))
    msg = error_of(data)
    assert "pattern.band" in msg and "interior" in msg


def test_robot_starting_inside_obstacle() -> None:
    msg = error_of(with_change("swarm.start.origin", [12, 16]))
    assert "swarm.start" in msg and "inside an obstacle" in msg


def test_robot_starting_outside_domain() -> None:
    msg = error_of(with_change("swarm.start.origin", [-3, 16]))
    assert "swarm.start" in msg and "outside the domain" in msg


def test_more_robots_than_start_slots() -> None:
    msg = error_of(with_change("swarm.count", 82))
    assert "swarm.count" in msg and "82" in msg and "81 start slots" in msg


def test_star_radii_order() -> None:
    data = with_change(
        "pattern",
        {"kind": "star", "center": [30, 20], "outer_radius": 4, "inner_radius": 5, "band": 0.5},
    )
    assert "inner_radius" in error_of(data)


def test_interior_max_must_be_inside_pattern() -> None:
    msg = error_of(with_change("pattern.interior_max", [10.0, 10.0]))
    assert "pattern.interior_max" in msg


def test_comm_range_shorter_than_kernel_support() -> None:
    msg = error_of(with_change("control.comm_range", 1.5))
    assert "control.comm_range" in msg and "2 h" in msg


def test_random_start_is_seeded_and_avoids_obstacles() -> None:
    start = {"kind": "random", "region": [[10, 10], [22, 30]]}
    a = scenario_from_dict(with_change("swarm.start", start))
    b = scenario_from_dict(with_change("swarm.start", start))
    c = scenario_from_dict(with_change("seed", 4, with_change("swarm.start", start)))
    pa, pb, pc = (geometry.start_positions(s) for s in (a, b, c))
    assert np.array_equal(pa, pb)
    assert not np.array_equal(pa, pc)
    inside = (pa[:, 0] > 15.5) & (pa[:, 0] < 18.5) & (pa[:, 1] > 16) & (pa[:, 1] < 24)
    assert not inside.any()
    assert pa[:, 0].min() >= 10 and pa[:, 0].max() <= 22


def test_safety_margin_grows_obstacles() -> None:
    scn = scenario_from_dict(with_change("domain.safety_margin", 0.5))
    grown = geometry.grown_obstacles(scn)
    assert grown.area == pytest.approx(4 * 9)  # 3 x 8 grown by 0.5 with mitred corners
    assert geometry.free_space(scn).area == pytest.approx(39 * 39 - 36)


def test_band_capacity_of_shipped_scenarios() -> None:
    # docs/scenarios.md, "Band capacity": the band holds the swarm at 2 band L between
    # 0.6 and 0.85 N d0^2, d0 = sqrt(m / rho0) the rest spacing the robots start at.
    for path in SCENARIOS:
        scn = load_scenario(path)
        if path.stem.startswith("fig2"):
            continue
        d0_sq = scn.sph.mass / scn.sph.rho0
        if scn.swarm.start.kind == "grid":
            assert scn.swarm.start.spacing**2 == pytest.approx(d0_sq, rel=0.01), path.stem
        cap = 2 * scn.pattern.band * geometry.curve_length(scn) / (scn.swarm.count * d0_sq)
        assert 0.6 <= cap <= 0.85, (path.stem, cap)


@pytest.mark.parametrize(("latency", "jitter", "deaf"), [(4, 0, False), (5, 0, True), (6, 1, True)])
def test_a_latency_the_beacon_age_cannot_hold_is_warned_and_really_deafens(
    latency: int, jitter: int, deaf: bool
) -> None:
    """The warning says what the radio does: at latency - jitter >= max_beacon_age (5) a
    robot never holds a beacon."""
    net = Network(latency=latency, jitter=jitter)
    assert bool(net.warnings()) == deaf
    if deaf:
        assert "hear nothing" in net.warnings()[0]
    scn = scenario_from_dict(
        copy.deepcopy(BASE) | {"network": {"latency": latency, "jitter": jitter}}
    )
    radio = Radio(RadioModel.from_scenario(scn), np.array([0]), 2)
    held = 0
    for k in range(40):
        radio.hear(k, np.array([0]), np.array([1]), np.ones((1, 6)))
        held += int(radio.inbox(k + 1).valid.sum())
    assert (held == 0) == deaf


def test_latency_plus_jitter_at_the_beacon_age_is_warned() -> None:
    assert "later beacons" in Network(latency=3, jitter=2).warnings()[0]
    assert Network(latency=3, jitter=1).warnings() == []
