"""Heterogeneous swarms: `[[controller.groups]]` gives some robots another controller or
other parameters (docs/scenarios.md). Which robots a group takes is a keyed draw; a
group's robots run what it says in every engine, with the same bits in process and in
lock-step; who ran what is in the record."""

from __future__ import annotations

import numpy as np
import pytest

import fluidswarm as fs
from fluidswarm.common import groups
from fluidswarm.orchestrator import loading

FROZEN = {"name": "frozen", "count": 5, "params": {"epsilon": 0.0}}
"""Five consensus robots that never move their value (epsilon 0): stubborn by gain."""


def consensus(*group: dict, duration: float = 2.0) -> dict:
    return {
        "controller.groups": list(group),
        "time.duration": duration,
        "controller.params": {"epsilon": 0.1},
    }


def test_a_count_picks_the_same_robots_for_a_seed_and_keeps_them_as_it_grows() -> None:
    def picked(count: int, seed: int = 1) -> set[int]:
        scn = fs.load_scenario("consensus_grid", consensus(FROZEN | {"count": count}), seed=seed)
        return set(groups.members(scn)[0])

    assert picked(5) == picked(5) and len(picked(5)) == 5
    assert picked(5) <= picked(10) <= picked(20)
    assert picked(5) != picked(5, seed=2)
    scn = fs.load_scenario("consensus_grid", consensus({"slots": [0, 80]}, FROZEN))
    first, second = groups.members(scn)
    assert first == (0, 80) and not set(first) & set(second)
    owner = groups.group_of(scn)
    assert owner[0] == owner[80] == 0 and owner.count(1) == 5
    assert owner.count(groups.BASE) == 81 - 7


def test_a_group_runs_its_own_parameters_and_the_record_says_who() -> None:
    result = fs.run("consensus_grid", set=consensus(FROZEN, duration=5.0), figures=False)
    scn = result.scenario
    (frozen,) = groups.members(scn)
    values = result.telemetry["value"]  # (frames, robots)
    others = [s for s in range(81) if s not in frozen]
    np.testing.assert_array_equal(values[-1, list(frozen)], values[0, list(frozen)])
    assert values[-1, others].std() < 0.5 * values[0, others].std()  # the rest agree
    assert result.metrics["groups"] == [
        {"name": "frozen", "controller": "the run's", "slots": list(frozen)}
    ]
    kinds = loading.slot_controllers(scn)
    assert {kinds[s][1]["epsilon"] for s in frozen} == {0.0}
    assert {kinds[s][1]["epsilon"] for s in others} == {0.1}


class Still(fs.Controller):
    """Beacons a constant and holds still, in consensus's layout."""

    beacon = telemetry = ("value",)

    def step(self, obs: fs.Observation) -> fs.Action:
        return fs.Action((0.0, 0.0), (7.0,), (7.0,))


def test_a_group_of_another_controller_with_the_same_layout_runs_it() -> None:
    result = fs.run(
        "consensus_grid",
        set=consensus({"slots": [40], "use": f"{__name__}:Still"}, duration=3.0),
        figures=False,
    )
    values = result.telemetry["value"]
    assert (values[:, 40] == 7.0).all()
    assert abs(np.delete(values[-1], 40).mean() - values[0].mean()) > 0.01  # pulled by 7


@pytest.mark.processes
def test_groups_keep_the_in_process_bits_in_lock_step() -> None:
    change = consensus({"slots": [3, 4]}, FROZEN) | {"network.loss": 0.2}
    a = fs.run("consensus_grid", set=change, figures=False)
    b = fs.run("consensus_grid", set=change, engine="processes", figures=False)
    assert a.x.tobytes() == b.x.tobytes()
    assert a.telemetry["value"].tobytes() == b.telemetry["value"].tobytes()
    assert a.metrics["groups"] == b.metrics["groups"]


