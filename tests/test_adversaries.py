"""Robots that lie, at small size: a stubborn robot drags plain average consensus to its
value; W-MSR (resilient_consensus) with F = 1 keeps the honest robots inside their
initial range and in agreement on a (2F+1)-robust graph (a complete one), and does not
make two clusters joined by a thin bridge agree; the adversaries beacon in the run's
layout (docs/controllers.md, "Robots that lie")."""

from __future__ import annotations

import numpy as np
import pytest
from standins import SMALL_FLOCK

import fluidswarm as fs
from fluidswarm.agent.controllers.resilient_consensus import trimmed

COMPLETE_16 = {
    "name": "complete16",
    "seed": 4,
    "controller": {"use": "consensus", "params": {"epsilon": 0.05}},
    "domain": {"outer": [[0, 0], [10, 0], [10, 10], [0, 10]]},
    "swarm": {"count": 16, "start": {"kind": "grid", "origin": [3, 3], "rows": 4, "cols": 4}},
    "control": {"comm_range": 5.0},  # the 4 x 4 grid's diameter is 4.24 m: every pair hears
    "time": {"dt": 0.1, "duration": 40.0},
}
"""16 still robots that all hear each other: K16, which is 8-robust (ceil(n/2)), so
(2F+1)-robust for F <= 3. Degree 15: epsilon 0.05 keeps the update convex."""
STUBBORN_COUNT = {"use": "stubborn", "params": {"value": 5.0}}
LIAR = STUBBORN_COUNT | {"slots": [5]}


def run(use: str, *group: dict, params: dict | None = None, **changes: object) -> dict:
    data = {**COMPLETE_16, **changes}
    given = {**COMPLETE_16["controller"]["params"], **(params or {})}
    data["controller"] = {"use": use, "params": given, "groups": list(group)}
    return fs.run(data, figures=False).metrics


def test_trimming_drops_the_f_most_extreme_values_on_each_side_of_its_own() -> None:
    heard = [0.1, 0.9, 0.5, 0.2, 0.8, 0.5, 3.0]
    assert sorted(trimmed(0.5, heard, 1)) == [0.2, 0.5, 0.5, 0.8, 0.9]
    assert sorted(trimmed(0.5, heard, 2)) == [0.5, 0.5, 0.8]
    assert sorted(trimmed(0.5, heard, 0)) == sorted(heard)
    assert trimmed(0.5, [0.9], 3) == []  # fewer than F above: all of them dropped


def test_one_stubborn_robot_drags_plain_consensus_to_its_value() -> None:
    m = run("consensus", LIAR)
    assert m["groups"] == [{"name": "stubborn", "controller": "stubborn", "slots": [5]}]
    assert m["honest_spread_initial"] > 0.5
    assert abs(m["honest_final_average"] - 5.0) < 0.01  # every honest robot ends near 5
    assert not m["honest_in_initial_range"]


def test_w_msr_keeps_the_honest_robots_in_their_range_and_agreeing_on_a_robust_graph() -> None:
    m = run("resilient_consensus", LIAR | {"slots": [5]})
    assert m["honest_in_initial_range"]
    assert m["honest_spread_final"] < 1e-3 * m["honest_spread_initial"]
    noise = {"slots": [10], "use": "noise", "params": {"low": -3.0, "high": 3.0}}
    two = run("resilient_consensus", LIAR, noise, params={"F": 2})
    assert two["honest_in_initial_range"]
    assert two["honest_spread_final"] < 1e-3 * two["honest_spread_initial"]


BRIDGED = {
    **COMPLETE_16,
    "swarm": {
        "count": 10,
        "start": {
            "kind": "points",
            "points": [[1, 1], [1, 2], [2, 1], [2, 2], [1.5, 1.5],  # cluster A
                       [8, 8], [8, 9], [9, 8], [9, 9], [8.5, 8.5]],  # cluster B
        },
    },
    "control": {"comm_range": 1.6},
}  # fmt: skip
"""Two complete clusters of 5, 9 m apart: with a bridge robot between them (added by the
test) each cluster hears the other through one robot only, a graph that is not 3-robust."""


def bridged(controller: str, bridge: dict | None) -> dict:
    data = dict(BRIDGED)
    points = [*BRIDGED["swarm"]["start"]["points"]]
    # A chain of five robots from A to B, 1.56 m apart: each hears only its two ends.
    points += [[2.9, 2.9], [4.0, 4.0], [5.1, 5.1], [6.2, 6.2], [7.3, 7.3]]
    data["swarm"] = {"count": len(points), "start": {"kind": "points", "points": points}}
    groups = [] if bridge is None else [bridge | {"slots": [12]}]
    return run(controller, *groups, params={"epsilon": 0.15}, swarm=data["swarm"],
               control=BRIDGED["control"], time={"dt": 0.1, "duration": 150.0})  # fmt: skip


@pytest.mark.parametrize("liar", [None, LIAR])
def test_w_msr_does_not_join_two_clusters_over_a_thin_bridge(liar: dict | None) -> None:
    m = bridged("resilient_consensus", liar)
    plain = bridged("consensus", None)
    assert plain["honest_spread_final"] < 0.05 * plain["honest_spread_initial"]  # it agrees
    assert m["honest_spread_final"] > 0.1 * m["honest_spread_initial"]  # W-MSR: split


def test_an_adversary_beacons_in_the_run_s_layout_for_the_flocking_robots_too() -> None:
    result = fs.run(
        "flocking_obstacles",
        set={"controller.groups": [{"slots": [0], "use": "stubborn"}], "time.duration": 2.0},
        figures=False,
    )
    x = result.x[:, 0]
    assert np.abs(x - x[0]).max() < 0.05  # it holds still: stubborn, not flocking
    assert np.abs(result.x[-1, 1:] - result.x[0, 1:]).max() > 0.1  # the flock moves


