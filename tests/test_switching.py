"""Compromise faults on the robot's side (agent/switching.py): a robot switches its
controller only on a switch authenticated with its slot secret and for a program its
assignment has; a forged or unknown one is refused, counted and said, and changes
nothing, in a unit and in a lock-step run with a forger on its router; real time
switches too, and the ledger and the run's report count what was refused."""

from __future__ import annotations

import json
import os
import threading
from pathlib import Path

import numpy as np
import pytest
import zenoh
from loopback import free_endpoint

import fluidswarm as fs
from fluidswarm.agent.controllers.adversaries import Stubborn
from fluidswarm.agent.controllers.consensus import Consensus
from fluidswarm.agent.lockstep import LockstepRobot
from fluidswarm.common import messages, tomlwrite, wire, zenohconf
from fluidswarm.orchestrator import cli, loading
from fluidswarm.orchestrator.lab.record import load_trajectory

SECRET = bytes(range(1, messages.SECRET_BYTES + 1))
SIX = {
    "name": "switching6",
    "seed": 3,
    "controller": {"use": "consensus", "params": {"epsilon": 0.1}},
    "domain": {"outer": [[0, 0], [10, 0], [10, 10], [0, 10]]},
    "swarm": {"count": 6, "start": {"kind": "grid", "origin": [3, 3], "rows": 2, "cols": 3}},
    "control": {"comm_range": 5.0},
    "time": {"dt": 0.1, "duration": 4.0},
    "faults": [{"kind": "compromise", "at": 1.0, "until": 2.0, "robots": [2],
                "use": "stubborn", "params": {"value": 5.0}}],
}  # fmt: skip
"""Six still consensus robots that all hear each other; robot 2 is a stubborn liar
(value 5) from 1 s to 2 s."""
VICTIM = 4


def robot(slot: int = VICTIM) -> LockstepRobot:
    scn = fs.load_scenario(SIX)
    config = loading.robot_configs(scn)[slot]
    return LockstepRobot(config, slot, Consensus, 0, SECRET)


def switch(tick: int, program: int, secret: bytes = SECRET, slot: int = VICTIM):
    return messages.decode_state(messages.encode_switch(secret, slot, tick, program))


def test_the_assignment_names_every_program_a_compromise_may_switch_to() -> None:
    config = loading.robot_configs(fs.load_scenario(SIX))[0]
    assert [a.use for a in config.alternates] == ["stubborn"]
    assert config.alternates[0].params["value"] == 5.0  # with its defaults
    assert config.honest is not None and config.honest.use == "consensus"  # stubborn adopts
    wired = messages.decode_assignment(
        messages.encode_assignment(messages.Assignment(0, 6, (3.0, 3.0), config))
    )
    assert wired.config == config


def test_a_robot_switches_only_on_an_authentic_switch_for_a_program_it_has(
    capsys: pytest.CaptureFixture[str],
) -> None:
    r = robot()
    programs = r.programs
    forged = switch(10, 1, secret=os.urandom(messages.SECRET_BYTES))
    programs.take([forged], r.runtime)
    assert r.runtime.cls is Consensus and programs.refused == 1
    programs.take([switch(10, 1, slot=VICTIM + 1)], r.runtime)  # another robot's
    programs.take([switch(10, 9)], r.runtime)  # authentic, but no program 9
    assert r.runtime.cls is Consensus and programs.refused == 3
    log = capsys.readouterr().err
    assert "refused a switch to program 1 at tick 10: its MAC is not this robot's" in log
    assert "refused a switch to program 9 at tick 10: this robot has programs 0 to 1" in log
    assert "further refusals are counted only" in log
    programs.take([switch(10, 1)], r.runtime)
    assert r.runtime.cls is Stubborn and r.runtime.robot.tick == 10
    programs.take([switch(10, 1)], r.runtime)  # the orchestrator's repeat: nothing new
    assert programs.refused == 3 and "switched to program 1 (stubborn) at tick 10" in (
        capsys.readouterr().err
    )
    programs.take([switch(20, 0)], r.runtime)  # the restore: its own, a new instance
    assert r.runtime.cls is Consensus and programs.refused == 3


class Forger(threading.Thread):
    """A client of the run's router (no ACL: anyone on loopback) that puts well-formed
    switches with a wrong MAC on robot VICTIM's state key, every few milliseconds."""

    def __init__(self, endpoint: str) -> None:
        super().__init__(daemon=True)
        self.endpoint = endpoint
        self.done = threading.Event()
        self.sent = 0
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            with zenoh.open(zenohconf.client_config([self.endpoint])) as s:
                key = wire.state_key(SIX["name"], VICTIM)
                mine = os.urandom(messages.SECRET_BYTES)
                while not self.done.wait(0.005):
                    s.put(key, messages.encode_switch(mine, VICTIM, 10 + self.sent, 1))
                    self.sent += 1
        except BaseException as err:  # reported by the test
            self.error = err


