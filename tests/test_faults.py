"""The fault schedule (common/faults.py) and what the in-process engine does with it: kill,
restart, freeze, field outage, channel changes by region, partitions; and the scenario
validation of [[faults]]."""

from __future__ import annotations

import numpy as np
import pytest
from standins import SQUARE_16, Toward, metrics_of

from fluidswarm.common import channel
from fluidswarm.common.faults import (
    ChannelState,
    Schedule,
    Zone,
    crosses,
    link_values,
    pick,
    tick_at,
)
from fluidswarm.common.scenario import ScenarioError, scenario_from_dict
from fluidswarm.orchestrator.sim.engine import Engine
from fluidswarm.orchestrator.sim.frames import Frames
from fluidswarm.orchestrator.sim.inproc import inproc_engine

BASE = {**SQUARE_16, "time": {"dt": 0.01, "duration": 1.0}}


def scenario(faults: list[dict], **changes: object):
    return scenario_from_dict({**BASE, **changes, "faults": faults})


def run(scn) -> tuple[dict, Engine, dict]:
    eng = inproc_engine(scn, Toward((20.0, 15.0)))
    frames = Frames(1)
    summary = eng.run(sink=frames)
    return frames.arrays(scn.time.dt), eng, summary.ledger


def test_times_become_ticks_and_fractions_pick_the_same_robots() -> None:
    assert tick_at(0.5, 0.01) == 50  # 0.5 / 0.01 = 49.999... in floats
    assert tick_at(0.505, 0.01) == 51
    picked = pick(7, 0, 100, 0.1)
    assert len(picked) == 10 and picked == sorted(set(picked))
    assert pick(7, 0, 100, 0.1) == picked
    assert pick(8, 0, 100, 0.1) != picked  # another seed, other robots
    assert pick(7, 1, 100, 0.1) != picked  # another fault, other robots


def test_partition_test_is_a_segment_crossing() -> None:
    wall = ((0.0, 0.0), (0.0, 10.0))
    a = np.array([[-1.0, 5.0], [-1.0, 5.0], [-1.0, 11.0], [1.0, 5.0]])
    b = np.array([[1.0, 5.0], [-2.0, 5.0], [1.0, 11.0], [2.0, 1.0]])
    assert crosses(a, b, wall).tolist() == [True, False, False, False]
    # The same links one at a time give the same answers (elementwise), in numpy and in
    # plain floats (common.channel, what a robot process runs).
    assert [bool(crosses(a[i : i + 1], b[i : i + 1], wall)[0]) for i in range(4)] == [
        True,
        False,
        False,
        False,
    ]
    assert [channel.crosses(tuple(a[i]), tuple(b[i]), wall) for i in range(4)] == [
        True,
        False,
        False,
        False,
    ]
    rng = np.random.default_rng(4)
    pa, pb = (
        rng.integers(-3, 4, size=(500, 2)).astype(float),
        rng.integers(-3, 4, size=(500, 2)).astype(float),
    )
    seg = ((0.0, -2.0), (0.0, 2.0))  # integer points: many touching and collinear cases
    assert crosses(pa, pb, seg).tolist() == [
        channel.crosses(tuple(p), tuple(q), seg) for p, q in zip(pa, pb, strict=True)
    ]


def test_channel_state_of_a_tick_has_the_active_zones_and_cuts() -> None:
    scn = scenario(
        [
            {"kind": "channel", "at": 0.2, "duration": 0.3, "loss": 0.5},
            {"kind": "channel", "at": 0.4, "loss": 1.0, "region": [[0, 0], [5, 30]]},
            {"kind": "partition", "at": 0.6, "duration": 0.1, "line": [[10, 0], [10, 30]]},
        ],
        network={"loss": 0.1},
    )
    sched = Schedule.from_scenario(scn)
    assert sched.channel_at(0) == ChannelState(0.1, 0, 0)
    assert sched.channel_at(20).zones == (Zone(None, 0.5, None, None),)
    assert len(sched.channel_at(45).zones) == 2
    assert sched.channel_at(50).zones == (Zone(((0.0, 0.0), (5.0, 30.0)), 1.0, None, None),)
    assert sched.channel_at(65).cuts == (((10.0, 0.0), (10.0, 30.0)),)
    assert sched.channel_at(70).cuts == ()
    # Per link: a later zone wins where both apply; a cut separates the two sides.
    state = sched.channel_at(45)
    sx = np.array([[1.0, 1.0], [20.0, 1.0], [9.0, 1.0]])
    rx = np.array([[20.0, 1.0], [21.0, 1.0], [11.0, 1.0]])
    loss, latency, _, cut = link_values(sched.channel_at(65), sx, rx)
    assert loss.tolist() == [1.0, 0.1, 0.1] and latency.tolist() == [0, 0, 0]
    assert cut.tolist() == [True, False, True]
    assert link_values(state, sx, rx)[0].tolist() == [1.0, 0.5, 0.5]
    # One link at a time in plain floats (a robot process): the same values.
    for ch in (sched.channel_at(65), state):
        arrays = [a.tolist() for a in link_values(ch, sx, rx)]
        for i in range(3):
            one = ch.link(tuple(sx[i]), tuple(rx[i]))
            assert one == tuple(a[i] for a in arrays)


