"""One robot as a process: `fluidswarm agent --connect ENDPOINT [--run NAME]`.

The process joins a run anonymously (a liveliness token named by its zenoh id), gets its
slot, the resolved scenario and its true start position, and then holds only local
state: its density memory and its radio (agent.radio, a `Radio` serving this one robot).
Before joining it draws a random slot secret and announces it on its hello key, which
only the orchestrator can read; every control it sends carries the secret, and the
orchestrator refuses a control whose secret is not its slot's (docs/security.md).
Per lock-step tick k (docs/architecture.md, "Lock-step emulation"):
1. state_k arrives: sensed x, v for the controller, true x for the radio layer;
2. the radio layer hears the buffered beacons sent at k-1: every one of them has arrived
   before state_k (the ordering argument); the range cut uses the sender's attached true
   position and this robot's true position at k-1; loss, burst and latency are the
   keyed draws of agent.radio, exactly as the in-process engine makes them;
3. the radio releases its inbox for k; the field service gives E/|E| at the sensed x;
   agent.controller.control runs for a batch of one;
4. the beacon goes out on the sender's cell key with the true position attached (the
   controller never sees it), then the control.
Beacons from a later tick (a fast neighbour) wait in a buffer keyed by their send tick.

Beacon cells: a robot publishes on the cell of its true position and subscribes to every
cell within comm_range + margin of it, margin = MOVE_MARGIN comm_range (the cells that
meet the disc of that radius, ~21 cells half that radius wide: every beacon zenoh carries
costs both ends CPU, and these cells carry ~1.7 beacons per one in range, 3 x 3 cells of
the full radius ~2.9). Subscriptions
chosen at tick k are in place for the beacons of tick k+1 (declared before control_k on
the same FIFO link), and they cover comm_range around x_(k+1) as long as a robot moves
at most the margin in one tick; the orchestrator checks that.
"""

from __future__ import annotations

import argparse
import math
import os
import secrets
import sys
import time
import tomllib
from dataclasses import dataclass, field

import numpy as np
import zenoh

from fluidswarm.agent import profile
from fluidswarm.agent.controller import ControllerParams, ControlOutput, RobotState, control
from fluidswarm.agent.radio import Radio, RadioModel, squared_distance, within_range
from fluidswarm.common import messages, wire, zenohconf
from fluidswarm.common.faults import ChannelState
from fluidswarm.common.scenario import Scenario, scenario_from_dict

MOVE_MARGIN = 0.05
"""How far (in comm_range) a robot may move in one tick with its beacon cells still right."""
SUBSCRIBE_SLACK = 0.02
"""How far (in reach) a robot may move before its beacon cells are chosen again."""
DEFAULT_RUN = "default"
FIELD_TIMEOUT_S = 5.0
FIELD_ATTEMPTS = 3
HELLO_EVERY_S = 1.0
"""A robot repeats its hello this often until it is assigned: a hello is a plain put, and
an orchestrator that subscribes later (a deployment's robots may start first) gets it."""
ASSIGN_POLL_S = 0.02
QUEUE = 4096
BLOCK = {
    "congestion_control": zenoh.CongestionControl.BLOCK,
    "reliability": zenoh.Reliability.RELIABLE,
}
"""Publisher options of the lock-step keys: nothing may be silently dropped."""
PROFILE = profile.from_env()
"""Per-part CPU of the lock-step loop (agent/profile.py): None unless FLUIDSWARM_PROFILE
is set. Its call sites below are marked `# profile`."""


def cell_size(comm_range: float) -> float:
    """Edge of a beacon cell (m): half the reach comm_range (1 + MOVE_MARGIN), so the reach
    around a point meets at most 5 x 5 cells (~21: cells_near leaves out the corners)."""
    return 0.5 * comm_range * (1.0 + MOVE_MARGIN)


def cell_of(xy: np.ndarray, size: float) -> tuple[int, int]:
    return math.floor(xy[0] / size), math.floor(xy[1] / size)


def cells_near(xy: np.ndarray, reach: float, size: float) -> set[tuple[int, int]]:
    """Every cell that a point within `reach` of xy can lie in: the cells of the disc's
    bounding box whose square comes within `reach` (plus a rounding slack) of xy."""
    x, y = float(xy[0]), float(xy[1])
    x0, y0 = math.floor((x - reach) / size), math.floor((y - reach) / size)
    x1, y1 = math.floor((x + reach) / size), math.floor((y + reach) / size)
    limit = (reach * (1.0 + 1e-9)) ** 2
    cells = set()
    for cx in range(x0, x1 + 1):
        dx = max(cx * size - x, 0.0, x - (cx + 1) * size)
        for cy in range(y0, y1 + 1):
            dy = max(cy * size - y, 0.0, y - (cy + 1) * size)
            if dx * dx + dy * dy <= limit:
                cells.add((cx, cy))
    return cells


