"""`fluidswarm deploy` end to end, with docker (docs/deploy.md): fig3 with 20 robot
containers converges, bit for bit as the in-process engine, and nothing of the compose
project is left; Ctrl-C mid-run also leaves nothing and keeps a partial record. Every
stack runs its router with per-deploy credentials and the run's ACL: a client without
them is refused. A robot container killed mid-run is noticed (liveliness) and the run
completes; so does a run whose router is restarted mid-run. Two routers linked
router-to-router with 20 robot containers split between them keep the in-process bits;
a real-time stack is watched live through its published router (--view); the impairment
override really drops packets inside the robot containers. A file controller (the
probe, which uses every part of the controller API) reaches the orchestrator and every
robot container, behind either of two routers, and keeps the in-process bits; a robot
container whose copy of the controller's file differs refuses its assignment, naming
both hashes, and the deploy fails and says so, leaving nothing. Deploy works from a
wheel installed in a fresh virtualenv, run from a folder that is neither the checkout
nor the installation, and writes into neither.

Without docker (the fast and processes tiers): `--mode` is engines.TIMINGS and the
orchestrator's options are EngineSpec's; the default --out is relative to the current
folder; the scenario folder holds a file controller's copy beside the scenario, and a
controller module the image lacks is refused before anything is built; the cache folder;
the image's fingerprint follows a checkout's files and the installed versions; a wheel
packed from an installed wheel is that wheel, file for file.

The docker tier (tests/conftest.py): skipped where no docker daemon answers, and never
installs one; `sudo bash docker/setup-host.sh` does (.ci/run calls it first, and fails if
a docker test is skipped). The first run builds the Debian base image and the project
image (docker/build-base.sh, docker/Dockerfile); later runs reuse them while the sources
are unchanged.
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import contextlib
import hashlib
import importlib.metadata
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
from deploying import (
    DEPLOY_TIMEOUT_S,
    DRIFT,
    FIG3_20,
    FIG3_20_SHORT,
    PROBE_CONTROLLER,
    ROBOTS,
    ROOT,
    SCENARIO,
    Deploying,
    assert_same_as_inproc,
    deploy_argv,
    docker_tier,
    record,
    write_drift,
)
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed

from fluidswarm.common.scenario import load_scenario
from fluidswarm.orchestrator import loading
from fluidswarm.orchestrator.commands import deploy as deploy_command
from fluidswarm.orchestrator.commands import run as run_command
from fluidswarm.orchestrator.deploy import folder, image
from fluidswarm.orchestrator.deploy.compose import PROJECT_LABEL, ROUTER, leftovers
from fluidswarm.orchestrator.engine_factory import TIMINGS, spec_from_args
from fluidswarm.orchestrator.lab.record import load_trajectory
from fluidswarm.orchestrator.view.frame import decode_frame


def project_of(output: str) -> str:
    found = re.search(r"deploy: project (fluidswarm-[0-9a-f]+)", output)
    assert found, output
    return found.group(1)


def deployed(argv: list[str]) -> tuple[int, str]:
    """Run a deploy command to its end: its exit status and its output (stdout, then
    stderr), after checking that it left no container, network or volume behind."""
    done = subprocess.run(argv, capture_output=True, text=True, timeout=DEPLOY_TIMEOUT_S)
    output = done.stdout + done.stderr
    assert_nothing_left(project_of(output))
    return done.returncode, output


def assert_nothing_left(project: str) -> None:
    for kind in ("container", "network", "volume"):
        assert leftovers(project, kind) == [], f"{kind}s of {project} left"
    for kind in ("network", "volume"):  # also by name, whatever their labels
        names = subprocess.run(
            ["docker", kind, "ls", "--format", "{{.Name}}"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.split()
        assert not [n for n in names if n.startswith(project)], f"{kind}s of {project} left"


PROBE = """
import zenoh
from fluidswarm.common import zenohconf


def attempt(**credentials):
    try:
        conf = zenohconf.client_config(["tcp/router:7447"], timeout_ms=3000, **credentials)
        session = zenoh.open(conf)
    except zenoh.ZError as err:
        return "refused " + str(err).split(".")[0]
    session.close()
    return "connected"


