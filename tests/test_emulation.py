"""Lock-step emulation (`run --engine processes`): one process per robot and one for the
field, with loss, bursts and latency on, gives the in-process engine's trajectory bits;
malformed messages injected into a run are dropped and counted and change nothing; no
child process outlives the run."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import numpy as np
import pytest
import zenoh

from agent.node import cell_of, cell_size
from common import lockstep, wire, zenohconf
from common.geometry import start_positions
from common.scenario import load_scenario, parse_override
from orchestrator import cli
from orchestrator.emulation import free_endpoint, live_children
from orchestrator.record import load_trajectory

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
ARRAYS = ("tick", "t", "x", "v", "rho")
INJECT_AT_TICK = 5
VICTIM = 3


def run(out: Path, engine: str, listen: str | None = None) -> Path:
    argv = ["run", str(SCENARIO), "--out", str(out), "--engine", engine]
    argv += ["--record-every", "1", "--quiet"]
    argv += [a for s in SETTINGS for a in ("--set", s)]
    if listen:
        argv += ["--listen", listen]
    assert cli.main(argv) == 0
    return out


def inject(endpoint: str, done: threading.Event, sent: list[str]) -> None:
    """Once the run is at INJECT_AT_TICK, publish garbage on robot VICTIM's state key, on
    the control key and on the victim's beacon cell."""
    scn = load_scenario(SCENARIO, dict(parse_override(s) for s in SETTINGS))
    cell = cell_of(start_positions(scn)[VICTIM], cell_size(scn.control.comm_range))
    with zenoh.open(zenohconf.client_config([endpoint])) as session:
        controls = session.declare_subscriber(
            wire.control_pattern(RUN), zenoh.handlers.FifoChannel(1 << 16)
        )
        while not done.is_set():
            sample = controls.handler.try_recv()
            if sample is None:
                done.wait(0.01)
                continue
            if lockstep.decode_control(sample.payload.to_bytes()).tick < INJECT_AT_TICK:
                continue
            session.put(wire.state_key(RUN, VICTIM), b"\xc1 not msgpack")
            session.put(wire.control_key(RUN, VICTIM), wire.encode({"tick": True}))
            session.put(wire.beacon_key(RUN, *cell, VICTIM), wire.encode({"tick": 1}))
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


def assert_same_arrays(a: Path, b: Path) -> None:
    ta, tb = load_trajectory(a), load_trajectory(b)
    for key in ARRAYS:
        assert ta[key].shape == tb[key].shape, key
        assert np.array_equal(ta[key], tb[key]), key


def test_processes_reproduce_inproc_bit_for_bit(inproc: Path, processes: Path) -> None:
    traj = load_trajectory(processes)
    assert traj["x"].shape == (301, 20, 2)
    assert np.abs(traj["x"][-1] - traj["x"][0]).max() > 1.0  # the swarm did move
    assert_same_arrays(inproc, processes)
    ledger = json.loads((processes / "ledger.json").read_text())
    assert ledger["totals"]["lost"] > 0  # the lossy radio was on
    assert ledger["messages"]["fast_ticks"] == 0  # beacon cells were always right
    assert ledger["totals"] == json.loads((inproc / "ledger.json").read_text())["totals"]


def test_two_processes_runs_are_identical_despite_malformed_messages(
    processes: Path, injected: tuple[Path, list[str]]
) -> None:
    out, sent = injected
    assert sent, "the injector never saw the run reach its tick"
    assert_same_arrays(processes, out)


def test_malformed_messages_are_dropped_and_counted(injected: tuple[Path, list[str]]) -> None:
    out, _ = injected
    messages = json.loads((out / "ledger.json").read_text())["messages"]
    assert messages["controls_malformed"] == 1
    assert "missing key" in messages["last_error"]
    # The victim dropped the bad state and the bad beacon on its own cell.
    assert messages["robots_malformed"][VICTIM] >= 2
    assert json.loads((out / "status.json").read_text())["state"] == "complete"


def test_no_child_process_outlives_a_run(injected: tuple[Path, list[str]]) -> None:
    out, _ = injected
    assert live_children() == []
    logs = sorted((out / "processes").glob("*.log"))
    assert len(logs) == 21  # 20 robots and the field service
    assert all("stopped (run over)" in p.read_text() for p in logs if "agent" in p.name)