@dataclass
class RobotNode:
    """A robot's local state and its radio layer: no zenoh, so it is testable alone."""

    scn: Scenario
    slot: int
    n: int
    params: ControllerParams = field(init=False)
    radio: Radio = field(init=False)
    rho: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.params = ControllerParams.from_scenario(self.scn)
        self.radio = Radio(RadioModel.from_scenario(self.scn), np.array([self.slot]), self.n)
        self.rho = np.full(1, self.scn.sph.rho0)
        self.tick = -1  # the last tick computed; -1 before the first
        self.true_x = np.zeros(2)
        self.direction = np.zeros(2)  # the last field answer (held during an outage)
        self.late = 0  # beacons for a tick already heard: the ordering claim failed
        self.late_from: dict[int, int] = {}  # the same per sender slot
        self.field_failures = 0
        self._buffer: dict[int, dict[int, messages.Beacon]] = {}

    def buffer(self, b: messages.Beacon) -> None:
        """Keep a received beacon until its send tick is heard (own beacons are dropped)."""
        if b.sender == self.slot:
            return
        if b.tick < self.tick:
            self.late += 1
            self.late_from[b.sender] = self.late_from.get(b.sender, 0) + 1
            return
        self._buffer.setdefault(b.tick, {})[b.sender] = b

    def _hear(self, tick: int, channel: ChannelState, true_x: np.ndarray) -> None:
        """The radio layer's decisions on the beacons sent at `tick` (range, loss, latency,
        the channel's zones and cuts), with this robot's true position true_x at `tick`."""
        got = self._buffer.pop(tick, {})
        if not got:
            return
        senders = np.array(sorted(got), dtype=np.int64)
        sender_x = np.array([got[s].true_x for s in senders])
        receiver_x = np.broadcast_to(true_x, sender_x.shape)
        near = within_range(squared_distance(sender_x, receiver_x), self.radio.model.comm_range)
        if not near.any():
            return
        senders, sender_x = senders[near], sender_x[near]
        beacons = np.array([got[s].beacon for s in senders])
        rows = np.zeros(len(senders), np.int64)
        self.radio.hear(tick, rows, senders, beacons, channel, sender_x, receiver_x[near])

    def step(self, state: messages.State, direction: np.ndarray | None) -> ControlOutput:
        """Tick state.tick: hear tick-1 (unless this is the robot's first tick: it was
        not listening before), release the inbox, compute u and the beacon.

        direction: the field's answer at the sensed position, None if the query failed
        (the robot keeps its last one). Beacons of ticks before tick-1 (sent while this
        robot was frozen) are dropped unheard, as the engine's radio never hears them.
        """
        if self.tick >= 0:
            self._hear(state.tick - 1, state.channel, state.heard_x)
        for old in [t for t in self._buffer if t < state.tick]:
            del self._buffer[old]
        self.tick = state.tick
        self.true_x = state.true_x
        if direction is None:
            self.field_failures += 1
        else:
            self.direction = direction
        nbrs = self.radio.inbox(state.tick)
        if PROFILE is not None:  # profile
            PROFILE.lap("radio")
        own = RobotState(state.x[None], state.v[None], self.rho)
        out = control(self.params, own, nbrs, self.direction[None])
        if PROFILE is not None:  # profile
            PROFILE.lap("controller")
        self.rho = out.rho
        return out