print("none:", attempt(user="", password=""))
print("wrong:", attempt(user="robot", password="wrong"))
print("env:", attempt())

import time
import numpy as np
from fluidswarm.common import messages, wire

RUN = "fig3_circle_obstacle"
rogue = messages.Control(0, 2, np.array([50.0, 50.0]), (1000.0,), 0, secret=bytes(range(16)))
with zenoh.open(zenohconf.client_config(["tcp/router:7447"], timeout_ms=3000)) as s:
    for _ in range(20):
        for slot in range(6):
            s.put(wire.state_key(RUN, slot), b"forged state")
        s.put(wire.control_key(RUN, 2), messages.encode_control(rogue))
        time.sleep(0.05)
print("forged: sent")
"""
"""Run inside a robot container: a session without credentials, one with a wrong
password, and one with the container's own (robot) credentials; then, with those, 20
rounds of a forged state for every slot and a control for slot 2 with a guessed
secret."""


async def watch(url: str, seconds: float) -> list[bytes | str]:
    """What a tab of the live view at `url` gets in `seconds` (or until it is closed)."""
    got: list[bytes | str] = []
    end = time.monotonic() + seconds
    async with connect(url) as ws:
        await ws.send(json.dumps({"type": "rate", "hz": 10}))
        with contextlib.suppress(TimeoutError, ConnectionClosed):
            while (left := end - time.monotonic()) > 0:
                got.append(await asyncio.wait_for(ws.recv(), left))
    return got


def containers(project: str, service: str) -> list[str]:
    """Ids of the running containers of one service of the compose project."""
    argv = ["docker", "ps", "-q", "--filter", f"label={PROJECT_LABEL}={project}"]
    argv += ["--filter", f"label=com.docker.compose.service={service}"]
    return subprocess.run(argv, capture_output=True, text=True, check=True).stdout.split()


SMALL = ["swarm.start.rows=2", "swarm.start.cols=3", "time.duration=40"]
"""6 robots, 4,000 ticks: long enough for what a test does to the stack mid-run."""
PROBED = [*SMALL[:-1], "time.duration=150"]
"""6 robots, 15,000 ticks: the probe of the access control takes ~12 s inside a robot
container (two refused sessions of up to 3 s each, then a second of forged messages),
and on a quiet machine 4,000 ticks of 6 robots run out before it (the container was
stopped under it)."""


@docker_tier
def test_fig3_with_20_robot_containers_converges_and_leaves_nothing(tmp_path: Path) -> None:
    out = tmp_path / "deploy"
    code, output = deployed(deploy_argv(out, ROBOTS, FIG3_20))
    assert code == 0, output
    assert "access control on" in output

    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["n_robots"] == ROBOTS
    assert metrics["in_band_fraction"] >= 0.9
    assert metrics["obstacle_penetrations"] == 0
    assert json.loads((out / "status.json").read_text())["state"] == "complete"
    messages = json.loads((out / "ledger.json").read_text())["messages"]
    assert messages["deadline_misses"] == 0
    assert sum(messages["robots_late_beacons"]) == 0
    assert re.search(r"tick [1-9]\d*/4000 ", output), output  # progress was shown

    assert_same_as_inproc(out, tmp_path / "inproc")


@docker_tier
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


@docker_tier
def test_anonymous_client_is_refused_and_a_killed_robot_container_is_noticed(
    tmp_path: Path,
) -> None:
    out = tmp_path / "deploy"
    run = Deploying(deploy_argv(out, 6, PROBED))
    try:
        project = run.wait_for(r"deploy: project (fluidswarm-[0-9a-f]+)").group(1)
        run.wait_for(r"tick [1-9]\d*/15000")
        agents = containers(project, "agent")
        assert len(agents) == 6
        probe = subprocess.run(
            ["docker", "exec", agents[0], "python3", "-c", PROBE],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert "none: refused" in probe.stdout, probe.stdout + probe.stderr
        assert "wrong: refused" in probe.stdout, probe.stdout + probe.stderr
        assert "env: connected" in probe.stdout, probe.stdout + probe.stderr  # reachable
        assert "forged: sent" in probe.stdout, probe.stdout + probe.stderr
        subprocess.run(["docker", "kill", agents[1]], check=True, capture_output=True)
        code = run.finish()
    finally:
        run.kill()
    assert_nothing_left(project)
    assert code == 0, run.output
    metrics, status, ledger = record(out)
    assert status["state"] == "complete"
    died = [e for e in ledger["faults"]["events"] if e["kind"] == "died"]
    assert len(died) == 1 and len(died[0]["robots"]) == 1, ledger["faults"]
    assert 0 < died[0]["tick"] < 15000
    assert ledger["faults"]["totals"]["alive_at_end"] == 5
    assert metrics["obstacle_penetrations"] == 0
    messages = ledger["messages"]
    # The forged states never reached a robot (the ACL drops them at the router: no
    # robot counted a malformed payload); the rogue controls were refused, never applied.
    assert sum(messages["robots_malformed"]) == 0, messages
    assert messages["robots_controls_refused"][2] >= 20, messages


@docker_tier
def test_router_restart_mid_run_is_survived(tmp_path: Path) -> None:
    out = tmp_path / "deploy"
    run = Deploying(deploy_argv(out, 6, SMALL))
    try:
        project = run.wait_for(r"deploy: project (fluidswarm-[0-9a-f]+)").group(1)
        run.wait_for(r"tick [1-9]\d*/4000")
        (router,) = containers(project, "router")
        subprocess.run(["docker", "restart", "-t", "1", router], check=True, capture_output=True)
        code = run.finish()
    finally:
        run.kill()
    assert_nothing_left(project)
    assert code == 0, run.output
    metrics, status, ledger = record(out)
    assert status["state"] == "complete"
    # Every robot's liveliness token vanished with the router and came back: none is dead,
    # and the record says they reconnected.
    assert ledger["faults"]["totals"]["alive_at_end"] == 6, ledger["faults"]
    assert ledger["messages"]["rejoins"] == 6, ledger["messages"]
    assert any(e["kind"] == "rejoined" for e in ledger["faults"]["events"])
    assert metrics["obstacle_penetrations"] == 0


@docker_tier
def test_two_linked_routers_with_20_robot_containers_keep_the_bits(tmp_path: Path) -> None:
    out = tmp_path / "deploy"
    code, output = deployed([*deploy_argv(out, ROBOTS, FIG3_20_SHORT), "--routers", "2"])
    assert code == 0, output
    assert "two linked routers, robots 10 + 10" in output
    metrics, status, ledger = record(out)
    assert status["state"] == "complete"
    assert metrics["n_robots"] == ROBOTS
    assert metrics["obstacle_penetrations"] == 0
    assert ledger["faults"]["totals"]["alive_at_end"] == ROBOTS
    assert ledger["messages"]["deadline_misses"] == 0
    assert sum(ledger["messages"]["robots_late_beacons"]) == 0  # ordering held across the link
    assert_same_as_inproc(out, tmp_path / "inproc", FIG3_20_SHORT)


@docker_tier
def test_impairment_drops_packets_inside_the_robot_containers(tmp_path: Path) -> None:
    out = tmp_path / "deploy"
    small = ["swarm.start.rows=2", "swarm.start.cols=2", "time.duration=10"]
    run = Deploying([*deploy_argv(out, 4, small), "--impair-loss", "0.02"])
    try:
        project = run.wait_for(r"deploy: project (fluidswarm-[0-9a-f]+)").group(1)
        run.wait_for(r"tick [1-9]\d*/1000")
        agent = containers(project, "agent")[0]
        rules = subprocess.run(
            ["docker", "exec", agent, "iptables", "-L", "-v", "-n", "-x"],
            capture_output=True,
            text=True,
            timeout=60,
        )
        code = run.finish()
    finally:
        run.kill()
    assert_nothing_left(project)
    assert code == 0, run.output
    drops = [line.split() for line in rules.stdout.splitlines() if "DROP" in line]
    assert len(drops) == 2, rules.stdout + rules.stderr  # INPUT and OUTPUT
    assert all("statistic" in line for line in rules.stdout.splitlines() if "DROP" in line)
    assert sum(int(d[0]) for d in drops) > 0, rules.stdout  # packets were really dropped
    assert record(out)[1]["state"] == "complete"


@docker_tier
def test_realtime_mode_runs_the_containers_on_the_wall_clock(tmp_path: Path) -> None:
    """--mode realtime: 6 anonymous robot containers get their slots and steer on their
    own loops; the physics keeps its schedule at time scale 0.5 (10 s in ~20 s)."""
    out = tmp_path / "deploy"
    argv = deploy_argv(out, 6, ["swarm.start.rows=2", "swarm.start.cols=3", "time.duration=10"])
    argv += ["--mode", "realtime", "--time-scale", "0.5", "--view", "0"]
    run = Deploying(argv)
    try:
        url = run.wait_for(r"deploy: view on (http://127\.0\.0\.1:\d+/) \(loopback only").group(1)
        got = asyncio.run(watch(url.replace("http", "ws") + "ws", seconds=30))
        code = run.finish()
    finally:
        run.kill()
    output = run.output
    assert_nothing_left(project_of(output))
    assert code == 0, output
    # The live view through the published router, as the viewer role: the scene, and
    # frames of the 6 robots with the real-time control age.
    scene = json.loads(got[0])
    assert scene["mode"] == "live" and scene["n"] == 6
    frames = [decode_frame(m, 6) for m in got if isinstance(m, bytes)]
    assert frames and any(f.control_age_ms is not None for f in frames), got[:3]
    metrics, status, ledger = record(out)
    assert status["state"] == "complete"
    assert "realtime: time scale 0.5" in output
    assert ledger["schedule"]["ticks"] == 1000
    traj = load_trajectory(out)
    assert np.abs(traj["x"][-1] - traj["x"][0]).max() > 1.0  # the robots steered themselves
    assert metrics["obstacle_penetrations"] == 0


PROBE_6 = [
    "swarm.start.rows=2",
    "swarm.start.cols=3",
    "time.duration=3",
    "sensing.range=1.5",
    "network.loss=0.1",
    f"controller.file={PROBE_CONTROLLER}",
    "controller.params.quiet=4",
]
"""The probe on fig3 with 6 robots for 300 ticks: sensing, a lossy radio, silent steps."""


@docker_tier
def test_a_file_controller_reaches_every_container_and_keeps_the_bits(tmp_path: Path) -> None:
    """The probe (a file outside the image, using the field, parameters, keyed draws,
    sensing and silent steps) copied into the scenario folder: the orchestrator and the
    robots behind both routers load the same copy, and the trajectory and telemetry are
    the in-process run's, bit for bit."""
    out = tmp_path / "deploy"
    code, output = deployed([*deploy_argv(out, 6, PROBE_6), "--routers", "2"])
    assert code == 0, output
    digest = hashlib.sha256(PROBE_CONTROLLER.read_bytes()).hexdigest()[:16]
    assert f'deploy: controller probe (file = "{PROBE_CONTROLLER}", sha256 {digest}...' in output
    assert "/scenario/probe_controller.py in the containers); a field service" in output
    _, status, ledger = record(out)
    assert status["state"] == "complete"
    assert ledger["faults"]["totals"]["alive_at_end"] == 6
    assert ledger["messages"]["deadline_misses"] == 0
    ran = load_scenario(out / "scenario.toml")  # as the orchestrator's container resolved it
    assert ran.controller.file == "/scenario/probe_controller.py"
    assert ran.controller.params["quiet"] == 4
    assert_same_as_inproc(out, tmp_path / "inproc", PROBE_6, robots=6)