def test_a_killed_robot_stops_and_falls_silent() -> None:
    traj, _, ledger = run(scenario([{"kind": "kill", "at": 0.3, "robots": [5]}]))
    x = traj["x"]
    assert np.abs(x[30:, 5] - x[30, 5]).max() == 0.0  # it stays where it died
    assert np.abs(x[-1, 6] - x[30, 6]).max() > 0.05  # its neighbour goes on
    assert ledger["robots"]["sent"][5] == 30  # beacons of ticks 0..29 only
    assert ledger["faults"]["robots"]["alive_at_end"][5] is False
    assert ledger["faults"]["events"] == [{"tick": 30, "kind": "kill", "robots": [5]}]
    assert ledger["totals"]["to_inactive"] > 0  # neighbours kept sending to it


def test_a_frozen_robot_coasts_then_resumes() -> None:
    traj, _, ledger = run(scenario([{"kind": "freeze", "at": 0.2, "duration": 0.3, "robots": [0]}]))
    v = traj["v"]
    assert np.array_equal(v[21:51, 0], np.repeat(v[20:21, 0], 30, axis=0))  # zero acceleration
    assert not np.array_equal(v[52, 0], v[51, 0])  # it thinks again
    assert ledger["faults"]["robots"]["frozen_ticks"][0] == 30
    assert ledger["robots"]["sent"][0] == 100 - 30


def test_a_restarted_robot_comes_back_with_empty_state() -> None:
    faults = [
        {"kind": "kill", "at": 0.2, "robots": [3]},
        {"kind": "restart", "at": 0.5, "robots": [3]},
    ]
    traj, _, ledger = run(scenario(faults))
    x, rho = traj["x"], traj["telemetry"][..., 0]  # the sph controller's density
    assert np.abs(x[20:51, 3] - x[20, 3]).max() == 0.0  # dead from tick 20
    assert np.abs(x[-1, 3] - x[50, 3]).max() > 0.01  # moving again (it was at rest)
    # Its first tick back: nothing heard yet, so its density is its own kernel term.
    assert rho[50, 3] < rho[50, 2]
    assert ledger["faults"]["robots"]["restarts"][3] == 1
    assert ledger["faults"]["robots"]["alive_at_end"][3] is True


def test_during_a_field_outage_robots_keep_their_last_direction() -> None:
    class Counting(Toward):
        calls = 0

        def direction(self, xy: np.ndarray) -> np.ndarray:
            Counting.calls += 1
            return super().direction(xy)

    scn = scenario([{"kind": "field_outage", "at": 0.4, "duration": 0.2}])
    eng = inproc_engine(scn, Counting((20.0, 15.0)))
    eng.run()
    assert Counting.calls == 100 - 20
    assert eng.faults.field_failures.tolist() == [20] * 16


