"""Every shipped controller, and a test-only one that uses every part of the controller
API (tests/support/probe_controller.py), gives the same bits robot by robot (the code a robot
process runs) and through its batch twin in process, and in lock-step robot processes
as in process, under loss, bursts, latency, jitter, kill, freeze and restart faults.
What a broken controller does is said: the controller, the slot, the tick, the problem,
and the record is marked failed with its frames so far."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import fluidswarm
from fluidswarm.fieldsvc.electrostatic import Field
from fluidswarm.orchestrator.lab.record import load_trajectory, read_status
from fluidswarm.orchestrator.sim.frames import Frames
from fluidswarm.orchestrator.sim.inproc import inproc_engine

ROOT = Path(__file__).resolve().parent.parent
PROBE = Path(__file__).resolve().parent / "support" / "probe_controller.py"
NOISY = {
    "network.loss": 0.2,
    "network.burst": {"p_good_to_bad": 0.05, "p_bad_to_good": 0.3, "loss_bad": 0.8},
    "network.latency": 2,
    "network.jitter": 1,
}
GRID_20 = {"swarm.count": 20, "swarm.start.rows": 5, "swarm.start.cols": 4}


def faults(kill: float, restart: float, freeze: float) -> dict:
    return {
        "faults": [
            {"kind": "kill", "at": kill, "robots": [2]},
            {"kind": "restart", "at": restart, "robots": [2]},
            {"kind": "freeze", "at": freeze, "duration": freeze, "fraction": 0.1},
        ]
    }


CASES = {
    "sph": (
        "fig3_circle_obstacle",
        {**GRID_20, **NOISY, "time.duration": 1.5, "sensing.range": 1.5}
        | faults(0.3, 0.8, 0.5)
        | {"control.period": 0.02},
    ),
    "flocking": (
        "flocking_obstacles",
        {**GRID_20, **NOISY, "time.duration": 4.0, "swarm.start.spacing": 2.0}
        | faults(1.0, 2.5, 1.5),
    ),
    "consensus": (
        "consensus_grid",
        {**GRID_20, **NOISY, "time.duration": 4.0} | faults(1.0, 2.5, 1.5),
    ),
    "probe": (
        "fig3_circle_obstacle",
        {**GRID_20, **NOISY, "time.duration": 1.5, "sensing.range": 1.5}
        | {"controller.file": str(PROBE), "controller.params.quiet": 4}
        | faults(0.3, 0.8, 0.5)
        | {"control.period": 0.02},
    ),
}


def scenario(name: str) -> fluidswarm.Scenario:
    base, settings = CASES[name]
    return fluidswarm.load_scenario(base, settings)


def inproc_frames(name: str, batch: bool) -> tuple[dict, dict]:
    scn = scenario(name)
    from fluidswarm.orchestrator.loading import controller_of

    field = Field.from_scenario(scn) if controller_of(scn).uses_field else None
    engine = inproc_engine(scn, field, batch=batch)
    frames = Frames(1)
    summary = engine.run(sink=frames)
    return frames.arrays(scn.time.dt), summary.ledger


def assert_same(a: dict, b: dict) -> None:
    for key in ("tick", "x", "v", "telemetry"):
        assert a[key].shape == b[key].shape, key
        assert a[key].tobytes() == b[key].tobytes(), key


@pytest.mark.parametrize("name", list(CASES))
def test_robot_by_robot_equals_the_batch_twin(name: str) -> None:
    whole, led_whole = inproc_frames(name, batch=True)
    robots, led_robots = inproc_frames(name, batch=False)
    assert_same(whole, robots)
    assert led_whole == led_robots
    assert np.abs(whole["x"][-1] - whole["x"][0]).max() > 0.0 or name == "consensus"
    events = [e["kind"] for e in led_whole["faults"]["events"]]
    assert {"kill", "restart"} <= set(events)
    assert led_whole["totals"]["lost"] > 0  # the lossy radio was on
    if name == "probe":
        # Silent steps: fewer beacons sent than control steps computed.
        assert sum(led_whole["robots"]["sent"]) < led_whole["faults"]["totals"]["alive_at_end"] * 75
        assert np.isfinite(whole["telemetry"]).sum() > 0


@pytest.mark.processes
@pytest.mark.parametrize("name", list(CASES))
def test_lockstep_processes_equal_in_process(name: str, tmp_path: Path) -> None:
    base, settings = CASES[name]
    inproc = fluidswarm.run(base, set=settings, record_every=1)
    procs = fluidswarm.run(
        base, set=settings, engine="processes", record_every=1, out=tmp_path / name
    )
    for key in ("tick", "x", "v"):
        assert getattr(inproc, key).tobytes() == getattr(procs, key).tobytes(), key
    assert list(inproc.telemetry) == list(procs.telemetry)
    for key, series in inproc.telemetry.items():
        assert series.tobytes() == procs.telemetry[key].tobytes(), key
    assert inproc.ledger["totals"] == procs.ledger["totals"]
    assert inproc.ledger["links"] == procs.ledger["links"]
    assert procs.ledger["messages"]["controls_malformed"] == 0
    # The record on disk holds what the result holds.
    traj = load_trajectory(tmp_path / name)
    assert traj["telemetry_names"] == tuple(procs.telemetry)
    assert traj["x"].tobytes() == procs.x.tobytes()
    metrics = json.loads((tmp_path / name / "metrics.json").read_text())
    assert metrics["controller"] == procs.metrics["controller"]


# ------------------------------------------------------------------ broken controllers

BROKEN = """
from fluidswarm import Action, Controller, Param


