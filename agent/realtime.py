"""One robot in real-time mode (`run --engine processes --realtime`): its own loop, its own
radio layer, wall-clock latency (docs/architecture.md, "Real-time mode").

The robot loops every period = dt / time_scale wall seconds (time_scale: simulated seconds
per wall second, from the assignment), whatever the orchestrator's physics does. Per
iteration it:
1. takes the newest state it has received (sensed x, v for the controller, true x for the
   radio layer; a RingChannel keeps only the newest few, so a slow robot has no backlog);
2. drains its beacon subscriptions into its radio layer (`RealtimeRadio`), which cuts by
   true range, draws loss from the keyed streams and holds each beacon until its release
   wall time (latency_ms + keyed jitter_ms);
3. if the state is new: asks the field service for E/|E| at the sensed x (one attempt of
   at most one period; on failure it counts and keeps the last direction), computes its
   control with agent.controller.control (a batch of one, the same law), publishes its
   beacon on the cell of its true position (node.Link, as the lock-step robot does) with
   its true position and its control count as sequence number, then its control
   (messages.RealtimeControl, with its cumulative counts). Without a new state it
   publishes nothing: a robot never outruns the world.
A robot that overruns its period counts it and starts the next iteration at once, without
trying to catch up: a late control is held by the physics (zero-order hold) either way.

Nothing here uses a process-global RNG: every draw is common.streams keyed by (seed,
sender, receiver, the sender's beacon sequence number). Which beacons arrive and when
depends on the wall clock, so a real-time run is not repeatable; given the beacons a robot
received, its loss decisions are.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zenoh

from fluidswarm.agent.controller import (
    BEACON_WIDTH,
    ControllerParams,
    ControlOutput,
    Neighbours,
    RobotState,
)
from fluidswarm.agent.controller import control as control_law
from fluidswarm.agent.node import Link
from fluidswarm.agent.radio import RadioModel, burst_bad_probability
from fluidswarm.common import messages, streams, wire
from fluidswarm.common.scenario import Scenario

ROBOT_NICE = 19
"""How much a real-time robot lowers its own CPU priority (see `yield_to_the_world`)."""
STATE_RING = 8
"""States a robot's subscriber keeps (oldest dropped): only the newest is used, and the
stop message is the last one the orchestrator sends."""

RADIO_COUNTS = ("received", "out_of_range", "reordered", "lost", "heard", "expired")
"""The radio layer's counts, each since the robot started:
received: well-formed beacons of other robots taken from the subscriptions;
out_of_range: of those, farther than comm_range (sender's attached true position at send
  time, this robot's newest true position when it took the beacon);
reordered: not newer than a beacon already received from the same sender (dropped);
lost: in range and dropped by the loss draw (burst state included);
heard: released to the controller at or after their release time;
expired: due, but already older than max_beacon_age periods when released (dropped).
Beacons still in flight are the rest: received - out_of_range - reordered - lost - heard
- expired."""


@dataclass(frozen=True)
class RealtimeTiming:
    """Wall-clock times of one robot's radio and loop, in seconds."""

    period: float
    latency: float
    jitter: float

    @classmethod
    def from_scenario(cls, scn: Scenario, time_scale: float) -> RealtimeTiming:
        n = scn.network
        return cls(scn.time.dt / time_scale, n.latency_ms * 1e-3, n.jitter_ms * 1e-3)


@dataclass(frozen=True)
class _Flight:
    """A delivered beacon waiting for its release wall time (s)."""

    release: float
    received: float
    sender: int
    seq: int
    beacon: np.ndarray


class RealtimeRadio:
    """The receiving radio layer of one robot (slot `slot`) in real time. Pure: no zenoh,
    no clock of its own (every call gets `now`, wall seconds on one monotonic clock).

    Per beacon of sender s with sequence number q (its control count), in range:
    - loss: lost if uniform(seed, "radio/loss", q, s, slot) < loss, the lock-step
      stream with the sequence number in place of the send tick; with a Gilbert-Elliott
      burst model the chain steps once per sender sequence number (one period ~ one tick);
    - latency: released at receipt + max(0, latency + (2 uniform(seed, "radio/jitter_ms",
      q, s, slot) - 1) jitter) wall seconds. Receipt is when the robot took the beacon
      from its subscription, so it lags the arrival by up to one period.
    Released beacons are held latest per sender and forgotten once older than
    max_beacon_age periods (age from receipt: the receiver's only clock for the send).
    """

    def __init__(self, model: RadioModel, slot: int, timing: RealtimeTiming) -> None:
        self.model = model
        self.slot = slot
        self.timing = timing
        self.max_age = model.max_age * timing.period
        self.counts = dict.fromkeys(RADIO_COUNTS, 0)
        self._newest: dict[int, int] = {}  # sender -> newest sequence number received
        self._flight: list[_Flight] = []
        self._held: dict[int, _Flight] = {}  # sender -> latest released beacon
        self._burst: dict[int, tuple[int, bool]] = {}  # sender -> (seq observed, bad)

    @property
    def in_flight(self) -> int:
        return len(self._flight)

    def receive(
        self, beacons: Sequence[messages.Beacon], now: float, own_true_x: np.ndarray
    ) -> None:
        """Take beacons drained at wall time `now`; own_true_x (2,) is this robot's newest
        true position (m). The robot's own beacons are ignored (not counted)."""
        # Most beacons of the 3 x 3 cells are out of range: cut them in plain Python
        # floats (the range rule of agent.radio, the same IEEE operations) before numpy.
        ox, oy = own_true_x.tolist()
        reach2 = self.model.comm_range * self.model.comm_range
        fresh = []
        for b in sorted(beacons, key=lambda b: (b.sender, b.tick)):
            if b.sender == self.slot:
                continue
            self.counts["received"] += 1
            if b.tick <= self._newest.get(b.sender, -1):
                self.counts["reordered"] += 1
                continue
            self._newest[b.sender] = b.tick
            sx, sy = b.true_x.tolist()
            dx, dy = sx - ox, sy - oy
            if dx * dx + dy * dy <= reach2:
                fresh.append(b)
            else:
                self.counts["out_of_range"] += 1
        if not fresh:
            return
        senders = np.array([b.sender for b in fresh], np.int64)
        seqs = np.array([b.tick for b in fresh], np.int64)
        delivered = self._delivered(senders, seqs)
        self.counts["lost"] += int(len(fresh) - delivered.sum())
        delay = np.full(len(fresh), self.timing.latency)
        if self.timing.jitter > 0.0:
            u = streams.uniform(self.model.seed, "radio/jitter_ms", seqs, senders, self.slot)
            delay = np.maximum(delay + (2.0 * u - 1.0) * self.timing.jitter, 0.0)
        for b, ok, d in zip(fresh, delivered, delay, strict=True):
            if ok:
                self._flight.append(_Flight(now + float(d), now, b.sender, b.tick, b.beacon))

    def _delivered(self, senders: np.ndarray, seqs: np.ndarray) -> np.ndarray:
        """The loss decision per beacon (senders, seqs sorted by sender then seq)."""
        m = self.model
        if m.loss == 0.0 and m.burst is None:
            return np.ones(len(senders), bool)
        p_loss = np.full(len(senders), m.loss)
        if m.burst is not None:
            p_loss = np.where(self._burst_states(senders, seqs), m.burst.loss_bad, m.loss)
        u = streams.uniform(m.seed, "radio/loss", seqs, senders, self.slot)
        return u >= p_loss

    def _burst_states(self, senders: np.ndarray, seqs: np.ndarray) -> np.ndarray:
        """Gilbert-Elliott state of each link at each beacon, stepping each sender's chain
        in sequence order (the same exact dk-step rule as agent.radio)."""
        bad = np.zeros(len(senders), bool)
        for i, (s, q) in enumerate(zip(senders.tolist(), seqs.tolist(), strict=True)):
            last = self._burst.get(s)
            seen = np.array([last is not None])
            last_bad = np.array([last is not None and last[1]])
            since = np.array([0 if last is None else q - last[0]])
            p_bad = burst_bad_probability(self.model.burst, seen, last_bad, since)[0]
            u = streams.uniform(self.model.seed, "radio/burst", q, s, self.slot)
            bad[i] = bool(u < p_bad)
            self._burst[s] = (q, bool(bad[i]))
        return bad

    def inbox(self, now: float) -> Neighbours:
        """Release what is due at `now`, forget what is too old, give the held beacons as
        a batch of one (ascending sender; age in whole periods since receipt)."""
        due = [f for f in self._flight if f.release <= now]
        if due:
            self._flight = [f for f in self._flight if f.release > now]
            for f in sorted(due, key=lambda f: f.seq):
                if now - f.received > self.max_age:
                    self.counts["expired"] += 1
                    continue
                self.counts["heard"] += 1
                held = self._held.get(f.sender)
                if held is None or f.seq > held.seq:
                    self._held[f.sender] = f
        for s in [s for s, f in self._held.items() if now - f.received > self.max_age]:
            del self._held[s]
        senders = sorted(self._held)
        k = len(senders)
        if not k:
            return Neighbours.empty(1)
        rows = np.array([self._held[s].beacon for s in senders])
        age = np.array([(now - self._held[s].received) // self.timing.period for s in senders])
        return Neighbours(
            np.ascontiguousarray(rows.T).reshape(BEACON_WIDTH, k, 1),
            np.ones((k, 1), bool),
            age.astype(np.int64).reshape(k, 1),
        )


class RealtimeRobot:
    """A real-time robot's local state: controller memory, newest state, radio. No zenoh.

    Its own counts: field_failures (queries without a usable answer within a period),
    overruns (iterations that ended after the next was due), skipped_states (states that
    were never used: a newer one came first), idle_loops (iterations without a new
    state, which publish nothing)."""

    def __init__(self, scn: Scenario, slot: int, n: int, time_scale: float, x0: np.ndarray) -> None:
        self.scn = scn
        self.slot = slot
        self.n = n
        self.timing = RealtimeTiming.from_scenario(scn, time_scale)
        self.params = ControllerParams.from_scenario(scn)
        self.radio = RealtimeRadio(RadioModel.from_scenario(scn), slot, self.timing)
        self.rho = np.full(1, scn.sph.rho0)
        self.state: messages.State | None = None
        self.true_x = np.asarray(x0, dtype=float)
        self.direction = np.zeros(2)
        self.direction_tick = -1  # the state tick `direction` was asked for
        self.field_failures = 0
        self.overruns = 0
        self.skipped_states = 0
        self.idle_loops = 0

    def take(self, state: messages.State) -> bool:
        """Keep `state` if it is newer than the one held; True if it was kept."""
        if self.state is not None:
            if state.tick <= self.state.tick:
                return False
            self.skipped_states += state.tick - self.state.tick - 1
        self.state = state
        self.true_x = state.true_x
        return True

    def step(self, now: float) -> ControlOutput:
        """The control of the held state, with what the radio has released at `now`."""
        assert self.state is not None
        own = RobotState(self.state.x[None], self.state.v[None], self.rho)
        out = control_law(self.params, own, self.radio.inbox(now), self.direction[None])
        self.rho = out.rho
        return out

    def counts(self, malformed: int) -> dict[str, int]:
        """messages.REALTIME_COUNTS of this robot; `malformed` from its message layer."""
        return self.radio.counts | {
            "malformed": malformed,
            "field_failures": self.field_failures,
            "overruns": self.overruns,
            "skipped_states": self.skipped_states,
            "idle_loops": self.idle_loops,
        }


class RealtimeLink(Link):
    """node.Link for a real-time robot: the same beacon cells and publishers, with a
    newest-state ring instead of a FIFO of states, one field query attempt per state that
    may take at most one period, beacons handed to the radio with their receipt time, and
    RealtimeControl reports."""

    def __init__(
        self,
        session: zenoh.Session,
        run: str,
        robot: RealtimeRobot,
        secret: bytes,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        # The robot stands in for a RobotNode: Link reads only its scn and slot.
        super().__init__(session, run, robot, secret)
        self.robot = robot
        self.clock = clock
        self._taken: list[messages.Beacon] = []
        self.states.undeclare()
        self.states = session.declare_subscriber(
            wire.state_key(run, robot.slot), zenoh.handlers.RingChannel(STATE_RING)
        )
        # A lock-step robot retries up to FIELD_ATTEMPTS long timeouts; a real-time one
        # asks once per state and waits one period at most. Retries would only add load
        # to a service that is late because it is overloaded.
        self.querier.undeclare()
        self.querier = session.declare_querier(wire.field_key(run), timeout=robot.timing.period)
        self.stop: messages.Stop | None = None

    def _take(self, beacon: messages.Beacon) -> None:
        self._taken.append(beacon)

    def drain_beacons(self) -> None:
        """Every beacon waiting in the subscriptions goes to the radio, stamped now."""
        super().drain_beacons()
        taken, self._taken = self._taken, []
        self.robot.radio.receive(taken, self.clock(), self.robot.true_x)

    def drain_states(self) -> bool:
        """Take the newest well-formed state (or note the stop): True if it is new."""
        new = False
        while (sample := self.states.handler.try_recv()) is not None:
            try:
                message = messages.decode_state(sample.payload.to_bytes())
            except wire.MalformedMessage as err:
                self.counts.count_malformed(err)
                continue
            self.counts.count_ok()
            if isinstance(message, messages.Stop):
                self.stop = message
            else:
                new = self.robot.take(message) or new
        return new

    def direction(self, xy: np.ndarray) -> np.ndarray | None:
        """E/|E| (2,) at xy from the field service, or None (no answer within the period,
        an error reply or a malformed one; why is in `problem`)."""
        request = wire.encode_field_request(xy, batch=False)
        self.problem = "no field service"
        for reply in self.querier.get(payload=request):
            if reply.ok is None:
                self.problem = f"error reply: {reply.err.payload.to_string()}"
                continue
            try:
                return wire.decode_field_reply(reply.ok.payload.to_bytes()).E[0]
            except wire.MalformedMessage as err:
                self.counts.count_malformed(err)
                self.problem = f"malformed reply: {err}"
        return None

    def ask_field(self) -> None:
        """E/|E| at the held state's sensed x, once per state; the last one on failure."""
        state = self.robot.state
        if state is None or state.tick == self.robot.direction_tick:
            return
        direction = self.direction(state.x)
        if direction is None:
            self.robot.field_failures += 1
        else:
            self.robot.direction = direction
        self.robot.direction_tick = state.tick  # a failure is not retried for this state

    def ready(self) -> None:
        """The lock-step ready control: subscribed, waiting for the first state (with the
        pid, so the orchestrator can signal this process)."""
        rho = float(self.robot.rho[0])
        c = messages.Control(
            messages.READY_TICK,
            self.robot.slot,
            np.zeros(2),
            rho,
            self.counts.malformed,
            pid=os.getpid(),
            secret=self.secret,
        )
        self.control.put(messages.encode_control(c))

    def report(self, tick: int, u: np.ndarray, rho: float) -> None:
        state = self.robot.state
        assert state is not None
        counts = self.robot.counts(self.counts.malformed)
        c = messages.RealtimeControl(tick, state.tick, self.robot.slot, u, rho, counts, self.secret)
        self.control.put(messages.encode_realtime_control(c))


def yield_to_the_world(nice: int = ROBOT_NICE) -> None:
    """Lower this process's CPU priority: its nice value and, under Linux autogroup
    scheduling (every robot is its own session, hence its own group), its group's. In
    real time the world must not wait: when the robots ask for more CPU than there is,
    the physics clock, the router (in the orchestrator) and the field service keep their
    schedule and the robots fall behind, as slow robots would. Lowering one's own priority
    needs no privilege; where it is not possible the robot runs as it is."""
    with contextlib.suppress(OSError):
        os.nice(nice)
    with contextlib.suppress(OSError):
        Path("/proc/self/autogroup").write_text(f"{nice}\n")


def serve_realtime(
    session: zenoh.Session,
    run: str,
    assignment: messages.Assignment,
    scn: Scenario,
    secret: bytes,
) -> int:
    """Run the robot's own loop until the orchestrator says stop; every control carries
    `secret` (the one of this process's hello: agent.node.wait_assignment)."""
    a = assignment
    yield_to_the_world()
    robot = RealtimeRobot(scn, a.slot, a.n, a.time_scale, a.x0)
    link = RealtimeLink(session, run, robot, secret)
    link.subscribe_around(a.x0)
    link.ready()
    period = robot.timing.period
    loop = 0
    deadline = time.monotonic()
    while True:
        new = link.drain_states()
        if link.stop is not None:
            break
        if robot.state is not None:
            link.drain_beacons()
        if new:
            link.ask_field()
            out = robot.step(time.monotonic())
            link.subscribe_around(robot.true_x)
            link.send(loop, out, robot.true_x)
            loop += 1
        elif robot.state is not None:
            # Nothing new to sense (the world is behind): no control, no beacon. A robot
            # never outruns the world, so a slow world is not flooded by its robots.
            robot.idle_loops += 1
        deadline += period
        now = time.monotonic()
        if now > deadline:
            if robot.state is not None:
                robot.overruns += 1
            deadline = now  # no catching up: the next iteration starts at once
        else:
            time.sleep(deadline - now)
    if link.stop.reason == messages.KILLED:
        os._exit(137)  # a kill fault on a robot the orchestrator cannot signal: die now
    c, cpu = robot.counts(link.counts.malformed), os.times()
    print(
        f"agent {a.slot}: stopped ({link.stop.reason}); realtime, {loop} controls, loop "
        f"period {period * 1e3:.1f} ms; "
        + ", ".join(f"{k.replace('_', ' ')} {c[k]}" for k in messages.REALTIME_COUNTS)
        + f", beacons in flight {robot.radio.in_flight}"
        + (f" (last field failure: {link.problem})" if c["field_failures"] else "")
        + f"; cpu {cpu.user + cpu.system:.2f} s",
        file=sys.stderr,
        flush=True,
    )
    return 0