@pytest.mark.processes
def test_adversaries_keep_the_in_process_bits_in_lock_step() -> None:
    change = {
        "controller.use": "resilient_consensus",
        "controller.params": {"epsilon": 0.1, "F": 1},
        "controller.groups": [
            {"count": 3, "use": "stubborn", "params": {"value": 4.0}},
            {"slots": [40], "use": "noise", "params": {"low": -2.0, "high": 2.0}},
            {"slots": [41], "use": "spoof", "params": {"offset": 0.3}},
        ],
        "time.duration": 2.0,
    }
    a = fs.run("consensus_grid", set=change, figures=False)
    b = fs.run("consensus_grid", set=change, engine="processes", figures=False)
    assert a.telemetry["value"].tobytes() == b.telemetry["value"].tobytes()
    assert a.metrics["groups"] == b.metrics["groups"] and len(a.metrics["groups"]) == 3
    noise = a.telemetry["value"][1:, 40]
    assert len(set(noise.tolist())) == len(noise)  # a fresh keyed draw at every step


def test_a_group_s_count_is_a_key_to_set_and_sweep_down_to_none() -> None:
    from fluidswarm.common.errors import ScenarioError
    from fluidswarm.orchestrator.lab.sweep_grid import parse_axis

    scn = fs.load_scenario("consensus_liars", {"controller.groups[0].count": 0})
    assert groups.members(scn) == [()]
    scn = fs.load_scenario("consensus_liars", {"controller.groups[0].count": 4})
    assert len(groups.members(scn)[0]) == 4
    axis = parse_axis("controller.groups[0].count=0,1,2,3")
    assert axis.values == (0, 1, 2, 3)
    with pytest.raises(ScenarioError, match=r"controller.groups\[3\] does not exist"):
        fs.load_scenario("consensus_liars", {"controller.groups[3].count": 1})


def test_adversaries_are_a_state_of_their_own_in_the_record_and_the_view(tmp_path) -> None:
    from fluidswarm.orchestrator.lab import states
    from fluidswarm.orchestrator.view.frame import Frame, decode_frame, encode_frame

    change = {
        "controller.groups": [
            {"count": 2, "use": "stubborn"},
            {"slots": [7], "params": {"epsilon": 0.0}},  # the run's own: not an adversary
        ],
        "time.duration": 1.0,
    }
    result = fs.run("consensus_grid", set=change, out=tmp_path / "rec", figures=True)
    scn = result.scenario
    liars, _ = groups.members(scn)
    assert [g.adversary for g in scn.controller.groups] == [True, False]
    found = states.robot_states(scn, result.ledger, result.tick, result.x)
    assert set(np.flatnonzero(found[-1] == states.ADVERSARY).tolist()) == set(liars)
    assert found[-1, 7] != states.ADVERSARY
    assert states.state_names(scn)[states.ADVERSARY] == "adversary"
    assert (tmp_path / "rec" / "snapshots.png").stat().st_size > 0
    frame = Frame(0, 0.0, result.x[-1].astype(np.float32), found[-1].astype(np.uint8),
                  np.zeros((0, 2), np.float32))  # fmt: skip
    assert (decode_frame(encode_frame(frame)).state == found[-1]).all()


def test_the_ledger_says_who_lied_and_when() -> None:
    change = {"controller.groups": [{"count": 2, "use": "stubborn"}], "time.duration": 0.5}
    result = fs.run("consensus_grid", set=change, figures=False)
    (liars,) = result.ledger["adversaries"]
    assert liars["slots"] == list(groups.members(result.scenario)[0])
    assert (liars["from_tick"], liars["to_tick"]) == (0, result.scenario.ticks)
    assert fs.run("consensus_grid", set={"time.duration": 0.5}).ledger["adversaries"] == []


@pytest.mark.processes
def test_flocking_spoofers_keep_the_in_process_bits_in_lock_step() -> None:
    """A spoof robot runs the run's own controller (told it in its assignment's
    `honest`) in its process: the same bits as in process."""
    change = {
        "controller.groups": [{"slots": [3, 9], "use": "spoof", "params": {"dx": 2.0}}],
        "time.duration": 3.0,
    }
    a = fs.run("flocking_obstacles", set=change, figures=False)
    b = fs.run("flocking_obstacles", set=change, engine="processes", figures=False)
    assert a.x.tobytes() == b.x.tobytes()
    honest = fs.run("flocking_obstacles", set={"time.duration": 3.0}, figures=False)
    assert a.x.tobytes() != honest.x.tobytes()  # the lie reaches the others
