"""`run --engine processes` as a user starts it: Ctrl-C mid-run leaves a readable partial
record and no child process; a SIGKILLed orchestrator leaves no child either."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from loopback import free_endpoint
from procscan import processes_with

from fluidswarm.orchestrator.lab.record import load_trajectory

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = ROOT / "scenarios" / "fig3_circle_obstacle.toml"
pytestmark = pytest.mark.processes

SMALL = ["swarm.count=6", "swarm.start.rows=3", "swarm.start.cols=2", "time.duration=60"]


def start(out: Path, endpoint: str) -> subprocess.Popen:
    argv = [
        sys.executable,
        "-m",
        "fluidswarm.orchestrator.cli",
        "run",
        str(SCENARIO),
        "--out",
        str(out),
    ]
    argv += ["--engine", "processes", "--listen", endpoint, "--quiet", "--record-every", "1"]
    argv += [a for s in SMALL for a in ("--set", s)]
    return subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def wait_until_ticking(proc: subprocess.Popen, out: Path, endpoint: str) -> None:
    """Until the robot processes are up and the record has frames."""
    deadline = time.monotonic() + 120.0
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.communicate()[0]
        log = out / "log.txt"
        if log.exists() and "robots up" in log.read_text() and len(processes_with(endpoint)) >= 8:
            time.sleep(2.0)  # some ticks
            return
        time.sleep(0.2)
    pytest.fail("the run never started ticking")


def wait_gone(endpoint: str, seconds: float = 20.0) -> list[int]:
    deadline = time.monotonic() + seconds
    while (left := processes_with(endpoint)) and time.monotonic() < deadline:
        time.sleep(0.1)
    return left


def test_ctrl_c_stops_every_child_and_keeps_a_partial_record(tmp_path: Path) -> None:
    endpoint = free_endpoint()
    proc = start(tmp_path, endpoint)
    try:
        wait_until_ticking(proc, tmp_path, endpoint)
        proc.send_signal(signal.SIGINT)
        output, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode != 0
    assert "interrupted" in output
    assert wait_gone(endpoint) == []
    status = json.loads((tmp_path / "status.json").read_text())
    assert status["state"] == "interrupted"
    traj = load_trajectory(tmp_path)
    assert traj["x"].shape[1:] == (6, 2) and len(traj["t"]) >= 1
    assert np.isfinite(traj["x"]).all()


def test_a_killed_orchestrator_leaves_no_child(tmp_path: Path) -> None:
    endpoint = free_endpoint()
    proc = start(tmp_path, endpoint)
    try:
        wait_until_ticking(proc, tmp_path, endpoint)
        children = [p for p in processes_with(endpoint) if p != proc.pid]
        assert len(children) == 8  # 6 robots, the zygote they were forked from, the field service
        proc.kill()
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert wait_gone(endpoint) == []