@pytest.mark.processes
def test_a_forged_switch_is_refused_counted_and_changes_nothing_in_lockstep(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A forger puts switches on the victim's state key during a lock-step run: the
    victim refuses and counts each it takes, the report says so, and the trajectory and
    telemetry are the in-process run's bit for bit (the real compromise of robot 2
    happens in both)."""
    scenario = tmp_path / "six.toml"
    scenario.write_text(tomlwrite.dumps(SIX))
    endpoint = free_endpoint()
    out, ref = tmp_path / "forged", tmp_path / "inproc"
    forger = Forger(endpoint)
    forger.start()
    try:
        argv = ["run", str(scenario), "--out", str(out), "--record-every", "1"]
        assert cli.main([*argv, "--engine", "processes", "--listen", endpoint]) == 0
    finally:
        forger.done.set()
        forger.join(timeout=10)
    assert forger.error is None and forger.sent > 0
    report = capsys.readouterr().out
    assert "switches refused by the robots" in report and f"(robots [{VICTIM}])" in report
    ledger = json.loads((out / "ledger.json").read_text())
    refused = ledger["messages"]["robots_switches_refused"]
    assert 0 < refused[VICTIM] <= forger.sent
    assert [k for i, k in enumerate(refused) if i != VICTIM] == [0] * 5
    logs = {p.name: p.read_text() for p in (out / "processes").glob("agent-*.log")}
    text = "".join(logs.values())
    assert f"agent {VICTIM}: refused a switch to program 1" in text
    assert f"agent {VICTIM}: switched" not in text
    assert "agent 2: switched to program 1 (stubborn) at tick 10" in text  # the real one
    assert cli.main(["run", str(scenario), "--out", str(ref), "--record-every", "1"]) == 0
    a, b = load_trajectory(out), load_trajectory(ref)
    for key in ("x", "v", "telemetry"):
        assert np.array_equal(a[key], b[key]), key
    during, value = (a["t"] > 1.05) & (a["t"] < 1.95), a["telemetry"][:, :, 0]
    assert (value[during, 2] == 5.0).all() and (value[during, VICTIM] != 5.0).all()


@pytest.mark.processes
def test_a_compromise_switches_real_time_robots_and_back() -> None:
    """In real time the switch reaches the robot with its next states: robot 2 beacons
    and reports 5 while compromised, and its own value again after the restore."""
    result = fs.run(SIX, engine="processes", realtime=True, time_scale=1.0, figures=False)
    t, v = result.t, result.telemetry["value"]
    assert (v[(t >= 1.4) & (t < 1.9)][:, 2] == 5.0).all()
    assert (v[t >= 2.5][:, 2] != 5.0).all()
    assert (v[t < 0.9][:, 2] != 5.0).all()
    events = result.ledger["faults"]["events"]
    assert [(e["kind"], e["robots"]) for e in events] == [("compromise", [2]), ("restore", [2])]
    assert result.ledger["messages"]["switches_refused"] == 0


def test_real_time_and_deployments_take_compromises_of_the_image_s_controllers(
    tmp_path: Path,
) -> None:
    from fluidswarm.common.errors import ScenarioError
    from fluidswarm.orchestrator.deploy import folder
    from fluidswarm.orchestrator.deploy.image import DeployError
    from fluidswarm.orchestrator.emulation.realtime_robots import check_faults

    scn = fs.load_scenario(SIX)
    folder.check(scn)
    check_faults(scn, 1.0)
    restart = {**SIX, "faults": [{"kind": "restart", "at": 1.0, "robots": [2]}]}
    with pytest.raises(ScenarioError, match=r"kill and compromise faults .* not restart"):
        check_faults(fs.load_scenario(restart), 1.0)
    liar = tmp_path / "liar.py"
    liar.write_text(
        "from fluidswarm.agent.controllers.adversaries import Stubborn\n\n\n"
        "class Liar(Stubborn):\n    name = 'liar'\n"
    )
    own = {k: v for k, v in SIX["faults"][0].items() if k != "use"} | {"file": f"{liar}:Liar"}
    with pytest.raises(DeployError, match=r"faults\[0\]\.file: deploy copies only"):
        folder.check(fs.load_scenario({**SIX, "faults": [own]}))
