"""zenoh.Config builders for the two roles every fluidswarm process plays: router or client.

The settings encode traps measured on this platform (docs/protocol.md, "Sessions"):
- the mode is always explicit and multicast scouting is off (the zenoh default is a peer
  that scouts, which builds a full mesh of links);
- shared memory is off: with it a router caps at ~350 sessions ("No available SHM
  counters"); clients turn it off too so no process holds SHM counters it cannot use;
- `transport/unicast/max_sessions` is raised above the default 1,000;
- clients wait forever (`connect/timeout_ms: -1`) and retry with back-off, so a start-up
  storm of hundreds of clients connects instead of failing with "Unable to connect";
- the lease (`transport/link/tx/lease`) is 30 s, not 10: a router busy with 1,000 robots
  joining must not close their sessions; a shorter one (`lease_ms`) makes a hung peer's
  liveliness token vanish sooner (~1.6 s at 2,000 ms);
- a data transmit queue of 16 batches instead of 2, a robot's zenoh threads in one
  runtime, and puts without declared publishers (`Sender`): what made 1,000 robots
  run (docs/benchmarks.md);
- RUST_LOG (e.g. `warn`) turns zenoh's own log on, into each process's log.
`insert_json5` cannot set a child of an unset section, so whole objects are inserted.

Security (docs/security.md): a router given a `users` dictionary file refuses clients
without a matching user/password, and an `acl` (common/security.py) filters what each
authenticated user may publish, subscribe, query and answer. Clients take their
credentials as arguments or, for containers, from FLUIDSWARM_USER / FLUIDSWARM_PASSWORD,
or from the file FLUIDSWARM_CREDENTIALS_FILE names (a swarm secret: the same two lines).
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, MutableMapping, Sequence
from pathlib import Path
from typing import Any

import zenoh

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
MAX_SESSIONS = 10_000
USER_ENV = "FLUIDSWARM_USER"
PASSWORD_ENV = "FLUIDSWARM_PASSWORD"
"""Environment variables a client reads its credentials from when none are passed."""
CREDENTIALS_FILE_ENV = "FLUIDSWARM_CREDENTIALS_FILE"
"""Or a file of `FLUIDSWARM_USER=...` and `FLUIDSWARM_PASSWORD=...` lines (a docker swarm
secret, which is a file, never an environment variable: `docker service inspect` would
show the password)."""
RETRY = {"period_init_ms": 50, "period_max_ms": 1000, "period_increase_factor": 2}
"""Connection retry with back-off: a start-up storm of hundreds of clients all get in."""
DATA_QUEUE_BATCHES = 16
"""Batches (of up to 64 KiB) a session's transmit queue holds for data before a put blocks
(zenoh's default is 2). A router that cannot queue a message for a session blocks, and
after `wait_before_close` (5 s) closes that session, and the first tick of 1,000 robots
sends their first field tiles (~40 KiB each) at once. Set together with LEASE_MS after
1,000-robot runs in which hundreds of robot sessions closed and rejoined; which of the two
closed them was not told apart (docs/benchmarks.md). Batches are allocated only when
used."""
QUEUE_SIZES = {
    "control": 2,
    "real_time": 2,
    "interactive_high": 2,
    "interactive_low": 2,
    "data_high": 2,
    "data": DATA_QUEUE_BATCHES,
    "data_low": 2,
    "background": 2,
}
"""zenoh's queue sizes (its defaults, all 2) but for data."""
LEASE_MS = 30_000
"""How long (ms) a session may hear nothing from the other end before it closes the link
(zenoh's default is 10 s). With 1,000 robots joining, the run's router sent some
sessions nothing for longer than 10 s: they closed, rejoined, and a ready control sent
meanwhile was lost ("never got ready"); at 30 s none closed in the runs measured
(docs/benchmarks.md). A killed process's link closes at once whatever the lease; a hung
(stopped) one is noticed after the lease."""
RUNTIME_ENV = "ZENOH_RUNTIME"
ROBOT_RUNTIME = "(" + ", ".join(f"{r}: (handover: app)" for r in ("rx", "tx", "acc", "net")) + ")"
"""A robot process's zenoh threads: one async worker for everything (zenoh's default is
five runtimes, six workers). A robot carries a few small messages a tick, and with one
worker none of them wakes a second thread to hand it over: 43% fewer wake-ups per
robot-tick at 81 robots, for the same CPU (docs/benchmarks.md). Read by zenoh when a process opens
its first session; a ZENOH_RUNTIME already in the environment is left alone."""


def robot_runtime(env: MutableMapping[str, str]) -> str:
    """Give a robot process's zenoh its runtime (ROBOT_RUNTIME) unless `env` (the process's
    environment, before its first session) already has one; the runtime it will use."""
    return env.setdefault(RUNTIME_ENV, ROBOT_RUNTIME)


PUT = {"congestion_control": zenoh.CongestionControl.BLOCK}
"""`Session.put` options of the lock-step keys: nothing may be silently dropped (zenoh's
default, DROP, loses samples under load without a word); puts are reliable by default."""
PUT_DROP = {"congestion_control": zenoh.CongestionControl.DROP, "express": True}
"""`Session.put` options of the real-time states: drop rather than block, do not batch."""


class Sender:
    """Puts on one fixed key, declared once (so the wire carries a small id, not the key
    string), without a declared publisher. Every zenoh publisher declares an *interest* to
    the router, and the router checks each new subscription against every interest of every
    session: with 1,000 robots (1,000 state publishers in the orchestrator, a control and a
    hello publisher in each robot) that check was more than half the router's CPU, at the
    swarm's start and whenever robots change beacon cells (docs/benchmarks.md). The
    interest only buys the publisher's matching status, which nothing here uses."""

    def __init__(self, session: zenoh.Session, key: str, options: Mapping[str, Any]) -> None:
        self._session = session
        self._key = session.declare_keyexpr(key)
        self._options = dict(options)

    def put(self, payload: bytes) -> None:
        self._session.put(self._key, payload, **self._options)

    def undeclare(self) -> None:
        """Let go of the key's declaration (the router forgets its id)."""
        self._session.undeclare(self._key)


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
    if user is None:
        user, password = environ_credentials(os.environ)
    if user:
        if not password:
            raise ValueError(f"user {user!r} given without a password (${PASSWORD_ENV})")
        conf.insert_json5("transport/auth/usrpwd", json.dumps({"user": user, "password": password}))
    return conf


def environ_credentials(environ: Mapping[str, str]) -> tuple[str | None, str | None]:
    """The user and password `environ` gives: $FLUIDSWARM_USER / $FLUIDSWARM_PASSWORD, or
    else the file $FLUIDSWARM_CREDENTIALS_FILE names; (None, None) with neither.

    Raises ValueError naming the file and the key when the file is unreadable or lacks one.
    """
    path = environ.get(CREDENTIALS_FILE_ENV)
    if environ.get(USER_ENV) or not path:
        return environ.get(USER_ENV), environ.get(PASSWORD_ENV)
    try:
        lines = Path(path).read_text().splitlines()
    except OSError as err:
        raise ValueError(f"${CREDENTIALS_FILE_ENV} {path}: {err.strerror}") from None
    values = dict(line.split("=", 1) for line in lines if "=" in line)
    missing = [k for k in (USER_ENV, PASSWORD_ENV) if not values.get(k)]
    if missing:
        raise ValueError(f"${CREDENTIALS_FILE_ENV} {path}: no {' or '.join(missing)} line")
    return values[USER_ENV], values[PASSWORD_ENV]


def local_config() -> zenoh.Config:
    """A peer that listens nowhere and looks for no one: a session that only talks to
    itself (the in-process engine's live view, orchestrator.view.live)."""
    conf = _base("peer", None)
    conf.insert_json5("listen/endpoints", "[]")
    return conf


def _base(mode: str, lease_ms: int | None) -> zenoh.Config:
    # zenoh's own log (lease expiries, closed links) goes to the process's stderr, its log
    # file, when RUST_LOG is set (e.g. RUST_LOG=warn); otherwise zenoh stays silent.
    zenoh.try_init_log_from_env()
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("transport/shared_memory/enabled", "false")
    conf.insert_json5("transport/link/tx/queue/size", json.dumps(QUEUE_SIZES))
    lease = LEASE_MS if lease_ms is None else lease_ms
    conf.insert_json5("transport/link/tx/lease", json.dumps(lease))
    return conf