def test_channel_zone_and_partition_decide_what_is_heard() -> None:
    # Left half of the grid (x <= 5.5) loses everything for a while; later a wall at
    # x = 5.5 cuts every link across it.
    left = [[0, 0], [5.5, 30]]
    wall = [[5.5, 0], [5.5, 30]]
    faults = [
        {"kind": "channel", "at": 0.1, "duration": 0.2, "loss": 1.0, "region": left},
        {"kind": "partition", "at": 0.5, "duration": 0.2, "line": wall},
    ]
    scn = scenario(faults, time={"dt": 0.01, "duration": 0.8})
    eng = inproc_engine(scn, Toward((20.0, 15.0)))
    frames = Frames(1)
    heard_from: dict[int, np.ndarray] = {}

    for k in range(80):
        eng.step(frames)
        if k in (15, 60):
            eng.deliver()
            nbrs = eng.robots.radio.inbox(k + 1)
            # Beacon column 0 is the sender's x; fresh (age 1) beacons only.
            fresh = nbrs.valid & (nbrs.age == 1)
            heard_from[k] = np.where(fresh, nbrs.values[0], np.nan)
    x0 = frames.x[0][:, 0]
    left_robots = np.flatnonzero(x0 <= 5.5)
    right_robots = np.flatnonzero(x0 > 5.5)
    assert len(left_robots) and len(right_robots)
    # Tick 15: links with an end on the left are all lost; right-right links are not.
    at15 = heard_from[15]
    assert np.isnan(at15[:, left_robots]).all()
    assert (~np.isnan(at15[:, right_robots])).any()
    # Tick 60: nobody hears across the wall, but both sides hear their own.
    at60 = heard_from[60]
    side = frames.x[60][:, 0] > 5.5
    for r in range(16):
        senders_x = at60[:, r][~np.isnan(at60[:, r])]
        assert ((senders_x > 5.5) == side[r]).all()
    assert (~np.isnan(at60)).sum() > 0


@pytest.mark.parametrize(
    ("fault", "message"),
    [
        ({"kind": "kill", "at": 1.0}, "give exactly one of robots"),
        ({"kind": "kill", "at": 1.0, "robots": [1], "fraction": 0.5}, "give exactly one"),
        ({"kind": "kill", "at": 1.0, "robots": [16]}, "slot 16 does not exist"),
        ({"kind": "freeze", "at": 1.0, "robots": [1]}, r"required key faults\[0\]\.duration"),
        ({"kind": "channel", "at": 1.0}, "sets at least one of loss"),
        ({"kind": "channel", "at": 1.0, "loss": 1.5}, "less than or equal to 1"),
        ({"kind": "partition", "at": 1.0, "line": [[1, 1], [1, 1]]}, "two different end points"),
        ({"kind": "explode", "at": 1.0}, r"faults\[0\]\.kind must be one of kill, restart, freeze"),
        ({"kind": "kill", "at": -1.0, "robots": [1]}, "greater than or equal to 0"),
        ({"kind": "kill", "at": 1.0, "robots": [1], "when": 2}, r"unknown key faults\[0\]\.when"),
    ],
)
def test_bad_faults_are_refused_with_a_message(fault: dict, message: str) -> None:
    with pytest.raises(ScenarioError, match=message):
        scenario([fault])


def test_failure_shorthand_kills_a_fraction_at_a_time() -> None:
    scn = scenario([], failure={"fraction": 0.25, "at": 0.5})
    _, eng, ledger = run(scn)
    events = ledger["faults"]["events"]
    assert [e["tick"] for e in events] == [50] and len(events[0]["robots"]) == 4
    assert int(eng.alive.sum()) == 12
    again = run(scn)[2]["faults"]["events"]
    assert again == events  # the same robots every time


def test_localisation_noise_is_keyed_gaussian_and_reaches_the_controller() -> None:
    from fluidswarm.orchestrator.sim.sensing import sense

    scn = scenario([], sensing={"position_noise": 0.05, "velocity_noise": 0.02})
    x = np.zeros((20_000, 2))
    sx, sv = sense(scn.sensing, scn.seed, 7, x, x)
    assert abs(sx.std() - 0.05) < 0.002 and abs(sv.std() - 0.02) < 0.001
    assert abs(sx.mean()) < 0.002 and abs(np.corrcoef(sx[:, 0], sx[:, 1])[0, 1]) < 0.03
    assert np.array_equal(sense(scn.sensing, scn.seed, 7, x, x)[0], sx)  # keyed: repeatable
    assert not np.array_equal(sense(scn.sensing, scn.seed, 8, x, x)[0], sx)  # per tick
    # One robot's draw does not depend on how many robots are sensed at once.
    assert np.array_equal(sense(scn.sensing, scn.seed, 7, x[:3], x[:3])[0], sx[:3])
    noisy, _, _ = run(scn)
    clean, _, _ = run(scenario([]))
    assert not np.array_equal(noisy["x"][-1], clean["x"][-1])
    assert np.abs(noisy["x"][-1] - clean["x"][-1]).max() < 0.5  # a perturbation, not chaos


