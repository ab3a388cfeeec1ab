"""The robot process (agent/): lean (no scenario model, geometry, FEM or plotting), it
refuses an assignment of a format it does not know and the orchestrator says which
robot, and a malformed or misplaced field tile is counted and asked again, never used."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
from array import array

import pytest
import zenoh
from loopback import free_endpoint

from fluidswarm.agent.transport import LOCKSTEP, Transport
from fluidswarm.common import fieldtile, messages, robotconfig, wire, zenohconf
from fluidswarm.common.scenario import load_scenario
from fluidswarm.orchestrator import cli
from fluidswarm.orchestrator.loading import robot_config
from fluidswarm.scenarios import path as shipped

HEAVY = ("scipy", "shapely", "pydantic", "skfem", "matplotlib", "triangle", "tomli_w", "tqdm")
"""What a robot process must never load: the scenario model, geometry, FEM, plotting."""
SCENARIO = shipped("fig3_circle_obstacle")


@pytest.mark.processes
def test_the_robot_entry_point_loads_nothing_heavy() -> None:
    """`fluidswarm agent` as its console script starts it: cli, then agent.process."""
    code = (
        "import json, sys\n"
        "from fluidswarm.orchestrator import cli\n"
        "sys.argv = ['fluidswarm', 'agent', '--help']\n"
        "try:\n"
        "    cli.main()\n"
        "except SystemExit:\n"
        "    pass\n"
        "import fluidswarm.agent.process\n"
        "from fluidswarm.agent import controllers\n"
        "for name in controllers.SHIPPED:\n"  # what a robot loads of each shipped controller
        "    controllers.load(controllers.Spec(name))\n"
        "print(json.dumps(sorted(sys.modules)))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    loaded = {m.split(".")[0] for m in json.loads(out.stdout.strip().splitlines()[-1])}
    assert "zenoh" in loaded and "msgpack" in loaded
    # Not even numpy: ~7 MB and ~60 ms of CPU per robot process (agent/controllers/sph_law.py);
    # a shipped controller's batch twin and metrics load numpy only where they run.
    assert not loaded & {*HEAVY, "numpy"}, sorted(loaded & {*HEAVY, "numpy"})


ROBOT_SIDE_OF_THE_CLI = {
    "fluidswarm.orchestrator",
    "fluidswarm.orchestrator.cli",
    "fluidswarm.orchestrator.commands",
    "fluidswarm.orchestrator.commands.agent",
}
"""All of the orchestrator a robot process loads: the command line and its agent command."""


@pytest.mark.processes
@pytest.mark.parametrize(
    "code",
    [
        "from fluidswarm.orchestrator import cli\n"
        "try:\n"
        "    cli.main(['agent', '--help'])\n"
        "except SystemExit:\n"
        "    pass\n",
        "import fluidswarm.orchestrator.commands.agent\n",
    ],
    ids=["agent --help", "import commands.agent"],
)
def test_the_agent_command_loads_only_robot_code(code: str) -> None:
    """`fluidswarm agent --help`, and the agent command's module (orchestrator/commands/
    agent.py), load the robot's code and the command line only: no numpy, no scenario
    model, geometry, FEM or plotting, no engine, no field service."""
    out = subprocess.run(
        [sys.executable, "-c", f"import json, sys\n{code}print(json.dumps(sorted(sys.modules)))"],
        capture_output=True,
        text=True,
        check=True,
    )
    modules = set(json.loads(out.stdout.strip().splitlines()[-1]))
    loaded = {m.split(".")[0] for m in modules}
    assert not loaded & {*HEAVY, "numpy"}, sorted(loaded & {*HEAVY, "numpy"})
    ours = {m for m in modules if m.startswith("fluidswarm.")}
    robot = {m for m in ours if m.split(".")[1] in ("agent", "common")}
    assert ours - robot <= ROBOT_SIDE_OF_THE_CLI, sorted(ours - robot - ROBOT_SIDE_OF_THE_CLI)
    assert "fluidswarm.orchestrator.commands.agent" in ours
    assert "fluidswarm.agent.process" in robot  # the robot's own command line, handed on


@pytest.mark.processes
def test_a_robot_refuses_an_assignment_format_it_does_not_know(
    tmp_path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(messages, "CONFIG_FORMAT", 99)  # this orchestrator speaks format 99
    argv = ["run", str(SCENARIO), "--out", str(tmp_path), "--engine", "processes", "--quiet"]
    argv += ["--set", "swarm.count=2", "--set", "swarm.start.rows=1", "--set", "swarm.start.cols=2"]
    assert cli.main(argv) != 0
    err = capsys.readouterr().err
    assert "refused its assignment" in err and "robot slot" in err
    assert f"format 99, this robot knows format {robotconfig.CONFIG_FORMAT}" in err
    logs = " ".join(p.read_text() for p in (tmp_path / "processes").glob("agent-*.log"))
    assert "refusing the assignment" in logs


@pytest.mark.processes
@pytest.mark.parametrize("reply", ["misplaced", "garbage"])
def test_a_bad_tile_is_counted_and_asked_again_never_used(reply: str) -> None:
    """A field service that answers tile requests with another place's tile (or with
    garbage): the robot's transport asks again (all its attempts), counts each as
    malformed, and returns no tile."""
    scn = load_scenario(SCENARIO)
    config = robot_config(scn)
    endpoint = free_endpoint()
    frame = fieldtile.GridFrame(-0.1, -0.1, 0.05, 805, 805)
    wrong = fieldtile.Tile(frame, 5, 5, *frame.tile_cells(5, 5), array("d"), array("b"), 1e-9, {})
    asked = []
    with zenoh.open(zenohconf.router_config([endpoint])) as router:
        queries = router.declare_queryable(
            wire.field_key("t"), zenoh.handlers.FifoChannel(64), complete=True
        )

        def serve() -> None:
            while (query := queries.handler.recv()) is not None:
                with query:
                    asked.append(1)
                    body = fieldtile.encode_tile(wrong) if reply == "misplaced" else b"\x93\x01"
                    query.reply(query.key_expr, body)
                if len(asked) >= LOCKSTEP.query_attempts:
                    return

        server = threading.Thread(target=serve, daemon=True)
        server.start()
        with zenoh.open(zenohconf.client_config([endpoint])) as session:
            transport = Transport(session, "t", 0, config, LOCKSTEP)
            assert transport.field_tile(30.0, 20.0) is None
            assert transport.counts.malformed == LOCKSTEP.query_attempts
            assert "malformed reply" in transport.problem
        server.join(timeout=10)
    assert len(asked) == LOCKSTEP.query_attempts
