"""`fluidswarm deploy` end to end, with docker (docs/deploy.md): fig3 with 20 robot
containers converges, bit for bit as the in-process engine, and nothing of the compose
project is left; Ctrl-C mid-run also leaves nothing and keeps a partial record.

Needs docker: docker/setup-host.sh installs and starts it if it is not there (.ci/run
calls it first). The first run also builds the Debian base image and the project image
(docker/build-base.sh, docker/Dockerfile); later runs reuse them while the sources are
unchanged.
"""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from orchestrator.deploy import leftovers
from orchestrator.record import load_trajectory

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = ROOT / "scenarios" / "fig3_circle_obstacle.toml"
# Fig. 3 with 20 robots (a 4 x 5 grid centred on the obstacle's axis, like the 9 x 9 one):
# 95 % of them are in the band after 35.5 s (t95), so 40 s is enough to converge.
FIG3_20 = [
    "swarm.start.rows=4",
    "swarm.start.cols=5",
    "swarm.start.origin=[1.12,17.56]",
    "time.duration=40",
]
ROBOTS = 20
DEPLOY_TIMEOUT_S = 1500


@pytest.fixture(scope="module", autouse=True)
def docker_host() -> None:
    """docker and dockerd ready (idempotent: nothing happens if they already are)."""
    subprocess.run(["bash", str(ROOT / "docker" / "setup-host.sh")], check=True)


def deploy_argv(out: Path, robots: int, overrides: list[str]) -> list[str]:
    argv = [sys.executable, "-m", "orchestrator.cli", "deploy", str(SCENARIO), "--out", str(out)]
    argv += ["--robots", str(robots)]
    return argv + [a for s in overrides for a in ("--set", s)]


def project_of(output: str) -> str:
    found = re.search(r"deploy: project (fluidswarm-[0-9a-f]+)", output)
    assert found, output
    return found.group(1)


def assert_nothing_left(project: str) -> None:
    for kind in ("container", "network", "volume"):
        assert leftovers(project, kind) == [], f"{kind}s of {project} left"
    names = subprocess.run(
        ["docker", "network", "ls", "--format", "{{.Name}}"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    assert not [n for n in names if n.startswith(project)]
    volumes = subprocess.run(
        ["docker", "volume", "ls", "--format", "{{.Name}}"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    assert not [v for v in volumes if v.startswith(project)]


def test_fig3_with_20_robot_containers_converges_and_leaves_nothing(tmp_path: Path) -> None:
    out = tmp_path / "deploy"
    done = subprocess.run(
        deploy_argv(out, ROBOTS, FIG3_20),
        capture_output=True,
        text=True,
        timeout=DEPLOY_TIMEOUT_S,
    )
    output = done.stdout + done.stderr
    project = project_of(output)
    assert_nothing_left(project)
    assert done.returncode == 0, output

    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["n_robots"] == ROBOTS
    assert metrics["in_band_fraction"] >= 0.9
    assert metrics["obstacle_penetrations"] == 0
    assert json.loads((out / "status.json").read_text())["state"] == "complete"
    messages = json.loads((out / "ledger.json").read_text())["messages"]
    assert messages["deadline_misses"] == 0
    assert sum(messages["robots_late_beacons"]) == 0
    assert re.search(r"tick [1-9]\d*/4000 ", output), output  # progress was shown

    # Lock-step over containers gives the in-process trajectory, bit for bit.
    ref = tmp_path / "inproc"
    argv = [sys.executable, "-m", "orchestrator.cli", "run", str(SCENARIO), "--out", str(ref)]
    argv += ["--quiet", *[a for s in [f"swarm.count={ROBOTS}", *FIG3_20] for a in ("--set", s)]]
    subprocess.run(argv, check=True, timeout=600)
    a, b = load_trajectory(out), load_trajectory(ref)
    assert a["complete"] and a["x"].shape == b["x"].shape
    assert np.array_equal(a["x"], b["x"])


def test_ctrl_c_brings_everything_down_and_keeps_a_partial_record(tmp_path: Path) -> None:
    out = tmp_path / "deploy"
    small = ["swarm.start.rows=2", "swarm.start.cols=3", "time.duration=300"]
    proc = subprocess.Popen(
        deploy_argv(out, 6, small), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    lines: list[str] = []
    try:
        deadline = time.monotonic() + DEPLOY_TIMEOUT_S
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append(line)
            if re.search(r"tick \d+/30000", line) or time.monotonic() > deadline:
                break
        assert any("tick " in line for line in lines), "".join(lines)
        proc.send_signal(signal.SIGINT)
        rest, _ = proc.communicate(timeout=180)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    output = "".join(lines) + rest
    assert proc.returncode == 130, output
    assert "interrupted" in output
    assert_nothing_left(project_of(output))
    status = json.loads((out / "status.json").read_text())
    assert status["state"] == "interrupted"
    partial = load_trajectory(out)
    assert not partial["complete"] and 0 < len(partial["t"]) < 30000
