"""`fluidswarm fieldsvc`: a scenario's field served as the zenoh queryable fluidswarm/<run>/field.

Requests and replies are the msgpack maps of common/wire.py (docs/protocol.md). Every
query gets exactly one reply: the field values, or `reply_err` with a UTF-8 message when
the request is malformed. Nothing a client sends can stop the service.

Queries are answered inside the queryable's Python callback, the standard zenoh
pattern. zenoh-python runs a Python callback on its own Python thread, not on a zenoh
network thread, and calls it for one query at a time: replying there is safe, the
counters have a single writer and no polling loop is needed. (Running it directly on the
network thread, `indirect=False`, measured no faster here; see docs/benchmarks.md.)
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading

import zenoh

from common import wire, zenohconf
from common.scenario import load_scenario, parse_override
from fieldsvc import Field

MSGPACK = zenoh.Encoding("application/msgpack")


class FieldService:
    """Answers field queries for one Field on one key; counts what it answered."""

    def __init__(self, field: Field, key: str) -> None:
        self.field = field
        self.key = key
        self.counts = wire.MessageCounts()
        self.failed = 0  # well-formed requests the field could not answer (a bug if > 0)

    def answer(self, payload: bytes | None) -> tuple[bool, bytes]:
        """(True, msgpack reply) or (False, UTF-8 error message) for one request payload."""
        try:
            request = wire.decode_field_request(payload)
        except wire.MalformedMessage as err:
            self.counts.count_malformed(err)
            return False, f"malformed request: {err}".encode()
        try:
            V, E, region = self.field.sample(request.xy)
            reply = wire.encode_field_reply(wire.FieldAnswer(V, E, region), request.batch)
        # Whatever goes wrong inside, the client gets an answer and the service lives on.
        except Exception as err:
            self.failed += 1
            return False, f"internal error: {type(err).__name__}: {err}".encode()
        self.counts.count_ok()
        return True, reply

    def handle(self, query: zenoh.Query) -> None:
        """Reply to one query (the queryable callback)."""
        payload = query.payload.to_bytes() if query.payload is not None else None
        ok, body = self.answer(payload)
        if ok:
            query.reply(self.key, body, encoding=MSGPACK)
        else:
            query.reply_err(body, encoding=zenoh.Encoding.TEXT_PLAIN)

    def declare(self, session: zenoh.Session) -> zenoh.Queryable:
        """Serve on `session` until the returned queryable is undeclared."""
        return session.declare_queryable(self.key, self.handle, complete=True)

    def summary(self) -> str:
        return f"served {self.counts.ok}, malformed {self.counts.malformed}, failed {self.failed}"


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", help="scenario TOML file")
    where = parser.add_mutually_exclusive_group()
    where.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help="join the zenoh router at ENDPOINT as a client (repeatable); the default is "
        f"--connect {zenohconf.DEFAULT_ENDPOINT}, the orchestrator's router",
    )
    where.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help="be a zenoh router listening on ENDPOINT (repeatable), so clients can reach "
        "the service with no other router, e.g. tcp/127.0.0.1:7447",
    )
    parser.add_argument(
        "--run",
        metavar="NAME",
        help="run name in the key fluidswarm/NAME/field (default: the scenario's name)",
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a scenario key, e.g. --set field.mesh_size=0.25 (repeatable)",
    )


def main(args: argparse.Namespace) -> int:
    scn = load_scenario(args.scenario, dict(parse_override(s) for s in args.set))
    key = wire.field_key(args.run or scn.name)
    service = FieldService(Field.from_scenario(scn), key)
    if args.listen:
        conf, where = zenohconf.router_config(args.listen), f"listening on {args.listen}"
    else:
        connect = args.connect or [zenohconf.DEFAULT_ENDPOINT]
        conf, where = zenohconf.client_config(connect), f"client of {connect}"
    signals = (signal.SIGINT, signal.SIGTERM)
    previous = {s: signal.getsignal(s) for s in signals}
    stop = threading.Event()
    try:
        # Python runs signal handlers only between bytecodes, and zenoh.open can block in
        # native code for as long as the router is away: until the session exists a signal
        # simply ends the process, which holds nothing to clean up yet.
        for s in signals:
            signal.signal(s, signal.SIG_DFL)
        print(f"fieldsvc: opening zenoh session ({where})", flush=True)
        with zenoh.open(conf) as session:
            for s in signals:
                signal.signal(s, lambda _signum, _frame: stop.set())
            queryable = service.declare(session)
            print(f"fieldsvc: serving {key}", flush=True)
            stop.wait()
            queryable.undeclare()
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    print(f"fieldsvc: {service.summary()}", flush=True)
    return 0


if __name__ == "__main__":
    parser = argparse.ArgumentParser(prog="fieldsvc", description=__doc__)
    configure(parser)
    sys.exit(main(parser.parse_args()))