class Broken(Controller):
    beacon = ("value",)
    telemetry = ("value",)
    params = {"fail_at": Param(5, min=0), "how": Param("raise")}

    def __init__(self, robot):
        self.robot = robot

    def step(self, obs):
        p = self.robot.params
        bad = obs.tick >= p.fail_at and self.robot.slot == 3
        if bad and p.how == "raise":
            return 1 / 0
        value = float("nan") if bad and p.how == "nan" else 1.0
        accel = (float("inf"), 0.0) if bad and p.how == "inf accel" else (0.0, 0.0)
        beacon = (1.0, 2.0) if bad and p.how == "long beacon" else (1.0,)
        if bad and p.how == "nan beacon":
            beacon = (float("nan"),)
        return Action(accel, beacon, (value,))
"""


def broken(tmp_path: Path, how: str) -> dict:
    """A scenario of 9 still robots whose controller (BROKEN) fails in slot 3 at tick 5."""
    path = tmp_path / "broken.py"
    path.write_text(BROKEN)
    return {
        "name": "broken",
        "controller": {"file": str(path), "params": {"fail_at": 5, "how": how}},
        "domain": {"outer": [[0, 0], [10, 0], [10, 10], [0, 10]]},
        "swarm": {
            "count": 9,
            "start": {"kind": "grid", "origin": [1, 1], "rows": 3, "cols": 3, "spacing": 1.0},
        },
        "control": {"comm_range": 1.5},
        "time": {"dt": 0.1, "duration": 2.0},
    }


@pytest.mark.parametrize(
    "how, words",
    [
        ("raise", "step raised ZeroDivisionError: division by zero"),
        ("nan", "telemetry[0] (value) is nan, not a finite number"),
        ("inf accel", "accel[0] (x) is inf, not a finite number"),
        ("nan beacon", "beacon[0] (value) is nan, not a finite number"),
        ("long beacon", "beacon has 2 values, the controller declares 1 (value)"),
    ],
)
def test_a_broken_controller_is_named_with_its_slot_and_tick(
    tmp_path: Path, how: str, words: str
) -> None:
    with pytest.raises(fluidswarm.ControllerError) as info:
        fluidswarm.run(broken(tmp_path, how), out=tmp_path / "rec")
    err = info.value
    assert (err.slot, err.tick) == (3, 5)
    assert str(err) == f"controller Broken, robot slot 3, tick 5: {words}"
    if how == "raise":
        assert "ZeroDivisionError" in err.detail and "broken.py" in err.detail  # traceback
    status = read_status(tmp_path / "rec")
    assert status["state"] == "failed" and words in status["reason"]
    traj = load_trajectory(tmp_path / "rec")
    assert traj["tick"].tolist() == [0, 4]  # the frames so far: every 10th, and the last
    assert words in (tmp_path / "rec" / "log.txt").read_text()


def test_without_a_record_the_error_carries_the_frames_so_far(tmp_path: Path) -> None:
    with pytest.raises(fluidswarm.ControllerError) as info:
        fluidswarm.run(broken(tmp_path, "raise"), record_every=1)
    partial = info.value.partial
    assert partial.status == "failed" and partial.tick.tolist() == [0, 1, 2, 3, 4]
    assert partial.telemetry["value"].shape == (5, 9)


@pytest.mark.processes
def test_a_controller_failing_in_a_robot_process_names_its_log(tmp_path: Path) -> None:
    out = tmp_path / "rec"
    with pytest.raises(fluidswarm.ControllerError) as info:
        fluidswarm.run(broken(tmp_path, "raise"), out=out, engine="processes")
    err = info.value
    assert (err.slot, err.tick) == (3, 5)
    assert "step raised ZeroDivisionError: division by zero" in str(err)
    log = Path(err.log)
    assert log.parent == out / "processes" and log.is_file()
    assert "ZeroDivisionError" in log.read_text()  # the traceback is in the robot's log
    assert read_status(out)["state"] == "failed"
    from procscan import live_children

    assert live_children() == []


@pytest.mark.processes
def test_a_controller_without_the_field_runs_in_real_time_with_no_field_service(
    tmp_path: Path,
) -> None:
    """Real time runs any controller too; one that does not use the field gets no field
    service (nothing started, nothing waited for)."""
    out = tmp_path / "rt"
    result = fluidswarm.run(
        "consensus_grid",
        set={**GRID_20, "time.duration": 3.0},
        engine="processes",
        realtime=True,
        time_scale=0.5,
        out=out,
        record_every=1,
    )
    assert result.ledger["mode"] == "realtime"
    assert result.metrics["disagreement_final"] < 0.5 * result.metrics["disagreement_initial"]
    logs = sorted(p.name for p in (out / "processes").glob("*.log"))
    assert "fieldsvc.log" not in logs and len([n for n in logs if n.startswith("agent-")]) == 20
    assert "field: none (the controller does not use the field)" in (out / "log.txt").read_text()


def test_the_run_command_says_a_controller_s_failure_with_its_traceback(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import tomli_w

    from fluidswarm.orchestrator import cli

    scenario = tmp_path / "broken.toml"
    scenario.write_text(tomli_w.dumps(broken(tmp_path, "raise")))
    out = tmp_path / "rec"
    assert cli.main(["run", str(scenario), "--out", str(out), "--quiet"]) == 1
    err = capsys.readouterr().err.splitlines()
    assert err[0] == (
        "fluidswarm run: error: controller Broken, robot slot 3, tick 5: step raised "
        "ZeroDivisionError: division by zero"
    )
    assert any('broken.py", line' in line and "in step" in line for line in err)  # its frame
    assert not any("agent/runtime.py" in line for line in err)  # not ours
    assert (
        err[-1] == f"fluidswarm run: the record {out} is marked failed and keeps its frames so far"
    )


# ------------------------------------------------- beacons of another controller's layout


def inject_foreign_beacons(endpoint: str, scn: fluidswarm.Scenario, done, sent: list) -> None:
    """Once the run is past tick 5, publish on robot 3's beacon cell a well-formed beacon of
    the sph controller's layout (6 floats, not consensus's 1) and a consensus beacon whose
    value is NaN, both from a sender slot that exists."""
    import zenoh

    from fluidswarm.common import messages, wire, zenohconf
    from fluidswarm.common.cells import cell_of, cell_size
    from fluidswarm.common.geometry import start_positions

    cell = cell_of(*start_positions(scn)[3], cell_size(scn.control.comm_range))
    with zenoh.open(zenohconf.client_config([endpoint])) as session:
        controls = session.declare_subscriber(
            wire.control_pattern(scn.name), zenoh.handlers.FifoChannel(1 << 16)
        )
        while not done.is_set():
            sample = controls.handler.try_recv()
            if sample is None:
                done.wait(0.01)
                continue
            tick = messages.decode_control(sample.payload.to_bytes(), 1).tick
            if tick < 5:
                continue
            x = tuple(start_positions(scn)[4])
            for beacon in ((0.5,) * 6, (float("nan"),)):
                payload = messages.encode_beacon(tick, 4, beacon, x)
                session.put(wire.beacon_key(scn.name, *cell), payload)
            sent.append(tick)
            return


@pytest.mark.processes
def test_beacons_of_another_layout_are_counted_and_dropped(tmp_path: Path) -> None:
    import threading

    from loopback import free_endpoint

    from fluidswarm.orchestrator import cli

    settings = {**GRID_20, "time.duration": 2.0}
    scn = fluidswarm.load_scenario("consensus_grid", settings)
    reference = fluidswarm.run(scn, record_every=1)
    endpoint, done, sent = free_endpoint(), threading.Event(), []
    injector = threading.Thread(target=inject_foreign_beacons, args=(endpoint, scn, done, sent))
    path = tmp_path / "consensus.toml"
    path.write_text(scn.to_toml())
    out = tmp_path / "rec"
    injector.start()
    try:
        argv = ["run", str(path), "--out", str(out), "--engine", "processes", "--quiet"]
        assert cli.main([*argv, "--record-every", "1", "--listen", endpoint]) == 0
    finally:
        done.set()
        injector.join(timeout=30)
    assert sent, "the injector never saw the run reach tick 5"
    ledger = json.loads((out / "ledger.json").read_text())
    assert ledger["messages"]["robots_malformed"][3] >= 2  # both dropped by robot 3 ...
    traj = load_trajectory(out)  # ... and changed nothing
    assert traj["x"].tobytes() == reference.x.tobytes()
    values = np.stack(list(reference.telemetry.values()), axis=-1)
    assert traj["telemetry"].tobytes() == values.tobytes()
