"""`fluidswarm deploy`: run a scenario as containers (docker/compose.yaml, docs/deploy.md).

    fluidswarm deploy scenarios/fig3_circle_obstacle.toml --robots 20 --out runs/fig3-docker

One container per robot (anonymous replicas of the `agent` service, slots given by the
orchestrator when they join), one for the field service, one for the orchestrator and
one zenoh router, on a compose project of their own; the router authenticates every
session with credentials made for this deploy (one per role) and enforces the run's ACL.
`--routers 2` adds a second, linked router with half the robots behind it
(docker/compose.two-routers.yaml); `--impair-loss P` drops packets inside the robot
containers (docker/compose.impair.yaml). The docker files are package data
(`fluidswarm.docker`), so deploy works from any folder, checkout or not. The command:
1. builds what is missing, never pulling: the local Debian base (docker/build-base.sh)
   unless --base-image names another local one, and the image of the installed
   fluidswarm, fluidswarm:src-<hash of the installation>, from wheels made in the cache
   folder (orchestrator/deploy/image.py);
2. writes the resolved scenario (--set overrides, --robots) to a temporary directory
   mounted read-only, and brings the stack up with `--scale agent=N`; the
   orchestrator's engine options are EngineSpec's (orchestrator/engine_factory.py);
3. shows progress (the orchestrator's log and the last recorded tick) until the
   orchestrator exits, then copies the run record out of its volume to --out (default
   runs/deploy-NAME in the current folder);
4. brings the project down (`down -v --remove-orphans`) and removes whatever of it is
   left, so no container, network or volume remains; also on Ctrl-C or SIGTERM, which
   first stop the orchestrator so the partial record is copied out too.
With --swarm the same services run as a Docker Swarm stack instead
(orchestrator/deploy/swarm.py, docs/scale.md); the steps are the same.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import secrets
import socket
import sys
import tempfile
from pathlib import Path

from fluidswarm.common.scenario import Scenario, ScenarioError
from fluidswarm.docker import FOLDER as DOCKER_DIR
from fluidswarm.orchestrator.commands import run as run_command
from fluidswarm.orchestrator.commands.options import SCENARIO_HELP, add_scenario_options, resolve
from fluidswarm.orchestrator.deploy import compose, folder, hostenv, swarm
from fluidswarm.orchestrator.deploy.container import OrchestratorContainer
from fluidswarm.orchestrator.deploy.image import LOCAL_BASE, DeployError, ensure_image, run
from fluidswarm.orchestrator.engine_factory import (
    DEFAULT_DEADLINE_S,
    DEFAULT_TIME_SCALE,
    TIMINGS,
    EngineSpec,
    time_scale,
)
from fluidswarm.orchestrator.lab.record import read_status
from fluidswarm.orchestrator.supervision import ignoring_signals, sigterm_interrupts
from fluidswarm.orchestrator.view.address import add_view_options


def configure(parser: argparse.ArgumentParser) -> None:
    parser.epilog = (
        "Faults in a deployment: a kill stops the robot's container; a restart is not "
        "applied (the robot stays dead); a field_outage is refused at start; a compromise "
        "switches the robot's program in its container; in --mode realtime only kill and "
        "compromise faults and [failure]. --impair-loss delays "
        "messages, it does not lose them. Linked routers and --swarm are measured on one host only "
        "(docs/deploy.md, docs/scale.md)."
    )
    parser.add_argument("scenario", type=Path, help=SCENARIO_HELP)
    parser.add_argument(
        "--robots", type=int, required=True, metavar="N", help="robot containers (swarm.count)"
    )
    parser.add_argument(
        "--mode",
        choices=TIMINGS,
        default="lockstep",
        help="how the robots run (default lockstep: the in-process trajectory bits; realtime: "
        "physics on the wall clock, robots on their own loops)",
    )
    parser.add_argument(
        "--time-scale",
        type=time_scale,
        metavar="S|auto",
        help="--mode realtime: simulated seconds per wall second, as for fluidswarm run "
        f"--realtime (default {DEFAULT_TIME_SCALE:g})",
    )
    parser.add_argument(
        "--out",
        type=Path,
        help="where the run record is copied (default runs/deploy-NAME in the current folder, "
        "NAME the scenario's name)",
    )
    add_scenario_options(parser, "time.duration=40")
    parser.add_argument(
        "--deadline",
        type=float,
        default=DEFAULT_DEADLINE_S,
        metavar="S",
        help=f"lock-step control deadline, as for fluidswarm run (default {DEFAULT_DEADLINE_S:g})",
    )
    parser.add_argument(
        "--routers",
        type=int,
        choices=(1, 2),
        default=1,
        help="zenoh routers: 2 links a second router on a network of its own and puts half "
        "the robots behind it (docker/compose.two-routers.yaml)",
    )
    parser.add_argument(
        "--impair-loss",
        type=float,
        metavar="P",
        help="drop each packet in and out of every robot container with probability P "
        "(iptables in its network namespace, docker/compose.impair.yaml; one router only). "
        "zenoh's TCP links retransmit what is dropped, so this delays messages (by 200 ms "
        "or more), it loses none: the radio's loss is network.loss",
    )
    parser.add_argument(
        "--base-image",
        default=LOCAL_BASE,
        metavar="IMAGE",
        help=f"base of the image: a local image, never pulled (default {LOCAL_BASE}, built "
        "by docker/build-base.sh if missing); e.g. python:3.11-slim where a registry exists "
        "and it has been pulled",
    )
    parser.add_argument(
        "--timeout",
        type=float,
        default=3600.0,
        metavar="S",
        help="wall seconds the run may take before it is stopped (default 3600)",
    )
    parser.add_argument(
        "--swarm",
        action="store_true",
        help="deploy as a Docker Swarm stack on the swarm this host manages (robots placed "
        "by the swarm's scheduler, a router per node; docs/scale.md) instead of a compose "
        "project on this host",
    )
    add_view_options(parser, "the router is published on this host's loopback and a viewer "
                     "attaches to it (docker/compose.view.yaml)")  # fmt: skip


def main(args: argparse.Namespace) -> int:
    try:
        return deploy(args)
    except DeployError as err:
        print(f"fluidswarm deploy: {err}", file=sys.stderr)
        return 1


def deploy(args: argparse.Namespace) -> int:
    """Build, up, wait, copy out, down (module docstring); the orchestrator's exit code."""
    if isinstance(sys.stdout, io.TextIOWrapper):
        sys.stdout.reconfigure(line_buffering=True)  # progress shows at once, also in a pipe
    if args.robots < 1:
        raise ScenarioError(f"--robots must be >= 1, got {args.robots}")
    if args.time_scale is not None and args.mode != "realtime":
        raise ScenarioError("--time-scale is for --mode realtime")
    if args.impair_loss is not None and not 0.0 <= args.impair_loss < 1.0:
        raise ScenarioError(f"--impair-loss must be in [0, 1), got {args.impair_loss:g}")
    if args.routers == 2 and args.robots < 2:
        raise ScenarioError("--routers 2 needs at least 2 robots (one behind each router)")
    if args.impair_loss is not None and args.routers != 1:
        raise ScenarioError("--impair-loss works with one router only (agent_b is not impaired)")
    if args.swarm and args.routers != 1:
        raise ScenarioError("--routers 2 is for compose: with --swarm every node has a router")
    if args.swarm and args.impair_loss is not None:
        raise ScenarioError("--impair-loss is for compose (swarm services get no NET_ADMIN)")
    if args.swarm and args.view is not None:
        raise ScenarioError(
            "--view is for compose: a swarm publishes ports on every interface, never on "
            "loopback only; attach from a node with `fluidswarm view --connect`"
        )
    scn = resolve(args, args.mode == "realtime", **{"swarm.count": args.robots})
    out = args.out or default_out(scn)
    folder.check(scn)  # the containers can load its controller: said before building
    manager = swarm.manager_node() if args.swarm else ""  # before anything is built
    image = ensure_image(args.base_image)
    name = f"fluidswarm-{secrets.token_hex(4)}"
    with tempfile.TemporaryDirectory(prefix="fluidswarm-deploy-") as tmp:
        scenario_dir = Path(tmp) / "scenario"
        scenario_dir.mkdir(mode=0o755)
        staged = folder.write(scn, scenario_dir)
        credentials = make_credentials(Path(tmp) / "credentials")
        env = os.environ | {
            "FS_IMAGE": image,
            "FS_CREDENTIALS": str(credentials),
            "FS_SCENARIO_DIR": str(scenario_dir),
            "FS_SCENARIO": staged.scenario.name,
            "FS_ROBOTS": str(args.robots),
            "FS_RUN": scn.name,
            "FS_ARGS": " ".join(orchestrator_options(args)),
        }
        view = None
        inherit = hostenv.inherited()  # the host's OpenBLAS kernels: the same field bits
        if args.swarm:
            config = swarm.stack_config(
                swarm.load_compose(compose.COMPOSE_FILE),
                robots=args.robots,
                manager=manager,
                credentials=credentials,
                scenario=staged.scenario,
                controller=staged.controller,
                field=staged.uses_field,
                inherit=inherit,
            )
            deployment: compose.ComposeProject | swarm.SwarmStack = swarm.SwarmStack(
                name, env, config, Path(tmp)
            )
            what = f"stack {name} (docker swarm)"
        else:
            files, scale = [compose.COMPOSE_FILE], {"agent": args.robots}
            if args.routers == 2:
                files.append(compose.TWO_ROUTERS_FILE)
                scale = {"agent": args.robots // 2, "agent_b": args.robots - args.robots // 2}
            if not staged.uses_field:
                scale["fieldsvc"] = 0  # a controller without the field: no field service
            if args.impair_loss is not None:
                files.append(compose.IMPAIR_FILE)
                env["FS_IMPAIR_LOSS"] = f"{args.impair_loss:g}"
            if args.view is not None:
                from fluidswarm.orchestrator.view.remote import BackgroundView  # zenoh, websockets

                files.append(compose.VIEW_FILE)
                env["FS_VIEW_ROUTER_PORT"] = str(free_loopback_port())
                view = BackgroundView(
                    f"tcp/127.0.0.1:{env['FS_VIEW_ROUTER_PORT']}", scn.name, args.view_host,
                    args.view, role_credentials(credentials, "viewer"),
                    lambda line: print(f"deploy: {line}", flush=True),
                )  # fmt: skip
            inherited = hostenv.override_file(hostenv.services_of(files), inherit, Path(tmp))
            if inherited is not None:
                files.append(inherited)
            deployment = compose.ComposeProject(name, env, files, scale)
            what = f"project {name}"
        orchestrator: OrchestratorContainer | None = None
        copied = False
        with sigterm_interrupts():
            try:
                print(
                    f"deploy: {what}: {args.robots} robots, image {image}, "
                    f"access control on (run {scn.name}, one credential per role)"
                )
                print(f"deploy: {staged.describe()}")
                if inherit:
                    shown = ", ".join(f"{k}={v}" for k, v in inherit.items())
                    print(f"deploy: every container gets this host's {shown} (the same kernels)")
                if args.routers == 2:
                    print(
                        f"deploy: two linked routers, robots {scale['agent']} + {scale['agent_b']}"
                    )
                if args.impair_loss is not None:
                    print(f"deploy: robot containers drop packets with p = {args.impair_loss:g}")
                orchestrator = deployment.up()
                if view is not None:
                    view.start()
                code = orchestrator.wait(scn.ticks, args.timeout)
            except KeyboardInterrupt:
                print("\ndeploy: interrupted: stopping the run", file=sys.stderr)
                code = 130
            finally:
                with ignoring_signals():
                    if view is not None:
                        view.stop()
                    if orchestrator is not None:
                        orchestrator.stop()
                        copied = orchestrator.copy_record(out)
                    if isinstance(deployment, swarm.SwarmStack):
                        print(deployment.robot_report())
                    deployment.down()
    if copied and orchestrator is not None:
        with contextlib.suppress(OSError):  # what it logged after the last poll
            orchestrator.show_log((out / "log.txt").read_text())
        print(f"deploy: run record in {out}")
        print(summary_text(out, scn, staged.headline))
        status = read_status(out)
        if status.get("state", "complete") != "complete":  # why, in the orchestrator's words
            reason = f": {status['reason']}" if status.get("reason") else ""
            print(f"deploy: run {status['state']}{reason}", file=sys.stderr)
    return code


def default_out(scn: Scenario) -> Path:
    """Where the record goes without --out: runs/deploy-NAME, relative to the current folder."""
    return Path("runs") / f"deploy-{scn.name}"


def engine_spec(args: argparse.Namespace) -> EngineSpec:
    """The orchestrator container's engine: processes, lock-step or real time, a client of
    the stack's router, the robots and the field service in containers of their own."""
    return EngineSpec(
        engine="processes",
        timing=args.mode,
        time_scale=DEFAULT_TIME_SCALE if args.time_scale is None else args.time_scale,
        deadline=args.deadline,
        connect=(compose.ROUTER,),
        spawn_robots=False,
        spawn_fieldsvc=False,
    )


def orchestrator_options(args: argparse.Namespace) -> list[str]:
    """The orchestrator's `fluidswarm run` options after the scenario, --out, swarm.count
    and name that docker/compose.yaml gives it (FS_ARGS, split on spaces there)."""
    options = [*engine_spec(args).argv(), "--quiet"]
    if args.allow_unstable:  # the orchestrator checks the resolved scenario again
        options.append("--allow-unstable")
    if any(" " in o or not o for o in options):
        raise DeployError(f"an orchestrator option has a space, FS_ARGS cannot carry it: {options}")
    return options


def free_loopback_port() -> int:
    """A TCP port of 127.0.0.1 free right now (the published router port of --view)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def role_credentials(directory: Path, role: str) -> tuple[str, str]:
    """The user and password of `role` in make_credentials' env files."""
    values = dict(
        line.split("=", 1) for line in (directory / f"{role}.env").read_text().splitlines() if line
    )
    return values["FLUIDSWARM_USER"], values["FLUIDSWARM_PASSWORD"]


def make_credentials(directory: Path) -> Path:
    """Fresh per-role credentials for this deploy only (docker/make-credentials.sh):
    users.txt for the router, one env file per role. They live in the deploy's temporary
    directory, apart from the mounted scenario, and are removed with it."""
    run(["sh", str(DOCKER_DIR / "make-credentials.sh"), str(directory)])
    return directory


def summary_text(out: Path, scn: Scenario, headline: tuple) -> str:
    """What `fluidswarm run` prints of a run: the controller's headline metrics, then the
    general ones (orchestrator/commands/run.py), of the record copied out."""
    try:
        metrics = json.loads((out / "metrics.json").read_text())
    except (OSError, ValueError):
        return f"  no metrics (status {read_status(out).get('state', '?')})"
    return run_command.summary_text(scn, headline, metrics, out)
