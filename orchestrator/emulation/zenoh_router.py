"""A standalone zenoh router for deployments: `fluidswarm router` (its command line in
orchestrator/commands/router.py) runs `serve`.

`fluidswarm run --engine processes` opens its own router inside the orchestrator; this
command is for when the router must live apart from it (a container of its own, one
router per host linked router-to-router). It is a zenoh-python session in router mode
with this platform's settings (common/zenohconf.py: no multicast scouting, no shared
memory, raised session cap): no zenohd binary is needed. It serves until SIGINT or
SIGTERM and prints how many sessions it saw.

With `--users FILE` it refuses sessions without a user/password from that zenoh
dictionary file, and with `--acl RUN` it enforces the per-role access control of run RUN
(common/security.py, docs/security.md). Linked under access control (`--connect` with
`--users`), it authenticates to the other router as FLUIDSWARM_USER / FLUIDSWARM_PASSWORD
(user `router` of docker/make-credentials.sh) and grants the link everything of the run,
matched by that user on the accepting side and by the interface that leads to the other
router on this one (security.acl_rules).
"""

from __future__ import annotations

import fcntl
import signal
import socket
import struct
import sys
import threading
import time
from pathlib import Path

import zenoh

from fluidswarm.common import security, zenohconf

STATUS_EVERY_S = 30.0
RESOLVE_WAIT_S = 60.0
"""How long to wait for the other router's host name to resolve (its container may start
later)."""
_SIOCGIFADDR = 0x8915


def serve(
    listen: list[str],
    *,
    connect: list[str],
    max_sessions: int,
    users: Path | None,
    acl_run: str | None,
    link_user: str | None,
    link_password: str | None,
) -> int:
    """Be the router until SIGINT or SIGTERM, saying what it does on stdout: the exit
    status (2 if the access control cannot be set up)."""
    try:
        links = tuple(interface_towards(e) for e in connect) if acl_run else ()
        acl = None if acl_run is None else security.acl_rules(acl_run, links)
    except (ValueError, OSError) as err:
        print(f"router: {err}", file=sys.stderr)
        return 2
    conf = zenohconf.router_config(
        listen,
        max_sessions=max_sessions,
        connect=connect,
        users=users,
        acl=acl,
        link_user=link_user,
        link_password=link_password,
    )
    stop = threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda _signum, _frame: stop.set())
    with zenoh.open(conf) as session:
        print(f"router {session.info.zid()}: listening on {listen}", flush=True)
        if connect:
            via = f" (link interfaces {list(links)})" if acl else ""
            print(f"router: linking to {connect}{via}", flush=True)
        if users is not None:
            what = f"access control for run {acl_run}" if acl else "no access control"
            print(f"router: authentication on ({users}), {what}", flush=True)
        while not stop.wait(STATUS_EVERY_S):
            peers = len(list(session.info.peers_zid())) + len(list(session.info.routers_zid()))
            print(f"router: {peers} peer or router links", flush=True)
    print("router: stopped", flush=True)
    return 0


def interface_towards(endpoint: str) -> str:
    """The name of the local network interface this host uses to reach `endpoint`
    (tcp/HOST:PORT), e.g. `lo` for a router on loopback."""
    host, port = endpoint.split("/", 1)[-1].rsplit(":", 1)
    deadline = time.monotonic() + RESOLVE_WAIT_S
    while True:
        try:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                s.connect((host.strip("[]"), int(port)))  # UDP: only a route is chosen
                local = s.getsockname()[0]
            break
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.5)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for _, name in socket.if_nameindex():
            request = struct.pack("256s", name.encode()[:15])
            try:
                address = socket.inet_ntoa(fcntl.ioctl(s.fileno(), _SIOCGIFADDR, request)[20:24])
            except OSError:
                continue  # no IPv4 address
            if address == local:
                return name
    raise OSError(f"no local interface has the address {local} that reaches {endpoint}")
