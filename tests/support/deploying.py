"""What the deployment tests share (tests/test_deploy.py for compose, tests/test_swarm.py
for a swarm stack): the docker tier's marker, `fluidswarm deploy` run in the background
with its output collected, the record it copies out, the in-process run whose
trajectory a lock-step deployment must give bit for bit, and a tiny file controller
that uses no field, with its scenario."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from fluidswarm.orchestrator.lab.record import load_trajectory

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = ROOT / "scenarios" / "fig3_circle_obstacle.toml"
# Fig. 3 with 20 robots (a 4 x 5 grid centred on the obstacle's axis, like the 9 x 9 one):
# 95 % of them are in the band after 35.5 s (t95), so 40 s is enough to converge.
FIG3_20 = [
    "swarm.start.rows=4",
    "swarm.start.cols=5",
    "swarm.start.origin=[1.12,17.56]",
    "time.duration=40",
]
FIG3_20_SHORT = [*FIG3_20[:-1], "time.duration=12"]
"""The same 20 robots for 1,200 ticks: across two routers, the bits of the in-process run
are the claim (that run converges: the single-router test checks it on 4,000 ticks)."""
ROBOTS = 20
DEPLOY_TIMEOUT_S = 1500
PROBE_CONTROLLER = ROOT / "tests" / "support" / "probe_controller.py"
"""The test-only controller that uses every part of the controller API (with the field)."""

DRIFT = '''"""A tiny controller of the deployment tests (tests/support/deploying.py): each
robot drifts towards the robots it hears, with a kick of its own drawn once; it uses no
field."""

from fluidswarm import Action, Controller, Param


class Drift(Controller):
    beacon = ("x", "y")
    telemetry = ("heard",)
    params = {"gain": Param(0.2, min=0.0, doc="pull towards the robots it hears")}

    def __init__(self, robot):
        self.gain = robot.params.gain
        self.kick = robot.random("kick") - 0.5

    def step(self, obs):
        (x, y), (vx, vy) = obs.position, obs.velocity
        ax = ay = 0.0
        for h in obs.heard:
            ax, ay = ax + h.values[0] - x, ay + h.values[1] - y
        n = max(len(obs.heard), 1)
        accel = (self.gain * ax / n - vx + self.kick, self.gain * ay / n - vy)
        return Action(accel, (x, y), (float(len(obs.heard)),))
'''
DRIFT_SCENARIO = """name = "drift"
seed = 3

[controller]
file = "drift.py"

[controller.params]
gain = 0.3

[domain]
outer = [[0, 0], [10, 0], [10, 10], [0, 10]]

[swarm]
count = 6
start = { kind = "grid", origin = [3, 3], rows = 2, cols = 3, spacing = 1.0 }

[control]
comm_range = 2.5

[network]
loss = 0.1

[time]
dt = 0.1
duration = 10
"""
"""6 robots for 100 ticks on a lossy radio, the controller beside the scenario."""


def write_drift(folder: Path) -> Path:
    """The drift scenario and its controller (drift.py) in `folder`; the scenario file."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "drift.py").write_text(DRIFT)
    scenario = folder / "drift.toml"
    scenario.write_text(DRIFT_SCENARIO)
    return scenario


def docker_tier(test: Callable[..., None]) -> Callable[..., None]:
    """A test of the docker tier: it needs a daemon and starts processes."""
    return pytest.mark.docker(pytest.mark.processes(test))


def deploy_argv(
    out: Path, robots: int, overrides: list[str], scenario: Path = SCENARIO
) -> list[str]:
    argv = [
        sys.executable,
        "-m",
        "fluidswarm.orchestrator.cli",
        "deploy",
        str(scenario),
        "--out",
        str(out),
    ]
    argv += ["--robots", str(robots)]
    return argv + [a for s in overrides for a in ("--set", s)]


class Deploying:
    """`fluidswarm deploy` in the background, its output collected line by line."""

    def __init__(self, argv: list[str]) -> None:
        self.proc = subprocess.Popen(
            argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
        )
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line)

    @property
    def output(self) -> str:
        return "".join(self.lines)

    def wait_for(self, pattern: str, timeout: float = DEPLOY_TIMEOUT_S) -> re.Match:
        """The first output line matching `pattern` (fails if deploy ends first)."""
        deadline = time.monotonic() + timeout
        seen = 0
        while time.monotonic() < deadline:
            for line in self.lines[seen:]:
                if found := re.search(pattern, line):
                    return found
            seen = len(self.lines)
            assert self.proc.poll() is None or seen < len(self.lines), self.output
            time.sleep(0.2)
        raise AssertionError(f"no line matching {pattern!r} in time:\n{self.output}")

    def finish(self, timeout: float = DEPLOY_TIMEOUT_S) -> int:
        self.proc.wait(timeout=timeout)
        self._reader.join(timeout=10)
        return self.proc.returncode

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


def record(out: Path) -> tuple[dict, dict, dict]:
    """metrics, status and ledger of a copied-out run record."""
    metrics = json.loads((out / "metrics.json").read_text())
    status = json.loads((out / "status.json").read_text())
    return metrics, status, json.loads((out / "ledger.json").read_text())


def assert_same_as_inproc(
    out: Path,
    ref: Path,
    overrides: list[str] = FIG3_20,
    scenario: Path = SCENARIO,
    robots: int = ROBOTS,
) -> None:
    """Lock-step over containers gives the in-process trajectory, bit for bit: positions,
    velocities and the controller's telemetry."""
    argv = [
        sys.executable,
        "-m",
        "fluidswarm.orchestrator.cli",
        "run",
        str(scenario),
        "--out",
        str(ref),
    ]
    argv += ["--quiet", *[a for s in [f"swarm.count={robots}", *overrides] for a in ("--set", s)]]
    subprocess.run(argv, check=True, timeout=600)
    a, b = load_trajectory(out), load_trajectory(ref)
    assert a["complete"] and a["x"].shape == b["x"].shape
    assert np.array_equal(a["x"], b["x"])
    assert a["telemetry_names"] == b["telemetry_names"]
    for key in ("v", "telemetry"):  # NaN where a robot reported nothing: compare the bytes
        assert a[key].tobytes() == b[key].tobytes(), key
