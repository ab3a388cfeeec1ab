"""A scenario's field served as the zenoh queryable fluidswarm/<run>/field: `FieldService`
answers, `serve` runs it (`fluidswarm fieldsvc`, its command line in
orchestrator/commands/fieldsvc.py).

Requests and replies are the msgpack maps of common/wire.py (docs/protocol.md). Every
query gets exactly one reply: the field values, or `reply_err` with a UTF-8 message when
the request is malformed. Nothing a client sends can stop the service.

Queries wait in a FifoChannel and one worker thread answers them, so the counters have
a single writer and no zenoh API is called from a zenoh callback. After each query the
worker polls for the next one for `--spin-us` (default 1 ms) before it blocks: waking an
idle core, with cold caches, costs more here than answering a query, and robots query
in bursts. Polling lowered the median single-query round trip in 4 of 5 paired runs
(e.g. 350 vs 508 us), at the cost of up to 1 ms of CPU after each query; an idle
service uses no CPU (docs/benchmarks.md).
"""

from __future__ import annotations

import math
import os
import signal
import threading
import time

import zenoh

from fluidswarm.common import fieldtile, wire
from fluidswarm.fieldsvc.electrostatic import Field
from fluidswarm.fieldsvc.fieldset import FieldSet

MSGPACK = zenoh.Encoding("application/msgpack")
QUEUE = 1024  # queries waiting for the worker; beyond it zenoh holds them back
DEFAULT_SPIN_US = 1000
STOP_POLL_S = 0.2


class FieldService:
    """Answers field queries for a run's fields (every version of its movers, the
    version a request names) on one key; counts what it answered."""

    def __init__(self, fields: FieldSet | Field, key: str) -> None:
        self.fields = FieldSet.of(fields)
        self.key = key
        self.counts = wire.MessageCounts()
        self.failed = 0  # well-formed requests the field could not answer (a bug if > 0)
        self.tiles = 0  # of the answers, tiles (common/fieldtile.py)

    def answer(self, payload: bytes | None) -> tuple[bool, bytes]:
        """(True, msgpack reply) or (False, UTF-8 error message) for one request payload."""
        try:
            message = wire.decode_map(payload, wire.MAX_REQUEST_BYTES)
            version = wire.take_version(message)
            if version >= self.fields.count:
                raise wire.MalformedMessage(
                    f"field version {version}: this run has 0 to {self.fields.count - 1}"
                )
            if "tile_at" in message:
                at, request = fieldtile.decode_tile_request(message), None
            else:
                at, request = None, wire.field_request(message)
        except wire.MalformedMessage as err:
            self.counts.count_malformed(err)
            return False, f"malformed request: {err}".encode()
        try:
            field = self.fields.at(version)
            if request is None:
                reply = fieldtile.encode_tile(field.tile_at(*at))
                self.tiles += 1
            else:
                V, E, region = field.sample(request.xy)
                reply = wire.encode_field_reply(wire.FieldAnswer(V, E, region), request.batch)
        # Whatever goes wrong inside, the client gets an answer and the service lives on.
        except Exception as err:
            self.failed += 1
            return False, f"internal error: {type(err).__name__}: {err}".encode()
        self.counts.count_ok()
        return True, reply

    def handle(self, query: zenoh.Query) -> None:
        """Reply to one query and finalise it (the querier's get ends there)."""
        with query:
            payload = query.payload.to_bytes() if query.payload is not None else None
            ok, body = self.answer(payload)
            if ok:
                query.reply(self.key, body, encoding=MSGPACK)
            else:
                query.reply_err(body, encoding=zenoh.Encoding.TEXT_PLAIN)

    def declare(self, session: zenoh.Session) -> zenoh.Queryable:
        """The queryable on `session` whose queries `drain` answers."""
        return session.declare_queryable(self.key, zenoh.handlers.FifoChannel(QUEUE), complete=True)

    def drain(self, queries: zenoh.Handler, spin_s: float) -> None:
        """Answer queries until their queryable is undeclared; poll `spin_s` before blocking."""
        last = -math.inf
        while True:
            try:
                query = queries.try_recv()
                if query is None and time.perf_counter() - last < spin_s:
                    os.sched_yield()  # busy, but ready to give the core to anyone runnable
                    continue
                if query is None:
                    query = queries.recv()
            except zenoh.ZError:
                return  # the channel is closed: the queryable was undeclared
            self.handle(query)
            last = time.perf_counter()

    def summary(self) -> str:
        return (
            f"served {self.counts.ok} ({self.tiles} tiles), malformed {self.counts.malformed}, "
            f"failed {self.failed}"
        )


def serve(service: FieldService, conf: zenoh.Config, where: str, spin_s: float) -> int:
    """Open a zenoh session with `conf` (`where` says which, for the log) and answer the
    service's queries until SIGINT or SIGTERM: the exit status (1 if the worker that
    answers them crashed)."""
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
            drained = []  # set once drain returned normally: the worker did not crash

            def work() -> None:
                try:
                    service.drain(queryable.handler, spin_s)
                    drained.append(True)
                finally:
                    stop.set()  # a crashed worker must not leave a service that never answers

            worker = threading.Thread(target=work, name="fieldsvc-worker")
            worker.start()
            print(f"fieldsvc: serving {service.key}", flush=True)
            # The kernel may deliver a signal to any thread (zenoh's, numpy's): Python then
            # runs its handler only when the main thread next executes bytecode, so the
            # main thread must wake up now and then rather than block for good.
            while not stop.wait(STOP_POLL_S):
                pass
            queryable.undeclare()
            worker.join()
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    print(f"fieldsvc: {service.summary()}", flush=True)
    return 0 if drained else 1