def test_pattern_metrics_count_the_survivors_only() -> None:
    scn = scenario([], failure={"fraction": 0.25, "at": 0.5})
    traj, _, ledger = run(scn)
    alive = ledger["faults"]["robots"]["alive_at_end"]
    m = metrics_of(scn, traj["t"], traj["x"], traj["v"], {"alive_at_end": alive})
    assert m["n_robots"] == 16 and m["n_alive"] == 12
    assert "alive_at_end" not in m
    everyone = metrics_of(scn, traj["t"], traj["x"], traj["v"])
    survivors = np.array(alive)
    assert m["max_curve_distance"] <= everyone["max_curve_distance"]
    assert m["final_mean_speed"] == pytest.approx(
        np.hypot(*traj["v"][-1][survivors].T).mean(), rel=1e-12
    )


def test_the_fault_kinds_are_the_models_variants_each_scheduling_itself() -> None:
    from fluidswarm.common.faults import FaultKind
    from fluidswarm.common.scenario import FAULT_TYPES, fault_kinds, kind_of

    kinds = ("kill", "restart", "freeze", "compromise", "field_outage", "channel", "partition")
    assert fault_kinds() == kinds
    assert fault_kinds(realtime=True) == ("kill", "compromise")
    assert [kind_of(f) for f in FAULT_TYPES] == list(kinds)
    assert all(callable(getattr(f, "schedule", None)) for f in FAULT_TYPES)
    scn = scenario([{"kind": "freeze", "at": 0.2, "duration": 0.3, "robots": [2, 1]}])
    assert all(isinstance(f, FaultKind) for f in scn.faults)
    assert Schedule.from_scenario(scn).freezes == [(20, 50, (2, 1))]


def _with_fault(fault: object):
    """The base scenario with one fault that the model does not know (made in a test)."""
    return scenario([]).model_copy(update={"faults": [fault]})


def test_a_new_fault_kind_is_refused_naming_it_not_run_as_a_restart() -> None:
    from typing import Literal

    from fluidswarm.common.faults import Placement
    from fluidswarm.common.scenario import KillFault

    class WobbleFault(KillFault):
        """A kind made here: it schedules a robot event no engine has an action for."""

        kind: Literal["wobble"]  # type: ignore[assignment]

        def schedule(self, place: Placement) -> None:
            place.event(self.at, "wobble", place.slots(self))

    scn = _with_fault(WobbleFault(kind="wobble", at=0.5, robots=[3]))
    assert [e.kind for e in Schedule.from_scenario(scn).events] == ["wobble"]
    with pytest.raises(ValueError, match=r"unknown robot event kind 'wobble'"):
        inproc_engine(scn, Toward((20.0, 15.0)))  # refused before the run

    # A run that meets it anyway (a schedule changed under the engine) stops at its tick,
    # naming it, having restarted nobody.
    eng = inproc_engine(scenario([]), Toward((20.0, 15.0)))
    eng.schedule = Schedule.from_scenario(scn)
    with pytest.raises(ValueError, match=r"unknown robot event kind 'wobble' \(tick 50"):
        eng.run()
    assert eng.tick == 50 and eng.faults.restarts.sum() == 0 and eng.alive.all()
    assert [e["kind"] for e in eng.faults.events] == []

    # Validation refuses it too (no kill, no restart: it does not know what it leaves).
    from fluidswarm.orchestrator.loading import _survivors

    with pytest.raises(ValueError, match="unknown robot event kind 'wobble'"):
        _survivors(scn)


def test_a_fault_kind_that_does_not_schedule_itself_is_refused_naming_it() -> None:
    from typing import Literal

    from pydantic import BaseModel

    class Hail(BaseModel):
        kind: Literal["hail"] = "hail"
        at: float = 0.5

    with pytest.raises(ValueError, match=r"faults\[0\]: unknown fault kind 'hail'"):
        Schedule.from_scenario(_with_fault(Hail()))
    with pytest.raises(ValueError, match="unknown fault kind 'hail'"):
        inproc_engine(_with_fault(Hail()), Toward((20.0, 15.0)))


def test_a_compromise_of_dead_robots_brings_none_back_for_validation() -> None:
    from fluidswarm.orchestrator.loading import _survivors

    everyone = list(range(16))
    kill = {"kind": "kill", "at": 0.2, "robots": everyone}
    switch = {"kind": "compromise", "at": 0.5, "robots": [3], "use": "sph"}
    (problem,) = _survivors(scenario([kill, switch]))
    assert "every robot is dead at the end" in problem.text
    assert _survivors(scenario([kill, {"kind": "restart", "at": 0.5, "robots": [3]}])) == []
