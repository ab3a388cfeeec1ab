"""The zenoh side of one robot: one transport, configured for either time mode.

A robot process talks over four kinds of keys (docs/protocol.md): its state key (the
orchestrator's states, switches and the stop message), the beacon cells around it (range-limited
pub/sub: common/cells.py), its control key, and the field service's queryable. Every
payload it takes is decoded strictly (common/messages.py, common/fieldtile.py);
malformed ones are dropped and counted in `counts`, never fatal.

Lock-step and real time differ in three settings only: how states are kept (every one
in order, or only the newest few), how long a field query may take (seconds, or one
loop period) and how many times it is tried. Nothing here calls Python from a zenoh
thread: every subscription is a channel that the robot's one thread drains.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import zenoh

from fluidswarm.common import cells, fieldtile, messages, wire
from fluidswarm.common.robotconfig import RobotConfig
from fluidswarm.common.zenohconf import PUT, Sender

QUEUE = 4096
"""Beacons and lock-step states a subscription keeps before zenoh holds them back."""
STATE_RING = 8
"""States a real-time robot keeps (oldest dropped): only the newest is used, and the
stop message is the last one the orchestrator sends."""


class Timing(NamedTuple):
    """How the transport waits: states kept in order (lock-step) or newest only; a field
    query may take `query_timeout` s and is tried `query_attempts` times."""

    ordered_states: bool
    query_timeout: float
    query_attempts: int


LOCKSTEP = Timing(ordered_states=True, query_timeout=5.0, query_attempts=3)


def realtime(period: float) -> Timing:
    """A real-time robot asks once per state and waits one loop period (s) at most:
    retries would only add load to a service that is late because it is overloaded."""
    return Timing(ordered_states=False, query_timeout=period, query_attempts=1)


class Transport:
    """Subscriptions, publishers and the field querier of the robot in `slot`."""

    def __init__(
        self,
        session: zenoh.Session,
        run: str,
        slot: int,
        config: RobotConfig,
        timing: Timing,
    ) -> None:
        self.session = session
        self.run = run
        self.slot = slot
        self.timing = timing
        self.counts = wire.MessageCounts()
        self.problem = ""  # why the last field query failed
        self.switches: list[messages.Switch] = []  # arrived on the state key, not yet taken
        handler = (
            zenoh.handlers.FifoChannel(QUEUE)
            if timing.ordered_states
            else zenoh.handlers.RingChannel(STATE_RING)
        )
        self._states = session.declare_subscriber(wire.state_key(run, slot), handler)
        self._control = Sender(session, wire.control_key(run, slot), PUT)
        # session.get, not a declared querier: a querier declares an interest (Sender).
        self._field = session.declare_keyexpr(wire.field_key(run))
        self._choice = cells.CellChoice(config.cell_size, config.reach)
        width = len(config.controller.beacon)
        self._decode_beacon = lambda payload: messages.decode_beacon(payload, width)
        self._cells: dict[tuple[int, int], zenoh.Subscriber] = {}
        self._beacons: dict[tuple[int, int], Sender] = {}  # one per cell published in

    # -- beacons -----------------------------------------------------------------------

    def subscribe_around(self, x: float, y: float) -> list[messages.Beacon]:
        """Subscribe to the beacon cells within reach of the true position (x, y), drop
        the others (rarely changes); what a dropped subscription still held is returned
        (the caller may need it: it came from out of range only in lock-step)."""
        wanted = self._choice.update(x, y)
        if wanted is None:
            return []
        left = []
        for cell in set(self._cells) - wanted:
            sub = self._cells.pop(cell)
            left += self._drain(sub)
            sub.undeclare()
        for cell in wanted - set(self._cells):
            self._cells[cell] = self.session.declare_subscriber(
                wire.beacon_key(self.run, *cell), zenoh.handlers.FifoChannel(QUEUE)
            )
        return left

    def _drain(self, sub: zenoh.Subscriber) -> list[messages.Beacon]:
        out = []
        while (sample := sub.handler.try_recv()) is not None:
            beacon = self.counts.take(self._decode_beacon, sample.payload.to_bytes())
            if beacon is not None:
                out.append(beacon)
        return out

    def drain_beacons(self) -> list[messages.Beacon]:
        """Every well-formed beacon waiting in the cell subscriptions."""
        out = []
        for sub in self._cells.values():
            out += self._drain(sub)
        return out

    def publish_beacon(
        self, tick: int, beacon: tuple[float, ...], true_x: tuple[float, float]
    ) -> None:
        """The beacon on the cell of the true position (the radio layer attaches it)."""
        cell = cells.cell_of(true_x[0], true_x[1], self._choice.size)
        sender = self._beacons.get(cell)
        if sender is None:
            sender = self._beacons[cell] = Sender(
                self.session, wire.beacon_key(self.run, *cell), PUT
            )
        sender.put(messages.encode_beacon(tick, self.slot, beacon, true_x))

    # -- states and controls ---------------------------------------------------------

    def next_state(self) -> messages.State | messages.Stop:
        """Block until a well-formed state or stop arrives (lock-step); the switches that
        came before it wait in `switches` (take_switches)."""
        while True:
            sample = self._states.handler.recv()
            message = self.counts.take(messages.decode_state, sample.payload.to_bytes())
            if type(message) is messages.Switch:
                self.switches.append(message)
            elif message is not None:
                return message

    def take_switches(self) -> list[messages.Switch]:
        """The switches that arrived since the last call, in order of arrival."""
        taken, self.switches = self.switches, []
        return taken

    def newest_state(self) -> messages.State | messages.Stop:
        """Block until a well-formed state or stop arrives, then take whatever else has
        arrived: the stop if one came, else the newest state (real time)."""
        newest = self.next_state()
        while not isinstance(newest, messages.Stop):
            sample = self._states.handler.try_recv()
            if sample is None:
                break
            message = self.counts.take(messages.decode_state, sample.payload.to_bytes())
            if message is None:
                continue
            if type(message) is messages.Switch:
                self.switches.append(message)
            elif isinstance(message, messages.Stop) or message.tick > newest.tick:
                newest = message
        return newest

    def send_control(self, payload: bytes) -> None:
        self._control.put(payload)

    # -- the field service -------------------------------------------------------------

    def _ask(self, request: bytes, decode: Callable[[bytes], Any]) -> Any:
        """The decoded first good reply to `request`, or None (why: `problem`)."""
        for _ in range(self.timing.query_attempts):
            answered = False
            replies = self.session.get(
                self._field, payload=request, timeout=self.timing.query_timeout
            )
            for reply in replies:
                answered = True
                if reply.ok is None:
                    self.problem = f"error reply: {reply.err.payload.to_string()}"
                    continue
                try:
                    return decode(reply.ok.payload.to_bytes())
                except wire.MalformedMessage as err:
                    self.counts.count_malformed(err)  # counted and asked again, never used
                    self.problem = f"malformed reply: {err}"
            if not answered:
                # No queryable at all (the service is down): the router says so at once.
                self.problem = "no field service"
                return None
        return None

    def field_point(self, x: float, y: float, version: int = 0) -> tuple[float, float] | None:
        """E/|E| at (x, y) of field `version` from a point query (float64 on the wire:
        the same bits)."""
        answer = self._ask(wire.encode_point_request(x, y, version), wire.decode_point_reply)
        return None if answer is None else (answer[1], answer[2])

    def field_tile(self, x: float, y: float, version: int = 0) -> fieldtile.Tile | None:
        """The tile of field `version` holding (x, y); a reply for another place is
        malformed."""
        return self._ask(
            fieldtile.encode_tile_request(x, y, version), lambda p: fieldtile.decode_tile(p, x, y)
        )
