"""Lock-step emulation (`run --engine processes`): one process per robot and one for the
field, with loss, bursts and latency on, gives the in-process engine's trajectory bits,
also under a fault schedule that really kills, restarts and freezes robots, stops the
field service and changes the channel, with the robots sensing the bodies around them
(the dead too, and a mover crossing their way) and a finite size; malformed messages
injected into a run are dropped and counted and change nothing; a robot process that
crashes is noticed through its liveliness token and the run completes; no child process
outlives the run."""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from loopback import free_endpoint
from procscan import live_children, robots_of

from fluidswarm.common import messages, wire, zenohconf
from fluidswarm.common.cells import MOVE_MARGIN, cell_of, cell_size, cells_near
from fluidswarm.common.geometry import start_positions
from fluidswarm.common.scenario import load_scenario, parse_override
from fluidswarm.orchestrator import cli
from fluidswarm.orchestrator.lab.record import load_trajectory

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = ROOT / "scenarios" / "fig3_circle_obstacle.toml"
RUN = "fig3_circle_obstacle"
# 20 robots (5 x 4 of fig3's grid), 300 ticks, lossy bursty delayed radio.
SETTINGS = [
    "swarm.count=20",
    "swarm.start.rows=5",
    "swarm.start.cols=4",
    "time.duration=3",
    "network.loss=0.2",
    "network.burst={p_good_to_bad=0.05, p_bad_to_good=0.3, loss_bad=0.8}",
    "network.latency=2",
    "network.jitter=1",
]
ARRAYS = ("tick", "t", "x", "v", "telemetry")
INJECT_AT_TICK = 5
VICTIM = 3


FAULTS = (
    "faults=["
    '{kind="kill", at=0.5, robots=[2]}, '
    '{kind="restart", at=1.5, robots=[2]}, '
    '{kind="freeze", at=0.8, duration=0.5, fraction=0.1}, '
    '{kind="field_outage", at=1.0, duration=0.3}, '
    '{kind="channel", at=0.3, duration=1.5, loss=0.9, region=[[0.0, 0.0], [6.0, 40.0]]}, '
    '{kind="partition", at=2.0, line=[[0.0, 19.0], [60.0, 19.0]]}'
    "]"
)


FAULTY = (
    FAULTS,
    "failure.fraction=0.1",
    "failure.at=2.5",
    "sensing.position_noise=0.02",
    "sensing.velocity_noise=0.01",
    "sensing.range=1.5",
    "swarm.radius=0.2",
    "domain.movers=[{polygon=[[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]], "
    "waypoints=[[6.5, 23.0], [6.5, 12.0]], speed=4.0}]",
    # The mover in sensing and physics only: a field version every 0.125 s would make
    # every robot fetch a new tile during the outage (tests/test_movers.py has those).
    "field.movers=false",
)


def run(out: Path, engine: str, listen: str | None = None, extra: tuple[str, ...] = ()) -> Path:
    argv = ["run", str(SCENARIO), "--out", str(out), "--engine", engine]
    argv += ["--record-every", "1", "--quiet"]
    argv += [a for s in (*SETTINGS, *extra) for a in ("--set", s)]
    if listen:
        argv += ["--listen", listen]
    assert cli.main(argv) == 0
    return out


def inject(endpoint: str, done: threading.Event, sent: list[str]) -> None:
    """Once the run is at INJECT_AT_TICK, publish garbage on robot VICTIM's state key, on
    the control key and on the victim's beacon cell."""
    scn = load_scenario(SCENARIO, dict(parse_override(s) for s in SETTINGS))
    cell = cell_of(*start_positions(scn)[VICTIM], cell_size(scn.control.comm_range))
    with zenoh.open(zenohconf.client_config([endpoint])) as session:
        controls = session.declare_subscriber(
            wire.control_pattern(RUN), zenoh.handlers.FifoChannel(1 << 16)
        )
        while not done.is_set():
            sample = controls.handler.try_recv()
            if sample is None:
                done.wait(0.01)
                continue
            if messages.decode_control(sample.payload.to_bytes()).tick < INJECT_AT_TICK:
                continue
            session.put(wire.state_key(RUN, VICTIM), b"\xc1 not msgpack")
            session.put(wire.control_key(RUN, VICTIM), wire.encode({"tick": True}))
            session.put(wire.beacon_key(RUN, *cell), wire.encode({"tick": 1}))
            sent.append("state, control, beacon")
            return


