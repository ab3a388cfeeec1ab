"""`fluidswarm view`: the swarm in a web browser (docs/view.md).

    fluidswarm view runs/fig3                                        # replay a record
    fluidswarm view --connect tcp/127.0.0.1:7447 --run fig3_circle_obstacle   # attach

Serves the page on http://127.0.0.1:8470/ (loopback only unless --host) until Ctrl-C.
A run shows itself with `fluidswarm run ... --view`; an emulation started with
`--engine processes --listen ENDPOINT` can be attached to from elsewhere with --connect.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

from fluidswarm.common.errors import RecordError
from fluidswarm.orchestrator.view.address import DEFAULT_PORT, LOOPBACK, announce


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("record", type=Path, nargs="?", help="a run record to replay")
    parser.add_argument(
        "--connect", metavar="ENDPOINT",
        help="attach to a running emulation through its zenoh router (e.g. tcp/127.0.0.1:7447)",
    )  # fmt: skip
    parser.add_argument("--run", metavar="NAME", help="--connect: the run's name (its scenario's)")
    parser.add_argument(
        "--port", type=int, default=DEFAULT_PORT,
        help=f"the page's port ({DEFAULT_PORT}; 0: any free port)",
    )  # fmt: skip
    parser.add_argument(
        "--host", default=LOOPBACK, metavar="ADDRESS",
        help=f"the address to serve on ({LOOPBACK}: this machine only)",
    )  # fmt: skip
    parser.add_argument(
        "--no-arrows", action="store_true", help="replay: no field arrows (no solve)"
    )
    parser.add_argument(
        "--for", dest="seconds", type=float, metavar="S",
        help="stop after S seconds (default: at Ctrl-C)",
    )  # fmt: skip


def main(args: argparse.Namespace) -> int:
    if (args.record is None) == (args.connect is None):
        raise RecordError("give a RECORD to replay, or --connect ENDPOINT --run NAME (not both)")
    if args.connect is not None and not args.run:
        raise RecordError("--connect needs --run NAME (the scenario's name)")
    closers: list[Any] = []
    try:
        source = _replay(args) if args.record is not None else _attach(args, closers)
        from fluidswarm.orchestrator.view.server import ViewServer

        server = ViewServer(source, args.host, args.port)
        closers.insert(0, server.stop)
        url = server.start()
        what = f"replay of {args.record}" if args.record else f"run {args.run} at {args.connect}"
        print(f"fluidswarm view: {what}: {announce(url, args.host)}", file=sys.stderr, flush=True)
        _serve_until_stopped(args.seconds)
    finally:
        for close in closers:
            close()
    return 0


def _replay(args: argparse.Namespace) -> Any:
    from fluidswarm.orchestrator.lab.record import record_scenario
    from fluidswarm.orchestrator.view.sources import RecordSource

    field = None
    scn = None if args.no_arrows else record_scenario(args.record)
    if scn is not None and scn.pattern is not None:  # no pattern: no field to draw
        from fluidswarm.fieldsvc.electrostatic import Field

        field = Field.from_scenario(scn)
    source = RecordSource(args.record, field)
    for note in source.scene["notes"]:
        print(f"fluidswarm view: {args.record}: {note}", file=sys.stderr)
    return source


def _attach(args: argparse.Namespace, closers: list[Any]) -> Any:
    from fluidswarm.common import wire
    from fluidswarm.orchestrator.view.remote import open_remote

    if not wire.is_key_chunk(args.run):
        raise RecordError(f"--run {args.run!r}: a run name is letters, digits, _ and - only")
    session, source = open_remote(args.connect, args.run)
    closers += [source.close, session.close]
    return source


def _serve_until_stopped(seconds: float | None) -> None:
    """Until Ctrl-C, SIGTERM or `seconds` (the server runs in its own thread)."""
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    end = None if seconds is None else time.monotonic() + seconds
    while not done.is_set():
        if end is not None and time.monotonic() >= end:
            return
        done.wait(0.2)
