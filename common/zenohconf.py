"""zenoh.Config builders for the two roles every fluidswarm process plays: router or client.

The settings encode traps measured on this platform (../shared/design/platform-notes.md):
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
"""

from __future__ import annotations

import json
from collections.abc import Sequence

import zenoh

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
MAX_SESSIONS = 10_000
RETRY = {"period_init_ms": 50, "period_max_ms": 1000, "period_increase_factor": 2}
"""Connection retry with back-off: a start-up storm of hundreds of clients all get in."""


def router_config(
    listen: Sequence[str] = (DEFAULT_ENDPOINT,),
    *,
    max_sessions: int = MAX_SESSIONS,
    lease_ms: int | None = None,
    connect: Sequence[str] = (),
) -> zenoh.Config:
    """A router that accepts client sessions on the `listen` endpoints (e.g. tcp/IP:PORT)
    and links to the routers at `connect` (router-to-router, retried with back-off)."""
    conf = _base("router", lease_ms)
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
        conf.insert_json5("connect/timeout_ms", "-1")
        conf.insert_json5("connect/retry", json.dumps(RETRY))
    conf.insert_json5("transport/unicast/max_sessions", json.dumps(max_sessions))
    return conf


def client_config(
    connect: Sequence[str] = (DEFAULT_ENDPOINT,),
    *,
    timeout_ms: int = -1,
    lease_ms: int | None = None,
) -> zenoh.Config:
    """A client of the router(s) at `connect`; `timeout_ms` -1 waits until one answers.

    With a finite `timeout_ms`, `zenoh.open` raises once it has elapsed without a router.
    """
    conf = _base("client", lease_ms)
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    conf.insert_json5("connect/timeout_ms", json.dumps(timeout_ms))
    conf.insert_json5("connect/retry", json.dumps(RETRY))
    return conf


def _base(mode: str, lease_ms: int | None) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("transport/shared_memory/enabled", "false")
    if lease_ms is not None:
        conf.insert_json5("transport/link/tx/lease", json.dumps(lease_ms))
    return conf