@pytest.fixture(scope="module")
def inproc(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return run(tmp_path_factory.mktemp("inproc"), "inproc")


@pytest.fixture(scope="module")
def processes(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return run(tmp_path_factory.mktemp("processes"), "processes")


@pytest.fixture(scope="module")
def injected(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[str]]:
    """A second processes run, with malformed messages injected while it runs."""
    endpoint = free_endpoint()
    done, sent = threading.Event(), []
    injector = threading.Thread(target=inject, args=(endpoint, done, sent))
    injector.start()
    try:
        out = run(tmp_path_factory.mktemp("injected"), "processes", listen=endpoint)
    finally:
        done.set()
        injector.join(timeout=30)
    return out, sent


@pytest.fixture(scope="module")
def faults_inproc(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return run(tmp_path_factory.mktemp("faults_inproc"), "inproc", extra=FAULTY)


@pytest.fixture(scope="module")
def faults_processes(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return run(tmp_path_factory.mktemp("faults_processes"), "processes", extra=FAULTY)


def crash_and_stall(endpoint: str, done: threading.Event, hurt: list[int]) -> None:
    """Once the run is at tick HURT_AT_TICK, SIGKILL one robot process and stop another
    for STALL_S."""
    with zenoh.open(zenohconf.client_config([endpoint])) as session:
        controls = session.declare_subscriber(
            wire.control_pattern(RUN), zenoh.handlers.RingChannel(64)
        )
        while not done.is_set():
            sample = controls.handler.try_recv()
            if sample is None:
                done.wait(0.01)
                continue
            if messages.decode_control(sample.payload.to_bytes()).tick < HURT_AT_TICK:
                continue
            agents = robots_of()
            os.kill(agents[7], signal.SIGKILL)
            os.kill(agents[3], signal.SIGSTOP)
            hurt += [agents[7], agents[3]]
            time.sleep(STALL_S)
            os.kill(agents[3], signal.SIGCONT)
            return


HURT_AT_TICK = 100
STALL_S = 3.0
DEADLINE_S = 0.5


@pytest.fixture(scope="module")
def crashed(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[int]]:
    endpoint = free_endpoint()
    done, hurt = threading.Event(), []
    crasher = threading.Thread(target=crash_and_stall, args=(endpoint, done, hurt))
    crasher.start()
    out = tmp_path_factory.mktemp("crashed")
    argv = ["run", str(SCENARIO), "--out", str(out), "--engine", "processes", "--quiet"]
    argv += ["--listen", endpoint]
    argv += ["--deadline", str(DEADLINE_S), "--record-every", "1"]
    argv += [a for s in (*SETTINGS, "time.duration=6") for a in ("--set", s)]
    try:
        assert cli.main(argv) == 0
    finally:
        done.set()
        crasher.join(timeout=30)
    return out, hurt


def assert_same_arrays(a: Path, b: Path) -> None:
    ta, tb = load_trajectory(a), load_trajectory(b)
    for key in ARRAYS:
        assert ta[key].shape == tb[key].shape, key
        assert ta[key].tobytes() == tb[key].tobytes(), key  # the bits, NaN telemetry too
    assert ta["telemetry_names"] == tb["telemetry_names"]


@pytest.mark.processes
def test_processes_reproduce_inproc_bit_for_bit(inproc: Path, processes: Path) -> None:
    traj = load_trajectory(processes)
    assert traj["x"].shape == (301, 20, 2)
    assert np.abs(traj["x"][-1] - traj["x"][0]).max() > 1.0  # the swarm did move
    assert_same_arrays(inproc, processes)
    ledger = json.loads((processes / "ledger.json").read_text())
    assert ledger["totals"]["lost"] > 0  # the lossy radio was on
    assert ledger["messages"]["fast_ticks"] == 0  # beacon cells were always right
    reference = json.loads((inproc / "ledger.json").read_text())
    assert ledger["totals"] == reference["totals"]
    # Every link's counts agree, and no beacon reached a robot after its tick was heard.
    assert ledger["links"] == reference["links"]
    assert ledger["links"]["late"] == [0] * len(ledger["links"]["sender"])


@pytest.mark.processes
def test_two_processes_runs_are_identical_despite_malformed_messages(
    processes: Path, injected: tuple[Path, list[str]]
) -> None:
    out, sent = injected
    assert sent, "the injector never saw the run reach its tick"
    assert_same_arrays(processes, out)


@pytest.mark.processes
def test_malformed_messages_are_dropped_and_counted(injected: tuple[Path, list[str]]) -> None:
    out, _ = injected
    messages = json.loads((out / "ledger.json").read_text())["messages"]
    assert messages["controls_malformed"] == 1
    assert "expected a control" in messages["last_error"]
    # The victim dropped the bad state and the bad beacon on its own cell.
    assert messages["robots_malformed"][VICTIM] >= 2
    assert json.loads((out / "status.json").read_text())["state"] == "complete"


@pytest.mark.processes
def test_no_child_process_outlives_a_run(injected: tuple[Path, list[str]]) -> None:
    out, _ = injected
    assert live_children() == []
    logs = sorted((out / "processes").glob("*.log"))
    assert len(logs) == 22  # 20 robots, the zygote they were forked from, the field service
    assert all("stopped (run over)" in p.read_text() for p in logs if "agent" in p.name)


@pytest.mark.processes
def test_faults_act_on_real_processes_and_keep_the_bits(
    faults_inproc: Path, faults_processes: Path
) -> None:
    assert_same_arrays(faults_inproc, faults_processes)
    a = json.loads((faults_inproc / "ledger.json").read_text())
    b = json.loads((faults_processes / "ledger.json").read_text())
    assert a["totals"] == b["totals"] and a["faults"] == b["faults"]
    kinds = [e["kind"] for e in b["faults"]["events"]]
    assert kinds == ["kill", "field_outage", "field_back", "restart", "kill"]
    assert len(b["faults"]["events"][-1]["robots"]) == 2  # [failure]: 10% of 20 at 2.5 s
    assert b["totals"]["to_inactive"] > 0
    logs = faults_processes / "processes"
    # Robot 2's first process died without a word; its replacement ran to the end.
    assert len(list(logs.glob("agent-*.log"))) == 21  # 20 and robot 2's second process
    assert len(list(logs.glob("agent-0002-restart*.log"))) == 1
    # Only the processes of robots alive at the end said goodbye; the killed ones died.
    stopped = [p for p in logs.glob("agent-*.log") if "stopped (run over)" in p.read_text()]
    assert len(stopped) == b["faults"]["totals"]["alive_at_end"] == 18
    # During the 30 outage ticks a robot fails only where its field tile cannot answer
    # (it left its tile, or stands where only the exact geometry can say): what the robot
    # processes report is what the engine's model of their tile caches says, robot by
    # robot, and their tiles spared most of them (with point queries every live robot
    # that was not frozen would have failed 30 times).
    failures = b["messages"]["robots_field_failures"]
    assert failures == b["faults"]["robots"]["field_failures"]
    assert max(failures) <= 30 and sum(failures) < 30 * 10


@pytest.mark.processes
def test_a_crashed_robot_is_noticed_and_a_stalled_one_misses_deadlines(
    crashed: tuple[Path, list[int]],
) -> None:
    out, hurt = crashed
    assert hurt, "the crasher never found the robot processes"
    assert json.loads((out / "status.json").read_text())["state"] == "complete"
    ledger = json.loads((out / "ledger.json").read_text())
    faults, messages = ledger["faults"], ledger["messages"]
    died = [e for e in faults["events"] if e["kind"] == "died"]
    assert len(died) == 1 and len(died[0]["robots"]) == 1
    assert faults["totals"]["alive_at_end"] == 19
    traj = load_trajectory(out)
    slot, k = died[0]["robots"][0], died[0]["tick"]
    assert np.abs(traj["x"][k:, slot] - traj["x"][k, slot]).max() == 0.0  # stopped there
    # The stalled robot missed deadlines (held at zero acceleration), then caught up:
    # its stale controls arrived late and were counted, and it ran to the end.
    misses = np.array(messages["robots_deadline_misses"])
    stalled = int(np.argmax(misses))
    assert misses[stalled] >= 2 and misses.sum() == misses[stalled]
    assert messages["controls_unexpected"] >= 1
    assert faults["robots"]["alive_at_end"][stalled] is True
    assert "deadline misses" in (out / "log.txt").read_text()
    assert live_children() == []


def test_beacon_cells_cover_the_reach_and_little_more() -> None:
    """Every point within reach of a robot lies in a cell it subscribes to, and the
    cells it subscribes to cover ~1.7x the disc (5 x 5 at most)."""
    rng = np.random.default_rng(3)
    comm = 1.5
    reach, size = comm * (1.0 + MOVE_MARGIN), cell_size(comm)
    counts = []
    for _ in range(2000):
        p = rng.uniform(-20.0, 20.0, 2)
        cells = cells_near(*p, reach, size)
        counts.append(len(cells))
        angle = rng.uniform(0.0, 2.0 * np.pi, 30)
        radius = reach * np.sqrt(rng.uniform(0.0, 1.0, 30))
        radius[:4] = reach  # on the rim
        for q in p + radius[:, None] * np.column_stack([np.cos(angle), np.sin(angle)]):
            assert cell_of(*q, size) in cells
    assert max(counts) <= 25
    assert np.mean(counts) * size * size < 1.8 * np.pi * reach * reach