class Link:
    """The zenoh side of one robot: subscriptions, publishers, the field querier."""

    def __init__(self, session: zenoh.Session, run: str, node: RobotNode, secret: bytes) -> None:
        self.session = session
        self.run = run
        self.node = node
        self.secret = secret  # sent with every control: proves the slot (messages.Hello)
        self.counts = wire.MessageCounts()
        comm = node.scn.control.comm_range
        self.size = cell_size(comm)
        self.reach = comm * (1.0 + MOVE_MARGIN)
        self.states = session.declare_subscriber(
            wire.state_key(run, node.slot), zenoh.handlers.FifoChannel(QUEUE)
        )
        self.control = session.declare_publisher(wire.control_key(run, node.slot), **BLOCK)
        self.querier = session.declare_querier(wire.field_key(run), timeout=FIELD_TIMEOUT_S)
        self.problem = ""  # why the last field query failed
        self._cells: dict[tuple[int, int], zenoh.Subscriber] = {}
        self._around: np.ndarray | None = None  # where the subscribed cells were chosen
        self._slack = SUBSCRIBE_SLACK * self.reach
        self._beacon_pubs: dict[tuple[int, int], zenoh.Publisher] = {}

    def subscribe_around(self, true_x: np.ndarray) -> None:
        """Subscribe to the cells within reach of true_x, drop the others (rarely changes).

        The cells are chosen for a reach SUBSCRIBE_SLACK longer, around a point that moves
        only once the robot is more than the slack away from it, so that most ticks cost
        one distance instead of ~25 cell tests."""
        if self._around is not None:
            d = true_x - self._around
            if d[0] * d[0] + d[1] * d[1] <= self._slack * self._slack:
                return
        self._around = np.array(true_x, dtype=float)
        wanted = cells_near(true_x, self.reach + self._slack, self.size)
        for cell in set(self._cells) - wanted:
            self._drain(self._cells.pop(cell))
            # Undeclared after draining: what it still held came from out of range.
        for cell in wanted - set(self._cells):
            self._cells[cell] = self.session.declare_subscriber(
                wire.beacon_cell_pattern(self.run, *cell), zenoh.handlers.FifoChannel(QUEUE)
            )

    def _drain(self, sub: zenoh.Subscriber) -> None:
        while (sample := sub.handler.try_recv()) is not None:
            try:
                beacon = messages.decode_beacon(sample.payload.to_bytes())
            except wire.MalformedMessage as err:
                self.counts.count_malformed(err)
                continue
            self.counts.count_ok()
            self._take(beacon)

    def _take(self, beacon: messages.Beacon) -> None:
        """Where a well-formed beacon goes: the lock-step buffer, keyed by send tick."""
        self.node.buffer(beacon)

    def drain_beacons(self) -> None:
        for sub in self._cells.values():
            self._drain(sub)

    def next_state(self) -> messages.State | messages.Stop:
        """Block until a well-formed state or stop arrives (malformed ones are counted)."""
        while True:
            sample = self.states.handler.recv()
            try:
                message = messages.decode_state(sample.payload.to_bytes())
            except wire.MalformedMessage as err:
                self.counts.count_malformed(err)
                continue
            self.counts.count_ok()
            return message

    def direction(self, xy: np.ndarray) -> np.ndarray | None:
        """E/|E| (2,) at xy from the field service (float64 on the wire: the same bits),
        or None when it does not answer (down, or FIELD_ATTEMPTS timeouts)."""
        request = wire.encode_field_request(xy, batch=False)
        for _ in range(FIELD_ATTEMPTS):
            answered = False
            for reply in self.querier.get(payload=request):
                answered = True
                if reply.ok is None:
                    self.problem = f"error reply: {reply.err.payload.to_string()}"
                    continue
                try:
                    return wire.decode_field_reply(reply.ok.payload.to_bytes()).E[0]
                except wire.MalformedMessage as err:
                    self.counts.count_malformed(err)
                    self.problem = f"malformed reply: {err}"
            if not answered:
                # No queryable at all (the service is down): the router says so at once.
                self.problem = "no field service"
                return None
        return None

    def send(self, tick: int, out: ControlOutput, true_x: np.ndarray) -> None:
        """Beacon on the cell of the true position (the radio layer attaches it), then u."""
        cell = cell_of(true_x, self.size)
        pub = self._beacon_pubs.get(cell)
        if pub is None:
            key = wire.beacon_key(self.run, *cell, self.node.slot)
            pub = self._beacon_pubs[cell] = self.session.declare_publisher(key, **BLOCK)
        pub.put(messages.encode_beacon(tick, self.node.slot, out.beacon[0], true_x))
        self.report(tick, out.u[0], float(out.rho[0]))

    def report(self, tick: int, u: np.ndarray, rho: float) -> None:
        node = self.node
        c = messages.Control(
            tick,
            node.slot,
            u,
            rho,
            self.counts.malformed,
            os.getpid(),
            node.field_failures,
            node.late,
            self.secret,
            tuple(sorted(node.late_from.items())),
        )
        self.control.put(messages.encode_control(c))