COMPROMISED_6 = """
name = "compromised6"
seed = 3
[controller]
use = "consensus"
params = { epsilon = 0.1 }
[domain]
outer = [[0, 0], [10, 0], [10, 10], [0, 10]]
[swarm]
count = 6
start = { kind = "grid", origin = [3, 3], rows = 2, cols = 3 }
[control]
comm_range = 5.0
[time]
dt = 0.1
duration = 3.0
[[faults]]
kind = "compromise"
at = 1.0
until = 2.0
robots = [2]
use = "stubborn"
params = { value = 5.0 }
"""
"""Six consensus robots that all hear each other; robot 2 lies (stubborn 5) for 1 s."""


@docker_tier
def test_a_compromise_switches_a_robot_container_and_keeps_the_bits(tmp_path: Path) -> None:
    """The switch reaches the robot in its container (authenticated with its slot
    secret, over the ACL router): it lies from 1 s to 2 s, as in the in-process run, bit
    for bit, and nothing is refused."""
    scenario = tmp_path / "compromised6.toml"
    scenario.write_text(COMPROMISED_6)
    out = tmp_path / "deploy"
    code, output = deployed(deploy_argv(out, 6, [], scenario))
    assert code == 0, output
    _, status, ledger = record(out)
    assert status["state"] == "complete"
    events = [(e["kind"], e["tick"], e["robots"]) for e in ledger["faults"]["events"]]
    assert events == [("compromise", 10, [2]), ("restore", 20, [2])]
    assert ledger["messages"]["switches_refused"] == 0
    a = load_trajectory(out)
    t, value = a["t"], a["telemetry"][:, :, 0]
    assert (value[(t > 1.05) & (t < 1.95), 2] == 5.0).all() and (value[t > 2.05, 2] != 5.0).all()
    assert_same_as_inproc(out, tmp_path / "inproc", [], scenario, robots=6)