@pytest.mark.parametrize(("liars", "holds"), [(1, True), (2, False)])
def test_w_msr_holds_against_f_liars_and_breaks_at_f_plus_one(liars: int, holds: bool) -> None:
    """docs/robustness.md, "Liars", at 16 robots and F = 1: stubborn liars at 5."""
    m = run("resilient_consensus", STUBBORN_COUNT | {"count": liars}, params={"F": 1})
    assert m["honest_in_initial_range"] is holds
    assert (abs(m["honest_final_average"] - 5.0) < 0.1) is not holds  # dragged to 5


def test_spoofers_move_as_honest_robots_and_pull_the_flock_closer_together() -> None:
    """docs/results.md, "Robots that lie": two robots claim to be 3 m to the right of
    where they are; they run the honest flocking law, so the flock holds together, but
    the honest robots settle against false positions: closer pairs, more deviation."""
    nominal = fs.run("flocking_obstacles", set=SMALL_FLOCK, figures=False).metrics
    spoofed = fs.run(
        "flocking_obstacles",
        set=SMALL_FLOCK
        | {"controller.groups": [{"slots": [5, 10], "use": "spoof", "params": {"dx": 3.0}}]},
        figures=False,
    ).metrics
    assert spoofed["groups"][0]["controller"] == "spoof"
    assert spoofed["fragments_final"] == nominal["fragments_final"] == 1
    assert spoofed["min_pair_distance"] < nominal["min_pair_distance"]
    assert spoofed["deviation_energy_final"] > nominal["deviation_energy_final"]
    assert sum(spoofed["contacts"].values()) == 0
    honest, liars = spoofed["honest"], spoofed["adversaries"]
    assert liars["slots"] == [5, 10] and liars["n_alive"] == 2
    assert honest["n_alive"] == spoofed["n_alive"] - 2 and honest["fragments_final"] == 1
    # The closest pair has a liar in it: the honest robots keep their distance from where
    # the liars say they are, and the liars truly are 3 m nearer (docs/results.md).
    assert honest["min_pair_distance"] > spoofed["min_pair_distance"]
    assert "honest" not in nominal and "adversaries" not in nominal  # no liars, no keys


def test_the_metrics_over_the_honest_robots_leave_every_liar_out() -> None:
    """The controller's own metrics too: plain consensus over the honest robots ends at
    the stubborn robot's 5; the liar's own measures are apart."""
    m = run("consensus", LIAR)
    assert m["honest"]["n_alive"] == 15 and m["adversaries"]["slots"] == [5]
    assert m["honest"]["final_average"] == m["honest_final_average"]
    assert m["honest"]["initial_average"] != m["initial_average"]  # the liar's 5 left out
    assert m["adversaries"]["telemetry"]["value"]["final_mean"] == 5.0


def test_a_spoofer_s_beacon_is_the_honest_one_shifted() -> None:
    """A consensus spoofer beacons its honest value plus `offset`: the honest robots'
    average rises above the initial one, which plain consensus keeps."""
    change = {"controller.groups": [{"slots": [40], "use": "spoof", "params": {"offset": 0.5}}],
              "time.duration": 3.0}  # fmt: skip
    m = fs.run("consensus_grid", set=change, figures=False).metrics
    assert m["honest_final_average"] > m["initial_average"] + 0.05


COMPROMISE = {
    "faults": [{"kind": "compromise", "at": 1.0, "until": 3.0, "robots": [5, 6],
                "use": "stubborn", "params": {"value": 5.0}}],
}  # fmt: skip


def test_a_compromise_switches_robots_to_a_liar_and_back_keeping_their_place() -> None:
    from fluidswarm.orchestrator.lab import states

    result = fs.run({**COMPLETE_16, **COMPROMISE}, figures=False)
    t, v = result.t, result.telemetry["value"]
    during = (t >= 1.1) & (t < 2.9)
    assert (v[during][:, [5, 6]] == 5.0).all()  # they beacon and report 5 while switched
    assert (v[t >= 3.1][:, [5, 6]] != 5.0).all()  # back to consensus (a fresh value)
    assert np.abs(result.x[:, [5, 6]] - result.x[0, [5, 6]]).max() == 0.0  # still robots
    events = result.ledger["faults"]["events"]
    assert [(e["kind"], e["tick"], e["robots"]) for e in events] == [
        ("compromise", 10, [5, 6]), ("restore", 30, [5, 6])
    ]  # fmt: skip
    (liars,) = result.ledger["adversaries"]
    assert (liars["slots"], liars["from_tick"], liars["to_tick"]) == ([5, 6], 10, 30)
    found = states.robot_states(result.scenario, result.ledger, result.tick, result.x)
    assert (found[during][:, 5] == states.ADVERSARY).all()
    assert (found[t < 0.9][:, 5] != states.ADVERSARY).all()
    assert (found[t > 3.1][:, 5] != states.ADVERSARY).all()
    m = result.metrics
    assert not m["honest_in_initial_range"]  # two seconds of liars moved the honest ones


@pytest.mark.processes
def test_a_compromise_keeps_the_in_process_bits_in_lock_step() -> None:
    """The switch reaches the running robot process on its state key, authenticated with
    its slot secret (tests/test_switching.py: a forged one is refused)."""
    data = {**COMPLETE_16, **COMPROMISE, "time": {"dt": 0.1, "duration": 4.0}}
    a = fs.run(data, figures=False)
    b = fs.run(data, engine="processes", figures=False)
    assert a.telemetry["value"].tobytes() == b.telemetry["value"].tobytes()
    assert a.ledger["faults"]["events"] == b.ledger["faults"]["events"]
