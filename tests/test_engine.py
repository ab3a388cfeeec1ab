"""The in-process engine (orchestrator/sim/engine.py, orchestrator/sim/inproc.py): repeatability,
locality, the lock-step timing of beacons, the ledger, and per-robot evaluation inside a
running swarm."""

from __future__ import annotations

import argparse
import json
import tomllib
from pathlib import Path

import numpy as np
import pytest
from standins import SQUARE_16, Toward

from fluidswarm.agent.controllers.sph_batch import RobotState, control
from fluidswarm.agent.controllers.sph_kernel import kernel
from fluidswarm.common.scenario import scenario_from_dict
from fluidswarm.orchestrator.commands import run as run_command
from fluidswarm.orchestrator.sim.frames import Frames
from fluidswarm.orchestrator.sim.inproc import inproc_engine

BASE = {
    **SQUARE_16,
    "time": {"dt": 0.01, "duration": 2.0},
    # The 4 x 4 grid of spacing h at rest density (m = rho0 h^2), with cohesion: the
    # robots stay within range of each other, which these tests count on.
    "sph": {"mass": 1000.0, "clip_negative_pressure": False},
}
NOISY = {"loss": 0.2, "latency": 1, "jitter": 1, "burst": {"p_good_to_bad": 0.1}}


def scenario(**changes: object):
    data = {**BASE, **changes}
    return scenario_from_dict(data)


def run(scn, field=None, ticks: int | None = None) -> tuple[dict, object]:
    eng = inproc_engine(scn, field or Toward((20.0, 15.0)))
    frames = Frames(1)
    summary = eng.run(ticks=ticks, sink=frames)
    return frames.arrays(scn.time.dt), summary


def test_same_scenario_and_seed_give_identical_trajectories() -> None:
    scn = scenario(network=NOISY)
    a, sa = run(scn)
    b, sb = run(scn)
    assert a["x"].shape == (201, 16, 2)
    for key in ("x", "v", "telemetry"):
        assert a[key].tobytes() == b[key].tobytes()
    assert sa.ledger == sb.ledger and sa.events == sb.events
    c, _ = run(scenario(network=NOISY, seed=6))
    assert c["x"].tobytes() != a["x"].tobytes()  # the seed reaches the radio draws


def test_a_robot_out_of_range_leaves_the_others_bit_identical() -> None:
    pts = [[5.0, 5.0], [6.0, 5.0], [5.5, 5.8], [5.0, 20.0]]
    field = Toward((25.0, 5.0))  # everyone moves along x: robot 3 stays ~15 m away

    def trajectory(far: list[float]) -> dict:
        scn = scenario(
            swarm={"count": 4, "start": {"kind": "points", "points": [*pts[:3], far]}},
            network=NOISY,
        )
        return run(scn, field, ticks=150)[0]

    a = trajectory([5.0, 20.0])
    b = trajectory([9.0, 25.0])
    assert a["x"][:, :3].tobytes() == b["x"][:, :3].tobytes()
    assert a["x"][:, 3].tobytes() != b["x"][:, 3].tobytes()
    c = trajectory([5.0, 6.9])  # within comm_range of robot 0 at the start
    assert c["x"][:, :3].tobytes() != a["x"][:, :3].tobytes()


def test_beacons_arrive_one_tick_after_they_are_sent() -> None:
    scn = scenario()
    eng = inproc_engine(scn, Toward((20.0, 15.0)))
    frames = Frames(1)
    eng.step(frames)  # tick 0: nobody has heard anything yet
    m = scn.sph.mass
    rho = [tele[:, 0] for tele in frames.telemetry]  # the sph controller's telemetry
    np.testing.assert_array_equal(rho[0], np.full(16, m * kernel(np.zeros(1), 1.0)[0]))
    eng.deliver()  # what step 1 does first
    nbrs = eng.robots.radio.inbox(1)
    assert nbrs.valid.sum(0).min() >= 3  # a corner of the 4 x 4 grid hears 3+ robots
    assert np.all(nbrs.age[nbrs.valid] == 1)
    eng.step(frames)
    assert abs(frames.telemetry[1][5, 0] - scn.sph.rho0) < 0.2 * scn.sph.rho0


def test_ledger_accounts_for_every_beacon() -> None:
    scn = scenario(network={"loss": 0.3})
    _, summary = run(scn)
    led = summary.ledger
    links = {k: np.array(v) for k, v in led["links"].items()}
    ticks = summary.ticks
    assert np.all(np.array(led["robots"]["sent"]) == ticks)
    assert np.all(links["sent"] == ticks)
    np.testing.assert_array_equal(
        links["delivered"] + links["lost"] + links["out_of_range"], links["sent"]
    )
    assert np.all(links["sender"] != links["receiver"])
    heard = links["delivered"].sum()
    lost = links["lost"].sum()
    assert led["totals"]["delivered"] == heard and led["totals"]["lost"] == lost
    assert abs(lost / (heard + lost) - 0.3) < 0.02
    # Every delivered beacon but those of the last tick reached its robot's inbox.
    assert heard - led["totals"]["heard"] <= 16 * 15
    assert led["totals"]["heard"] == sum(led["robots"]["heard"])