TAMPERED = """
import sys
from fluidswarm.orchestrator import cli
from fluidswarm.orchestrator.deploy import compose

OVERRIDE, ARGV = sys.argv[1], sys.argv[2:]


class Tampered(compose.ComposeProject):
    def __init__(self, name, env, files, scale):
        super().__init__(name, env, [*files, OVERRIDE], scale)


compose.ComposeProject = Tampered
sys.exit(cli.main(ARGV))
"""
"""`fluidswarm deploy` with one more compose override file (argv[1]) after its own."""


@docker_tier
def test_a_robot_whose_controller_file_differs_is_refused_and_the_deploy_fails(
    tmp_path: Path,
) -> None:
    """The robot containers see another scenario folder, whose drift.py has one more line:
    each refuses its assignment, naming its hash and the orchestrator's; the orchestrator
    fails the run with that reason, deploy fails and says so, and nothing is left."""
    scenario = write_drift(tmp_path / "scenario")
    theirs = tmp_path / "robots"
    theirs.mkdir()
    (theirs / "drift.py").write_text(DRIFT + "# the robots' copy\n")
    override = tmp_path / "robots.yaml"
    override.write_text(f"services:\n  agent:\n    volumes:\n      - {theirs}:/scenario:ro\n")
    out = tmp_path / "deploy"
    small = ["swarm.start.rows=1", "swarm.start.cols=2"]
    argv = deploy_argv(out, 2, small, scenario)
    assert argv[3] == "deploy"
    code, output = deployed([sys.executable, "-c", TAMPERED, str(override), *argv[3:]])
    assert code != 0, output
    assert "no field service (it uses no field)" in output
    mine = hashlib.sha256((theirs / "drift.py").read_bytes()).hexdigest()
    orchestrators = hashlib.sha256(DRIFT.encode()).hexdigest()
    assert "refused its assignment and exited" in output, output
    assert f"this robot's source has sha256 {mine}, the orchestrator's {orchestrators}" in output
    assert re.search(r"deploy: run failed: robot slot \d .*refused its assignment", output), output
    assert json.loads((out / "status.json").read_text())["state"] == "failed"


