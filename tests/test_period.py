"""The control period (`[control] period`): robots compute, beacon and send their control
once per period while the physics integrates every dt with the control held (zero-order
hold). The default (period = dt) is the old behaviour bit for bit; with a longer period
in-process and lock-step robots are bit-identical, and lock-step ticks in which no robot
computes exchange no messages."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fluidswarm.common.scenario import ScenarioError, load_scenario, parse_override
from fluidswarm.fieldsvc.electrostatic import Field
from fluidswarm.orchestrator import cli
from fluidswarm.orchestrator.lab.record import load_trajectory
from fluidswarm.orchestrator.sim.frames import Frames
from fluidswarm.orchestrator.sim.inproc import inproc_engine
from fluidswarm.scenarios import path as shipped

SCENARIO = shipped("fig3_circle_obstacle")
SMALL = [
    "swarm.count=12",
    "swarm.start.rows=4",
    "swarm.start.cols=3",
    "time.duration=3",
    "network.loss=0.2",
    "network.latency=2",
    "network.jitter=1",
]
PERIOD = [*SMALL, "control.period=0.05"]


def scenario(settings: list[str]):
    return load_scenario(SCENARIO, dict(parse_override(s) for s in settings))


def trajectory(settings: list[str]) -> dict[str, np.ndarray]:
    scn = scenario(settings)
    frames = Frames(1)
    inproc_engine(scn, Field.from_scenario(scn)).run(sink=frames)
    return frames.arrays(scn.time.dt)


def test_a_period_of_dt_is_the_default_bit_for_bit() -> None:
    a = trajectory(SMALL)
    b = trajectory([*SMALL, "control.period=0.01"])
    for key in ("x", "v", "telemetry"):
        assert a[key].tobytes() == b[key].tobytes(), key


def test_the_control_is_held_between_control_steps() -> None:
    """Accelerations are piecewise constant over each period of 5 ticks: the velocity
    changes by the same amount in each of a period's ticks (no actuator limits, no
    contact: a double integrator, eq. 1)."""
    t = trajectory(PERIOD)
    assert not np.array_equal(t["x"][-1], trajectory(SMALL)["x"][-1])
    dv = np.diff(t["v"], axis=0)  # (T-1, n, 2): dt u of each tick
    for start in range(0, 100, 5):
        block = dv[start : start + 5]
        assert np.allclose(block, block[0], rtol=0, atol=1e-12), start
    assert not np.allclose(dv[0:5].mean(axis=0), dv[5:10].mean(axis=0))


@pytest.mark.parametrize(
    "period, message",
    [("0.015", "multiple of time.dt"), ("-0.05", "control.period"), ("0.07", "max_beacon_age")],
)
def test_a_bad_period_names_the_key(period: str, message: str) -> None:
    with pytest.raises(ScenarioError, match=r"control\.period") as err:
        scenario([*SMALL, f"control.period={period}"])
    assert message in str(err.value)


@pytest.mark.processes
def test_lockstep_robots_compute_once_per_period_with_the_inproc_bits(tmp_path: Path) -> None:
    runs = {}
    for engine in ("inproc", "processes"):
        out = tmp_path / engine
        argv = ["run", str(SCENARIO), "--out", str(out), "--engine", engine, "--quiet"]
        argv += ["--record-every", "1", "--allow-unstable"]  # 0.05 s: twice the CFL limit
        argv += [a for s in PERIOD for a in ("--set", s)]
        assert cli.main(argv) == 0
        runs[engine] = out
    a, b = load_trajectory(runs["inproc"]), load_trajectory(runs["processes"])
    for key in ("x", "v", "telemetry"):
        assert a[key].tobytes() == b[key].tobytes(), key
    ledger = json.loads((runs["processes"] / "ledger.json").read_text())
    reference = json.loads((runs["inproc"] / "ledger.json").read_text())
    assert ledger["links"] == reference["links"]
    # 300 ticks, a control step every 5: 60 controls per robot (and its ready), not 300.
    assert ledger["messages"]["controls_ok"] == 12 * (60 + 1)
