"""This host as a one-node Docker Swarm manager, for tests/test_swarm.py and
benchmarks/swarm_bench.py, and left as it was found (docs/scale.md)."""

from __future__ import annotations

import contextlib
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

SETUP_HOST = Path(__file__).resolve().parents[2] / "docker" / "setup-host.sh"


def swarm_state() -> str:
    """ "LocalNodeState ControlAvailable" from docker info: "inactive false" on a host in
    no swarm, "active true" on a manager."""
    fmt = "{{.Swarm.LocalNodeState}} {{.Swarm.ControlAvailable}}"
    return subprocess.run(
        ["docker", "info", "--format", fmt], capture_output=True, text=True, check=True
    ).stdout.strip()


def names(kind: str) -> set[str]:
    """The names of every docker `kind` (network, volume, secret, config, service)."""
    argv = ["docker", kind, "ls", "--format", "{{.Name}}"]
    return set(subprocess.run(argv, capture_output=True, text=True, check=True).stdout.split())


def remove_networks(keep: set[str]) -> None:
    """Remove every network but `keep` (docker_gwbridge, which swarm mode made). dockerd
    20.10 sometimes keeps a stale endpoint on it after many containers went at once (as
    docs/deploy.md says of compose networks): the network then "has active endpoints"
    with none attached, until the daemon restarts; so after 30 s of that, it restarts
    dockerd (docker/setup-host.sh starts it again) and removes the network then."""
    deadline, restarted = time.monotonic() + 30, False
    while made := names("network") - keep:
        if time.monotonic() > deadline:
            if restarted:
                return  # the caller's check names what is left
            restarted = True
            subprocess.run(["pkill", "-x", "dockerd"], capture_output=True)
            while subprocess.run(["pgrep", "-x", "dockerd"], capture_output=True).returncode == 0:
                time.sleep(0.5)
            subprocess.run(["bash", str(SETUP_HOST)], capture_output=True, check=True)
            deadline = time.monotonic() + 30
        for network in made:
            subprocess.run(["docker", "network", "rm", network], capture_output=True)
        time.sleep(0.5)


@contextlib.contextmanager
def one_node_swarm() -> Iterator[None]:
    """This host a swarm manager inside the block: made one (`docker swarm init
    --advertise-addr 127.0.0.1`) if it was in no swarm, and then, on leaving, out of the
    swarm again with the networks swarm mode made removed; a manager already is left one.
    AssertionError on a worker or a pending node: its swarm is not ours to change."""
    found, networks = swarm_state(), names("network")
    if found == "active true":
        yield
        return
    assert found == "inactive false", f"this host is a swarm worker or pending: {found}"
    subprocess.run(
        ["docker", "swarm", "init", "--advertise-addr", "127.0.0.1"],
        capture_output=True,
        check=True,
    )
    try:
        yield
    finally:
        subprocess.run(["docker", "swarm", "leave", "--force"], capture_output=True)
        remove_networks(networks)