# ------------------------------------------------------------------ from what is installed


def test_deploy_modes_are_the_engine_timings() -> None:
    parser = argparse.ArgumentParser()
    deploy_command.configure(parser)
    (mode,) = [a for a in parser._actions if a.dest == "mode"]
    assert tuple(mode.choices) == TIMINGS
    assert parser.parse_args(["s.toml", "--robots", "3"]).mode == "lockstep"


@pytest.mark.parametrize(
    "given",
    [
        [],
        ["--deadline", "20"],
        ["--mode", "realtime"],
        ["--mode", "realtime", "--time-scale", "0.5"],
    ],
)
def test_the_orchestrator_gets_the_engine_spec_of_its_mode(given: list[str]) -> None:
    """The options the orchestrator container runs with are EngineSpec's, and `fluidswarm
    run` reads them back as that spec: processes, the stack's router, robots and field
    service started elsewhere."""
    parser = argparse.ArgumentParser()
    deploy_command.configure(parser)
    args = parser.parse_args(["s.toml", "--robots", "3", *given])
    spec = deploy_command.engine_spec(args)
    assert spec.engine == "processes" and spec.timing == args.mode
    assert spec.connect == (ROUTER,)
    assert not spec.spawn_robots and not spec.spawn_fieldsvc
    options = deploy_command.orchestrator_options(args)
    assert options == [*spec.argv(), "--quiet"]

    run = argparse.ArgumentParser()
    run_command.configure(run)
    # What docker/compose.yaml puts before FS_ARGS.
    ran = run.parse_args(["/scenario/s.toml", "--out", "/record/run", "--set", "a=1", *options])
    assert spec_from_args(ran) == spec
    assert ran.quiet