@pytest.mark.parametrize("network", [{}, NOISY])
def test_each_robot_alone_equals_the_batch_mid_run(network: dict) -> None:
    scn = scenario(network=network)
    eng = inproc_engine(scn, Toward((20.0, 15.0)))
    for _ in range(60):
        eng.step()
    nbrs = eng.robots.radio.inbox(eng.tick)
    x, v = eng.world.x, eng.world.v
    direction = eng.robots.fields.at_tick(eng.tick).direction(x)
    law, rho = eng.robots.twin.law, eng.robots.twin.rho  # the sph controller's batch twin
    batch = control(law, RobotState(x, v, rho), nbrs, direction)
    assert nbrs.valid.sum(0).max() >= 5
    for i in range(eng.n):
        k = int(nbrs.valid[:, i].sum())
        assert np.array_equal(np.flatnonzero(nbrs.valid[:, i]), np.arange(k))
        one = control(
            law,
            RobotState(x[i : i + 1], v[i : i + 1], rho[i : i + 1]),
            nbrs.robot(i),
            eng.robots.fields.at_tick(eng.tick).direction(x[i : i + 1]),
        )
        assert one.u.tobytes() == batch.u[i : i + 1].tobytes()
        assert one.beacon.tobytes() == batch.beacon[i : i + 1].tobytes()


def test_run_summary_reports_events_and_timing() -> None:
    scn = scenario()
    frames, summary = run(scn, ticks=50)
    assert summary.ticks == 50 and summary.wall_seconds > 0
    assert frames["tick"].tolist() == list(range(51))
    np.testing.assert_allclose(frames["t"], np.arange(51) * 0.01)
    ev = summary.events
    assert ev["obstacle_penetrations"] == 0 and ev["domain_exits"] == 0
    assert 0.5 < ev["min_pair_distance"] <= 1.0


def test_run_command_writes_a_record_with_the_resolved_overrides(tmp_path: Path) -> None:
    scn_file = tmp_path / "small.toml"
    scn_file.write_text(
        """
name = "small"
[domain]
outer = [[0, 0], [16, 0], [16, 12], [0, 12]]
[pattern]
kind = "circle"
center = [11, 6]
radius = 2.5
[swarm]
count = 9
start = { kind = "grid", origin = [2, 5], rows = 3, cols = 3, spacing = 1.0 }
[field]
grid_spacing = 0.1
"""
    )
    parser = argparse.ArgumentParser()
    run_command.configure(parser)
    out = tmp_path / "rec"
    argv = [str(scn_file), "--out", str(out), "--seed", "4", "--record-every", "5", "--quiet"]
    args = parser.parse_args([*argv, "--set", "time.duration=0.5", "--set", "network.loss=0.25"])
    assert run_command.main(args) == 0
    resolved = tomllib.loads((out / "scenario.toml").read_text())
    assert resolved["seed"] == 4 and resolved["network"]["loss"] == 0.25
    assert resolved["time"]["duration"] == 0.5
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["ticks"] == 50 and metrics["n_robots"] == 9
    ledger = json.loads((out / "ledger.json").read_text())
    assert ledger["totals"]["lost"] > 0
    with np.load(out / "trajectory.npz") as z:
        assert z["x"].shape == (11, 9, 2)
    assert (out / "snapshots.png").exists()


def test_a_run_in_two_halves_equals_one_run() -> None:
    scn = scenario(network=NOISY, sph={"density": "continuity"})
    whole = inproc_engine(scn, Toward((20.0, 15.0)))
    whole.run(ticks=100)
    halves = inproc_engine(scn, Toward((20.0, 15.0)))
    halves.run(ticks=50)  # its final frame must not change the state
    halves.run(ticks=50)
    assert halves.world.x.tobytes() == whole.world.x.tobytes()
    assert halves.telemetry.tobytes() == whole.telemetry.tobytes()


def test_relabelling_the_robots_moves_the_same_swarm() -> None:
    # Slots only order the neighbour sums: a relabelled swarm (perfect network, so no
    # slot-keyed draws) follows the same trajectories up to rounding.
    pts = np.random.default_rng(2).uniform([4.0, 12.0], [8.0, 17.0], size=(12, 2))
    perm = np.random.default_rng(3).permutation(12)

    def trajectory(points: np.ndarray) -> np.ndarray:
        scn = scenario(swarm={"count": 12, "start": {"kind": "points", "points": points.tolist()}})
        return run(scn, ticks=60)[0]["x"]

    a = trajectory(pts)
    b = trajectory(pts[perm])
    np.testing.assert_allclose(b, a[:, perm], rtol=0, atol=1e-9)
    assert np.abs(a[-1] - a[0]).max() > 0.05  # they did move and interact
