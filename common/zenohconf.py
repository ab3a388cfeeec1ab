"""zenoh.Config builders for the two roles every fluidswarm process plays: router or client.

The settings encode traps measured on this platform (docs/protocol.md, "Sessions"):
- the mode is always explicit and multicast scouting is off (the zenoh default is a peer
  that scouts, which builds a full mesh of links);
- shared memory is off: with it a router caps at ~350 sessions ("No available SHM
  counters"); clients turn it off too so no process holds SHM counters it cannot use;
- `transport/unicast/max_sessions` is raised above the default 1,000;
- clients wait forever (`connect/timeout_ms: -1`) and retry with back-off, so a start-up
  storm of hundreds of clients connects instead of failing with "Unable to connect";
- an optional short lease (`transport/link/tx/lease`) makes a hung peer's liveliness
  token vanish in ~1.6 s instead of ~10 s.
`insert_json5` cannot set a child of an unset section, so whole objects are inserted.

Security (docs/security.md): a router given a `users` dictionary file refuses clients
without a matching user/password, and an `acl` (common/security.py) filters what each
authenticated user may publish, subscribe, query and answer. Clients take their
credentials as arguments or, for containers, from FLUIDSWARM_USER / FLUIDSWARM_PASSWORD.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import zenoh

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
MAX_SESSIONS = 10_000
USER_ENV = "FLUIDSWARM_USER"
PASSWORD_ENV = "FLUIDSWARM_PASSWORD"
"""Environment variables a client reads its credentials from when none are passed."""
RETRY = {"period_init_ms": 50, "period_max_ms": 1000, "period_increase_factor": 2}
"""Connection retry with back-off: a start-up storm of hundreds of clients all get in."""
RUNTIME_ENV = "ZENOH_RUNTIME"
ROBOT_RUNTIME = "(" + ", ".join(f"{r}: (handover: app)" for r in ("rx", "tx", "acc", "net")) + ")"
"""A robot process's zenoh threads: one async worker for everything (zenoh's default is
five runtimes, six workers). A robot carries a few small messages a tick, and with one
worker none of them wakes a second thread to hand it over: 11-17% more lock-step ticks/s
at 81 robots in paired runs (docs/benchmarks.md). Read by zenoh when a process opens
its first session; a ZENOH_RUNTIME already in the environment is left alone."""
BLOCK = {
    "congestion_control": zenoh.CongestionControl.BLOCK,
    "reliability": zenoh.Reliability.RELIABLE,
}
"""Publisher options of the lock-step keys: nothing may be silently dropped (zenoh's
default, DROP, loses samples under load without a word)."""
PUT = {"congestion_control": zenoh.CongestionControl.BLOCK}
"""The same for `Session.put` (reliable by default; it takes no reliability option): the
beacons, whose keys change with the cell a robot is in, are put without a declared
publisher, which would declare an interest to the router for every cell entered."""


def router_config(
    listen: Sequence[str] = (DEFAULT_ENDPOINT,),
    *,
    max_sessions: int = MAX_SESSIONS,
    lease_ms: int | None = None,
    connect: Sequence[str] = (),
    users: Path | None = None,
    acl: Mapping[str, Any] | None = None,
    link_user: str | None = None,
    link_password: str | None = None,
) -> zenoh.Config:
    """A router that accepts client sessions on the `listen` endpoints (e.g. tcp/IP:PORT)
    and links to the routers at `connect` (router-to-router, retried with back-off).

    `users`: a zenoh user/password dictionary file (one `user:password` a line); sessions
    without matching credentials are refused. `acl`: an `access_control` section (e.g.
    `security.acl_rules(run)`), enforced on every session of this router; it is fixed for
    the router's life (zenoh cannot change ACL rules without a restart). `link_user`,
    `link_password`: what this router presents to the routers at `connect` when they
    require authentication (security.ROUTER_USER).
    """
    conf = _base("router", lease_ms)
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
        conf.insert_json5("connect/timeout_ms", "-1")
        conf.insert_json5("connect/retry", json.dumps(RETRY))
    conf.insert_json5("transport/unicast/max_sessions", json.dumps(max_sessions))
    usrpwd: dict[str, str] = {}
    if users is not None:
        usrpwd["dictionary_file"] = str(users)
    if link_user is not None and link_password is not None:
        usrpwd |= {"user": link_user, "password": link_password}
    if usrpwd:
        conf.insert_json5("transport/auth/usrpwd", json.dumps(usrpwd))
    if acl is not None:
        conf.insert_json5("access_control", json.dumps(dict(acl)))
    return conf


def client_config(
    connect: Sequence[str] = (DEFAULT_ENDPOINT,),
    *,
    timeout_ms: int = -1,
    lease_ms: int | None = None,
    user: str | None = None,
    password: str | None = None,
) -> zenoh.Config:
    """A client of the router(s) at `connect`; `timeout_ms` -1 waits until one answers.

    With a finite `timeout_ms`, `zenoh.open` raises once it has elapsed without a router.
    `user`/`password` authenticate to a router that has a users file; when not given they
    come from $FLUIDSWARM_USER / $FLUIDSWARM_PASSWORD, and with neither set the client
    sends no credentials (as before).
    """
    conf = _base("client", lease_ms)
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    conf.insert_json5("connect/timeout_ms", json.dumps(timeout_ms))
    conf.insert_json5("connect/retry", json.dumps(RETRY))
    user = os.environ.get(USER_ENV) if user is None else user
    password = os.environ.get(PASSWORD_ENV) if password is None else password
    if user:
        if not password:
            raise ValueError(f"user {user!r} given without a password (${PASSWORD_ENV})")
        conf.insert_json5("transport/auth/usrpwd", json.dumps({"user": user, "password": password}))
    return conf


def _base(mode: str, lease_ms: int | None) -> zenoh.Config:
    # zenoh's own log (lease expiries, closed links) goes to the process's stderr, its log
    # file, when RUST_LOG is set (e.g. RUST_LOG=warn); otherwise zenoh stays silent.
    zenoh.try_init_log_from_env()
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("transport/shared_memory/enabled", "false")
    if lease_ms is not None:
        conf.insert_json5("transport/link/tx/lease", json.dumps(lease_ms))
    return conf