def test_the_record_goes_to_runs_in_the_current_folder_by_default() -> None:
    scn = load_scenario(SCENARIO)
    assert deploy_command.default_out(scn) == Path("runs") / "deploy-fig3_circle_obstacle"


def test_the_scenario_folder_has_a_file_controller_beside_the_scenario(tmp_path: Path) -> None:
    """Deploy's scenario folder: the resolved scenario naming the controller's copy by its
    name (the containers resolve it to /scenario/drift.py), the copy with the original's
    bytes; a shipped controller is in the image (nothing copied), and a controller module
    of another package is refused before anything is built."""
    scn = loading.load(write_drift(tmp_path / "mine"), {"swarm.count": 6})
    for name in ("staged", "consensus", "probe"):
        (tmp_path / name).mkdir()
    staged = folder.write(scn, tmp_path / "staged")
    assert sorted(p.name for p in staged.path.iterdir()) == ["drift.py", "scenario.toml"]
    assert staged.controller is not None and staged.controller.read_text() == DRIFT
    assert not staged.uses_field and staged.name == "Drift"
    assert "drift.py in the containers); no field service" in staged.describe()
    assert load_scenario(staged.scenario).controller.file == "drift.py"
    again = loading.load(staged.scenario)  # as the orchestrator's container loads it
    assert again.controller.file == str(staged.controller)
    assert again.controller.params == scn.controller.params == {"gain": 0.3}

    shipped = folder.write(loading.load("consensus_grid"), tmp_path / "consensus")
    assert shipped.controller is None and not shipped.uses_field
    assert shipped.describe().startswith('controller consensus (use = "consensus", shipped)')
    probe = load_scenario_with(f"controller.file={PROBE_CONTROLLER}")
    field = folder.write(probe, tmp_path / "probe")
    assert field.uses_field and field.controller and field.controller.name == PROBE_CONTROLLER.name
    with pytest.raises(image.DeployError, match="not the module probe_controller; name"):
        folder.check(load_scenario_with("controller.use=probe_controller:Probe"))


def load_scenario_with(override: str) -> object:
    """fig3 resolved with one --set (tests/support/ is on sys.path: probe_controller imports)."""
    key, _, value = override.partition("=")
    return loading.load(SCENARIO, {key: value})