def new_secret() -> bytes:
    """A fresh slot secret from the OS's cryptographic source: a credential, not a
    simulation draw (common/streams.py), so it must not be reproducible from the seed; it
    never reaches the controller, so no trajectory depends on it."""
    while (secret := secrets.token_bytes(messages.SECRET_BYTES)) == messages.NO_SECRET:
        pass
    return secret


def wait_assignment(
    session: zenoh.Session, run: str, secret: bytes
) -> tuple[messages.Assignment, zenoh.LivelinessToken]:
    """Say hello with `secret`, declare the join token (after the assign subscriber and
    the first hello: the orchestrator gives a slot only to a zid whose secret it has),
    wait for a valid assignment, repeating the hello every HELLO_EVERY_S. The token lives
    as long as the returned object."""
    zid = str(session.info.zid())
    assign = session.declare_subscriber(wire.assign_key(run, zid), zenoh.handlers.FifoChannel(16))
    hello = session.declare_publisher(wire.hello_key(run, zid), **BLOCK)
    payload = messages.encode_hello(messages.Hello(secret))
    hello.put(payload)
    token = session.liveliness().declare_token(wire.join_key(run, zid))
    said = time.monotonic()
    while True:
        # Polled, not a blocking recv: the hello is repeated meanwhile.
        sample = assign.handler.try_recv()
        if sample is None:
            if time.monotonic() - said >= HELLO_EVERY_S:
                hello.put(payload)
                said = time.monotonic()
            time.sleep(ASSIGN_POLL_S)
            continue
        try:
            a = messages.decode_assignment(sample.payload.to_bytes())
        except wire.MalformedMessage as err:
            print(f"agent {zid}: dropped assignment: {err}", file=sys.stderr, flush=True)
            continue
        hello.undeclare()
        return a, token


def serve(session: zenoh.Session, run: str) -> int:
    """Join, then run lock-step ticks until the orchestrator says stop."""
    secret = new_secret()
    a, _token = wait_assignment(session, run, secret)
    try:
        scn = scenario_from_dict(tomllib.loads(a.scenario), "<assignment>")
    except (tomllib.TOMLDecodeError, ValueError) as err:
        print(f"agent: bad scenario in the assignment: {err}", file=sys.stderr, flush=True)
        return 2
    if a.mode == "realtime":
        from fluidswarm.agent.realtime import serve_realtime

        return serve_realtime(session, run, a, scn, secret)
    node = RobotNode(scn, a.slot, a.n)
    link = Link(session, run, node, secret)
    link.subscribe_around(a.x0)
    link.report(messages.READY_TICK, np.zeros(2), float(node.rho[0]))
    if PROFILE is not None:  # profile
        PROFILE.start()
    while True:
        message = link.next_state()
        if PROFILE is not None:  # profile
            PROFILE.lap("state")
        if isinstance(message, messages.Stop):
            if message.reason == messages.KILLED:
                os._exit(137)  # die as abruptly as SIGKILL: no goodbye, no cleanup
            break
        link.drain_beacons()
        if PROFILE is not None:  # profile
            PROFILE.lap("beacons")
        direction = link.direction(message.x)
        if PROFILE is not None:  # profile
            PROFILE.lap("field")
        out = node.step(message, direction)
        link.subscribe_around(message.true_x)
        if PROFILE is not None:  # profile
            PROFILE.lap("other")
        link.send(message.tick, out, message.true_x)
        if PROFILE is not None:  # profile
            PROFILE.lap("publish")
            PROFILE.tick()
    if PROFILE is not None:  # profile
        PROFILE.write(slot=a.slot, pid=os.getpid())
    c, cpu = link.counts, os.times()
    print(
        f"agent {a.slot}: stopped ({message.reason}); payloads ok {c.ok}, malformed "
        f"{c.malformed}, late beacons {node.late}, field failures {node.field_failures} "
        f"{link.problem}; cpu {cpu.user + cpu.system:.2f} s",
        file=sys.stderr,
        flush=True,
    )
    return 0


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help=f"the run's zenoh router (repeatable; default {zenohconf.DEFAULT_ENDPOINT})",
    )
    parser.add_argument(
        "--run",
        metavar="NAME",
        default=DEFAULT_RUN,
        help=f"run name in the keys fluidswarm/NAME/... (default {DEFAULT_RUN})",
    )


def main(args: argparse.Namespace) -> int:
    connect = args.connect or [zenohconf.DEFAULT_ENDPOINT]
    with zenoh.open(zenohconf.client_config(connect)) as session:
        return serve(session, args.run)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(prog="agent", description=__doc__)
    configure(parser)
    sys.exit(main(parser.parse_args()))
