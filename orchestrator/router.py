"""`fluidswarm router`: a standalone zenoh router for deployments.

`fluidswarm run --engine processes` opens its own router inside the orchestrator; this
command is for when the router must live apart from it (a container of its own, one
router per host linked router-to-router). It is a zenoh-python session in router mode
with this platform's settings (common/zenohconf.py: no multicast scouting, no shared
memory, raised session cap): no zenohd binary is needed. It serves until SIGINT or
SIGTERM and prints how many sessions it saw.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading

import zenoh

from common import zenohconf

STATUS_EVERY_S = 30.0


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help=f"accept sessions on ENDPOINT (repeatable; default {zenohconf.DEFAULT_ENDPOINT}); "
        "use tcp/0.0.0.0:7447 inside a container",
    )
    parser.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="also link to the router at ENDPOINT (repeatable): router-to-router, e.g. one "
        "router per host",
    )
    parser.add_argument(
        "--max-sessions",
        type=int,
        default=zenohconf.MAX_SESSIONS,
        metavar="N",
        help=f"client sessions accepted at once (default {zenohconf.MAX_SESSIONS})",
    )


def main(args: argparse.Namespace) -> int:
    listen = args.listen or [zenohconf.DEFAULT_ENDPOINT]
    conf = zenohconf.router_config(listen, max_sessions=args.max_sessions, connect=args.connect)
    stop = threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda _signum, _frame: stop.set())
    with zenoh.open(conf) as session:
        print(f"router {session.info.zid()}: listening on {listen}", flush=True)
        if args.connect:
            print(f"router: linking to {args.connect}", flush=True)
        while not stop.wait(STATUS_EVERY_S):
            peers = len(list(session.info.peers_zid())) + len(list(session.info.routers_zid()))
            print(f"router: {peers} peer or router links", flush=True)
    print("router: stopped", flush=True)
    return 0


if __name__ == "__main__":
    parser = argparse.ArgumentParser(prog="router", description=__doc__)
    configure(parser)
    sys.exit(main(parser.parse_args()))