def test_the_cache_folder_is_outside_the_package(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(image.CACHE_ENV, raising=False)
    assert image.cache_dir() == Path.home() / ".cache" / "fluidswarm" / "docker"
    monkeypatch.setenv(image.CACHE_ENV, "/somewhere/else")
    assert image.cache_dir() == Path("/somewhere/else")


def copy_installation(installation: image.Installation, dest: Path) -> Path:
    for name in installation.files:
        (dest / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(installation.where / name, dest / name)
    return dest


def test_the_image_of_a_checkout_follows_its_files(tmp_path: Path) -> None:
    here = image.Installation.current()
    assert here.checkout and here.where == ROOT  # the tests run from the checkout
    assert "pyproject.toml" in here.files and "docker/Dockerfile" in here.files
    assert "orchestrator/deploy/image.py" in here.files
    assert "scenarios/fig3_circle_obstacle.toml" in here.files
    assert not [f for f in here.files if f.startswith("tests/") or "__pycache__" in f]

    copy = image.Installation.of_checkout(copy_installation(here, tmp_path / "a"), here.dist)
    assert copy.files == here.files
    assert copy.fingerprint("pins", "base") == here.fingerprint("pins", "base")  # not its place
    assert copy.fingerprint("pins", "base") != here.fingerprint("pins", "other base")
    assert copy.fingerprint("pins", "base") != here.fingerprint("other pins", "base")

    (copy.where / "agent" / "__pycache__").mkdir(exist_ok=True)
    (copy.where / "agent" / "__pycache__" / "law.cpython-311.pyc").write_bytes(b"x")
    (copy.where / "docker" / "wheels").mkdir()
    (copy.where / "docker" / "wheels" / "old-1.0-py3-none-any.whl").write_bytes(b"x")
    again = image.Installation.of_checkout(copy.where, here.dist)
    assert again.fingerprint("pins", "base") == here.fingerprint("pins", "base")

    law = copy.where / "agent" / "runtime.py"
    law.write_text(law.read_text() + "\n# changed\n")
    changed = image.Installation.of_checkout(copy.where, here.dist)
    assert changed.fingerprint("pins", "base") != here.fingerprint("pins", "base")


def test_the_image_pins_what_is_installed() -> None:
    pinned = dict(p.split("==") for p in image.pins(importlib.metadata.distribution("fluidswarm")))
    for name in ("numpy", "scipy", "eclipse-zenoh", "pydantic", "pydantic-core", "matplotlib"):
        assert pinned[name] == importlib.metadata.version(name)  # direct and indirect
    assert "fluidswarm" not in pinned
    assert "pytest" not in pinned and "ruff" not in pinned  # the `test` extra is not needed


@pytest.fixture(scope="module")
def checkout_wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A wheel of this checkout, made the way deploy makes one (from a copy of it)."""
    build = tmp_path_factory.mktemp("wheel")
    return image.Installation.current().make_wheel(build / "dist", build / "src")


def wheel_members(wheel: Path) -> dict[str, bytes]:
    with zipfile.ZipFile(wheel) as z:
        return {name: z.read(name) for name in z.namelist()}


@pytest.mark.processes
def test_an_installed_wheel_is_packed_again_file_for_file(
    checkout_wheel: Path, tmp_path: Path
) -> None:
    """What deploy packs from an installed wheel is that wheel: the same files, the same
    metadata and entry point, with a RECORD that matches; and packing is repeatable."""
    site = tmp_path / "site"
    pip = [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-compile"]
    pip += ["--disable-pip-version-check", "--target", str(site), str(checkout_wheel)]
    subprocess.run(pip, check=True, timeout=600)
    (info,) = site.glob("fluidswarm-*.dist-info")
    installed = image.Installation.of_wheel(importlib.metadata.PathDistribution(info))
    assert installed.where == site.resolve() and not installed.checkout
    packed = image.pack_wheel(installed.where, installed.files, tmp_path / "packed")
    assert packed.name == checkout_wheel.name

    original, repacked = wheel_members(checkout_wheel), wheel_members(packed)
    record = f"{info.name}/RECORD"
    assert set(original) == set(repacked)
    assert all(original[n] == repacked[n] for n in original if n != record)
    assert f"{info.name}/entry_points.txt" in repacked
    assert "fluidswarm/docker/Dockerfile" in repacked
    assert "fluidswarm/docker/.dockerignore" in repacked
    for line in repacked[record].decode().splitlines():
        name, digest, size = line.split(",")
        if name != record:
            data = repacked[name]
            expected = base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=")
            assert digest == f"sha256={expected.decode()}" and int(size) == len(data)
    again = image.pack_wheel(installed.where, installed.files, tmp_path / "again")
    assert again.read_bytes() == packed.read_bytes()


def snapshot(folder: Path, skip: tuple[str, ...] = ()) -> dict[str, tuple[int, int]]:
    """Every file under `folder`: (size, mtime in ns)."""
    found = {}
    for path in folder.rglob("*"):
        relative = path.relative_to(folder)
        if path.is_file() and not (relative.parts and relative.parts[0] in skip):
            stat = path.stat()
            found[relative.as_posix()] = (stat.st_size, stat.st_mtime_ns)
    return found


INSTALLED_TAG = """
from fluidswarm.orchestrator.deploy import image
here = image.Installation.current()
print(image.image_tag(here, image.pins(here.dist), image.image_id(image.LOCAL_BASE)))
"""
"""Run by the fresh virtualenv's python: the image tag of its installation."""


@docker_tier
def test_deploy_works_from_an_installed_wheel_in_another_folder(
    checkout_wheel: Path, tmp_path: Path
) -> None:
    """`pip install` of the wheel into a fresh virtualenv, then `fluidswarm deploy` from a
    folder that is neither the checkout nor the installation: it builds its image from
    the installed files, in the cache folder, writes the record to --out relative to the
    current folder, and writes nothing into the installed package or the checkout."""
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=300)
    python = venv / "bin" / "python"
    pip = [str(python), "-m", "pip", "install", "-q", "--disable-pip-version-check"]
    wheels = image.cache_dir() / "wheels"  # dependency wheels of earlier builds, if any
    subprocess.run(
        [*pip, "--find-links", str(wheels), str(checkout_wheel)], check=True, timeout=1200
    )
    where = subprocess.run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    site = Path(where).resolve()
    scenario = subprocess.run(
        [str(python), "-c", SHIPPED_SCENARIO],
        capture_output=True,
        text=True,
        check=True,
        cwd=tmp_path,
    ).stdout.strip()
    assert Path(scenario).is_relative_to(site)  # the installed package data, not the checkout

    package_before = snapshot(site / "fluidswarm")
    checkout_before = snapshot(ROOT, skip=(".pytest_cache",))
    work = tmp_path / "work"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    argv = [str(venv / "bin" / "fluidswarm"), "deploy", scenario, "--robots", "4"]
    argv += ["--set", "time.duration=1", "--out", "record"]
    done = subprocess.run(
        argv, cwd=work, env=env, capture_output=True, text=True, timeout=DEPLOY_TIMEOUT_S
    )
    output = done.stdout + done.stderr
    built = re.search(r"deploy: building (fluidswarm:src-[0-9a-f]+) on ", output)
    try:
        assert_nothing_left(project_of(output))
        assert done.returncode == 0, output
        assert f"making a wheel of the installed wheel at {site}" in output, output
        assert built, output  # its own image: a wheel installation is not the checkout

        metrics, status, ledger = record(work / "record")
        assert status["state"] == "complete"
        assert metrics["n_robots"] == 4
        assert ledger["faults"]["totals"]["alive_at_end"] == 4
        assert len(load_trajectory(work / "record")["t"]) == 11  # 100 ticks, every 10th + 0
        assert sorted(p.name for p in work.iterdir()) == ["record"]  # no runs/ or other file

        assert snapshot(site / "fluidswarm") == package_before
        assert snapshot(ROOT, skip=(".pytest_cache",)) == checkout_before
        assert not list(image.cache_dir().glob("build-*"))  # the build context is gone

        labels = subprocess.run(
            ["docker", "image", "inspect", "-f", "{{json .Config.Labels}}", built.group(1)],
            capture_output=True,
            text=True,
            check=True,
        ).stdout
        assert json.loads(labels)[image.INSTALLATION_LABEL] == str(site)

        # The tag follows the installed files: the same now, another after a change.
        tag = [str(python), "-c", INSTALLED_TAG]
        now = subprocess.run(tag, capture_output=True, text=True, check=True, cwd=work)
        assert now.stdout.strip() == built.group(1)
        module = site / "fluidswarm" / "agent" / "controller.py"
        module.write_text(module.read_text() + "\n# changed\n")
        later = subprocess.run(tag, capture_output=True, text=True, check=True, cwd=work)
        assert later.stdout.strip().startswith("fluidswarm:src-")
        assert later.stdout.strip() != built.group(1)
    finally:
        if built:  # this virtualenv's image: no later deploy will use it
            subprocess.run(["docker", "image", "rm", built.group(1)], capture_output=True)


SHIPPED_SCENARIO = "from fluidswarm import scenarios; print(scenarios.path('fig3_circle_obstacle'))"
"""Run by the fresh virtualenv's python: the shipped scenario's file in the installation."""


def test_a_python_other_than_the_base_images_is_refused_before_building() -> None:
    image.check_python(image.LOCAL_BASE, image.LOCAL_BASE_PYTHON)
    with pytest.raises(image.DeployError, match=r"Python 3\.12.*is 3\.11"):
        image.check_python(image.LOCAL_BASE, (3, 12))
    image.check_python("python:3.12-slim", (3, 12))  # another base: its Python is not known
