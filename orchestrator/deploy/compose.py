"""The deployment as a docker compose project on this host (docker/compose.yaml and its
override files, docs/deploy.md): up with the robots scaled, the orchestrator's container,
and down so that no container, network or volume of the project remains.
Works with the `docker compose` plugin and with Debian's docker-compose 1.29.
"""

from __future__ import annotations

import shutil
import subprocess
import time
from pathlib import Path

from fluidswarm.docker import FOLDER as DOCKER_DIR
from fluidswarm.orchestrator.deploy.container import OrchestratorContainer
from fluidswarm.orchestrator.deploy.image import DeployError, quiet, run

COMPOSE_FILE = DOCKER_DIR / "compose.yaml"
TWO_ROUTERS_FILE = DOCKER_DIR / "compose.two-routers.yaml"
"""Override: router_b on a second network, linked to router; robots split between them."""
IMPAIR_FILE = DOCKER_DIR / "compose.impair.yaml"
"""Override: iptables packet drop inside every robot container (FS_IMPAIR_LOSS)."""
VIEW_FILE = DOCKER_DIR / "compose.view.yaml"
"""Override: the run's router published on this host's loopback (--view)."""
ROUTER = "tcp/router:7447"
"""The run's router as its clients reach it: the `router` service of compose.yaml."""
PROJECT_LABEL = "com.docker.compose.project"
NETWORKS_OF = "{{range $name, $_ := .NetworkSettings.Networks}}{{$name}} {{end}}"
"""docker inspect format: the names of the networks a container is attached to."""
DOWN_RETRY_S = 30.0
"""How long `down` keeps removing what compose left of the project."""


def compose_command() -> list[str]:
    """`docker compose` (the plugin) if it answers, else Debian's `docker-compose`."""
    if shutil.which("docker") and quiet(["docker", "compose", "version"]):
        return ["docker", "compose"]
    if shutil.which("docker-compose"):
        return ["docker-compose"]
    raise DeployError("neither `docker compose` nor `docker-compose` found (docker/setup-host.sh)")


class ComposeProject:
    """One compose project of a deploy: up, the orchestrator's container, down."""

    def __init__(
        self, name: str, env: dict[str, str], files: list[Path], scale: dict[str, int]
    ) -> None:
        self.compose = [*compose_command(), *[a for f in files for a in ("-f", str(f))]]
        self.compose += ["-p", name]
        self.name = name
        self.env = env
        self.scale = scale

    def up(self) -> OrchestratorContainer:
        """Start the project with `scale` replicas per robot service."""
        scales = [a for name, n in self.scale.items() for a in ("--scale", f"{name}={n}")]
        run([*self.compose, "up", "-d", "--no-build", *scales], env=self.env)
        ids = run([*self.compose, "ps", "-q", "orchestrator"], env=self.env).stdout.split()
        if not ids:
            raise DeployError("the orchestrator container did not start")
        return OrchestratorContainer(ids[0])

    def down(self) -> None:
        """Remove every container, network and volume of the project, whatever is left."""
        subprocess.run([*self.compose, "stop", "-t", "5"], env=self.env, capture_output=True)
        # Each container leaves its networks before it is removed: dockerd 20.10 removing
        # many containers of several networks at once can leave an endpoint behind that
        # only a daemon restart clears (the network then "has active endpoints").
        for container in leftovers(self.name, "container"):
            networks = subprocess.run(
                ["docker", "inspect", "-f", NETWORKS_OF, container],
                capture_output=True,
                text=True,
            ).stdout.split()
            for network in networks:
                quiet(["docker", "network", "disconnect", "-f", network, container])
        subprocess.run(
            [*self.compose, "down", "-v", "--remove-orphans", "-t", "5"],
            env=self.env,
            capture_output=True,
        )
        # A network can keep an endpoint for a moment after its last container is gone:
        # retry until nothing of the project is left.
        deadline = time.monotonic() + DOWN_RETRY_S
        kinds = ("container", "network", "volume")
        while any(left := {kind: leftovers(self.name, kind) for kind in kinds}.values()):
            if time.monotonic() > deadline:
                return
            for kind, ids in left.items():
                for i in ids:
                    quiet(["docker", kind, "rm", *(["-f"] if kind == "container" else []), i])
            time.sleep(0.5)


def leftovers(project: str, kind: str) -> list[str]:
    """Ids of the containers, networks or volumes that carry the project's compose label."""
    argv = ["docker", kind, "ls", "-q", "--filter", f"label={PROJECT_LABEL}={project}"]
    if kind == "container":
        argv = ["docker", "ps", "-a", "-q", "--filter", f"label={PROJECT_LABEL}={project}"]
    done = subprocess.run(argv, capture_output=True, text=True)
    return done.stdout.split()
