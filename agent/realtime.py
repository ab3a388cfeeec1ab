"""One robot in real-time mode (`run --engine processes --realtime`): its own loop, its own
radio layer, wall-clock latency (docs/architecture.md, "Real-time mode").

The physics runs on the wall clock and publishes a state to every robot at each control
step (every `period` ticks, dt period / time_scale wall seconds apart). The robot's loop
is driven by them: it waits for a state, and then
1. takes the newest state it has received (sensed x, v for the controller, true x for the
   radio layer; a RingChannel keeps only the newest few, so a slow robot has no backlog:
   the states it never used are counted as skipped);
2. drains its beacon subscriptions into its radio layer (`RealtimeRadio`), which cuts by
   true range, draws loss from the keyed streams and holds each beacon until its release
   wall time (latency_ms + keyed jitter_ms);
3. when its controller uses the field, takes E/|E| at the sensed x from its field tile
   or the field service (agent.fieldcache; a query waits one period at most; on failure
   it counts and keeps the last direction), runs its controller's step (agent/runtime.py,
   as in lock-step), publishes its beacon (unless the controller is silent) on the cell
   of its true position (agent.transport) with its true position and the state's tick,
   then its control (messages.RealtimeControl, with its cumulative counts).
A robot never outruns the world (it computes once per state), and a robot that cannot
keep up skips states; the orchestrator holds each control until the next one arrives
(zero-order hold) and says when the robots fall behind (control ages, skipped states).

Nothing here uses a process-global RNG: every draw is common.streams keyed by (seed,
sender, receiver, the tick of the sender's state). Which beacons arrive and when depends
on the wall clock, so a real-time run is not repeatable; given the beacons a robot
received, its loss decisions are.
"""

from __future__ import annotations

import contextlib
import os
import time
from collections import deque
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

from fluidswarm.agent import profile
from fluidswarm.agent.controller import Controller, Heard
from fluidswarm.agent.fieldcache import FieldCache
from fluidswarm.agent.lockstep import failure
from fluidswarm.agent.receiver import LinkBursts
from fluidswarm.agent.runtime import RobotRuntime
from fluidswarm.agent.switching import Programs
from fluidswarm.agent.transport import Transport
from fluidswarm.common import messages, streams
from fluidswarm.common.errors import ControllerError
from fluidswarm.common.robotconfig import RadioModel, RobotConfig

IDLE_PERIODS = 10
"""A wait for the next state longer than this many periods counts as an idle loop."""
ROBOT_NICE = 19
"""How much a real-time robot lowers its own CPU priority (see `yield_to_the_world`)."""
PROFILE = profile.from_env(parts=profile.REALTIME_PARTS)
"""Per-part CPU and the times of each step (agent/profile.py): profile.OFF, whose calls do
nothing, unless FLUIDSWARM_PROFILE is set."""

RADIO_COUNTS = ("received", "out_of_range", "reordered", "lost", "heard", "expired")
"""The radio layer's counts, each since the robot started:
received: well-formed beacons of other robots taken from the subscriptions;
out_of_range: of those, farther than comm_range (sender's attached true position at send
  time, this robot's newest true position when it took the beacon);
reordered: not newer than a beacon already received from the same sender (dropped);
lost: in range and dropped by the loss draw (burst state included);
heard: released to the controller at or after their release time;
expired: due, but already older than max_beacon_age ticks when released (dropped).
Beacons still in flight are the rest: received - out_of_range - reordered - lost - heard
- expired."""


class _Flight(NamedTuple):
    """A delivered beacon waiting for its release wall time (s); seq: the tick of the
    sender's state it was computed from."""

    release: float
    sender: int
    seq: int
    beacon: tuple[float, ...]


class RealtimeRadio:
    """The receiving radio layer of one robot (slot `slot`) in real time. Pure: no zenoh,
    no clock of its own (every call gets `now`, wall seconds on one monotonic clock).

    Per beacon of sender s computed from its state of tick q, in range:
    - loss: lost if uniform(seed, "radio/loss", q, s, slot) < loss, the lock-step
      stream; with a Gilbert-Elliott burst model the chain steps from one beacon of the
      sender to the next by the exact dk-step rule (dk = the ticks between them);
    - latency: released at receipt + max(0, latency + (2 uniform(seed, "radio/jitter_ms",
      q, s, slot) - 1) jitter) wall seconds. Receipt is when the robot took the beacon
      from its subscription (at its next control step).
    Released beacons are held latest per sender and forgotten once older than
    max_beacon_age ticks: the tick of the robot's own newest state minus the tick the
    beacon's sender computed it from, the world's clock that both robots read.
    """

    def __init__(self, model: RadioModel, slot: int) -> None:
        self.model = model
        self.slot = slot
        self.latency = model.latency_ms * 1e-3
        self.jitter = model.jitter_ms * 1e-3
        self.counts = dict.fromkeys(RADIO_COUNTS, 0)
        self._newest: dict[int, int] = {}  # sender -> newest sequence number received
        self._flight: list[_Flight] = []
        self._held: dict[int, _Flight] = {}  # sender -> latest released beacon
        self._bursts = LinkBursts(model, slot) if model.burst is not None else None

    @property
    def in_flight(self) -> int:
        return len(self._flight)

    def receive(
        self, beacons: Sequence[messages.Beacon], now: float, own_true_x: tuple[float, float]
    ) -> None:
        """Take beacons drained at wall time `now`; own_true_x is this robot's newest true
        position (m). The robot's own beacons are ignored (not counted)."""
        ox, oy = own_true_x
        reach2 = self.model.comm_range * self.model.comm_range
        m = self.model
        for b in sorted(beacons, key=lambda b: (b.sender, b.tick)):
            s, q = b.sender, b.tick
            if s == self.slot:
                continue
            self.counts["received"] += 1
            if q <= self._newest.get(s, -1):
                self.counts["reordered"] += 1
                continue
            self._newest[s] = q
            dx, dy = b.true_x[0] - ox, b.true_x[1] - oy
            if dx * dx + dy * dy > reach2:
                self.counts["out_of_range"] += 1
                continue
            if m.loss > 0.0 or self._bursts is not None:
                bad = self._bursts is not None and self._bursts.bad(s, q)
                p_loss = self._bursts.burst.loss_bad if bad else m.loss
                if streams.uniform_one(m.seed, "radio/loss", q, s, self.slot) < p_loss:
                    self.counts["lost"] += 1
                    continue
            delay = self.latency
            if self.jitter > 0.0:
                u = streams.uniform_one(m.seed, "radio/jitter_ms", q, s, self.slot)
                delay = max(delay + (2.0 * u - 1.0) * self.jitter, 0.0)
            self._flight.append(_Flight(now + delay, s, q, b.beacon))

    def inbox(self, now: float, tick: int) -> list[Heard]:
        """Release what is due at wall time `now`, forget what is older than max_age
        ticks at the robot's state tick `tick`, give the held beacons (sender, age: `tick`
        minus the tick of the sender's state, values) in ascending sender slot."""
        oldest = tick - self.model.max_age
        due = [f for f in self._flight if f.release <= now]
        if due:
            self._flight = [f for f in self._flight if f.release > now]
            for f in sorted(due, key=lambda f: f.seq):
                if f.seq < oldest:
                    self.counts["expired"] += 1
                    continue
                self.counts["heard"] += 1
                held = self._held.get(f.sender)
                if held is None or f.seq > held.seq:
                    self._held[f.sender] = f
        for s in [s for s, f in self._held.items() if f.seq < oldest]:
            del self._held[s]
        held, make = self._held, tuple.__new__  # Heard's own __new__ only costs more
        return [make(Heard, (s, tick - held[s].seq, held[s].beacon)) for s in sorted(held)]


PACE_STATES = 16
"""How many of its newest states a robot times to know the world's period (`Pace`)."""


class Pace:
    """The world's control period in wall seconds as this robot sees it: over the newest
    PACE_STATES states it took, the wall time from the first to the last, per control
    period between their ticks (a state skipped is a period all the same). The assigned
    period (the time scale at admission) holds until two states came: `--time-scale
    auto` changes the scale while the robots run, and a robot's overruns and idle loops
    are judged against the period of the states it is given, not the one it was told."""

    def __init__(self, assigned: float, steps: int) -> None:
        """assigned: wall s between two states at admission; steps: ticks between two."""
        self.assigned = assigned
        self.steps = steps
        self._seen: deque[tuple[int, float]] = deque(maxlen=PACE_STATES)

    def saw(self, tick: int, now: float) -> None:
        """A state of `tick` taken at wall time `now` (s, monotonic)."""
        self._seen.append((tick, now))

    @property
    def period(self) -> float:
        if len(self._seen) < 2:
            return self.assigned
        (k0, t0), (k1, t1) = self._seen[0], self._seen[-1]
        return (t1 - t0) * self.steps / (k1 - k0) if k1 > k0 else self.assigned


class RealtimeRobot:
    """A real-time robot's local state: controller, newest state, radio. No zenoh.

    Its own counts: field_failures (states without a usable field answer), overruns
    (control steps that took longer than one period, wall, the world's as `pace` sees
    it), skipped_states (states that were never used: a newer one came first),
    idle_loops (waits for a state that took longer than ten periods: the world is
    behind or stalled)."""

    def __init__(
        self,
        config: RobotConfig,
        slot: int,
        x0: tuple[float, float],
        cls: type[Controller],
        start_tick: int = 0,
        secret: bytes = messages.NO_SECRET,
        wall_period: float | None = None,
    ) -> None:
        """secret: this process's slot secret, which authenticates switches; wall_period:
        the wall s between two states at the assigned time scale (default: scale 1),
        where `pace` starts."""
        self.slot = slot
        self.period = config.period  # ticks between two states
        self.dt = config.dt
        self.radio = RealtimeRadio(config.radio, slot)
        self.runtime = RobotRuntime.of_config(cls, slot, config, start_tick)
        self.programs = Programs(config, cls, slot, secret)
        assigned = config.period * config.dt if wall_period is None else wall_period
        self.pace = Pace(assigned, config.period)
        self.state: messages.State | None = None
        self.true_x = x0
        self.direction: tuple[float, float] | None = None  # the field answer for `state`
        self.overruns = 0
        self.skipped_states = 0
        self.idle_loops = 0

    @property
    def field_failures(self) -> int:
        return self.runtime.field_failures

    def take(self, state: messages.State) -> bool:
        """Keep `state` if it is newer than the one held; True if it was kept."""
        if self.state is not None:
            if state.tick <= self.state.tick:
                return False
            self.skipped_states += (state.tick - self.state.tick) // self.period - 1
        self.state = state
        self.true_x = state.true_x
        return True

    def steer(self, direction: tuple[float, float] | None) -> None:
        """The field answer for the held state (None: none came; the last one stays)."""
        self.direction = direction

    def step(self, now: float) -> tuple[tuple[float, float], tuple[float, ...] | None, tuple]:
        """(u, beacon or None, telemetry) of the held state, with what the radio has
        released at `now`."""
        s = self.state
        assert s is not None
        heard = self.radio.inbox(now, s.tick)
        return self.runtime.step(
            s.tick, s.tick * self.dt, s.x, s.v, heard, s.bodies, self.direction
        )

    def counts(self, malformed: int) -> dict[str, int]:
        """messages.REALTIME_COUNTS of this robot; `malformed` from its transport."""
        return self.radio.counts | {
            "malformed": malformed,
            "switches_refused": self.programs.refused,
            "field_failures": self.field_failures,
            "overruns": self.overruns,
            "skipped_states": self.skipped_states,
            "idle_loops": self.idle_loops,
        }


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
    transport: Transport,
    assignment: messages.Assignment,
    secret: bytes,
    period: float,
    cls: type[Controller],
) -> tuple[str, RealtimeRobot, FieldCache, int]:
    """Run a control step of controller `cls` for every new state until the orchestrator
    says stop: (its reason, the robot, its field cache, the controls sent). `period`: the
    wall seconds between two states at the assigned time scale (where the robot's
    `Pace` starts). Every control carries `secret` (the one of this process's hello). A
    ControllerError is sent to the orchestrator as a Failure, then raised."""
    a = assignment
    yield_to_the_world()
    try:
        robot = RealtimeRobot(a.config, a.slot, a.x0, cls, a.start_tick, secret, period)
    except ControllerError as err:
        transport.send_control(failure(a.start_tick, a.slot, err, secret))
        raise
    field = FieldCache(a.config.field_query, transport.field_point, transport.field_tile)
    transport.subscribe_around(*a.x0)
    telemetry = (0.0,) * len(a.config.controller.telemetry)  # the run's layout
    ready = messages.Control(
        messages.READY_TICK, a.slot, (0.0, 0.0), telemetry, 0, pid=os.getpid(), secret=secret
    )
    transport.send_control(messages.encode_control(ready))
    loop = 0
    PROFILE.start()
    while True:
        waited = time.monotonic()
        newest = transport.newest_state()
        started = time.monotonic()
        if isinstance(newest, messages.Stop):
            PROFILE.write(slot=a.slot, pid=os.getpid())
            return newest.reason, robot, field, loop
        if started - waited > IDLE_PERIODS * robot.pace.period:
            robot.idle_loops += 1
        try:
            if transport.switches:
                robot.programs.take(transport.take_switches(), robot.runtime)
        except ControllerError as err:
            transport.send_control(failure(newest.tick, a.slot, err, secret))
            raise
        if not robot.take(newest):
            continue
        robot.pace.saw(newest.tick, started)
        PROFILE.lap("state")
        robot.radio.receive(transport.drain_beacons(), started, robot.true_x)
        PROFILE.lap("beacons")
        uses = robot.runtime.uses_field
        robot.steer(field.direction(*newest.x, newest.field_version) if uses else None)
        PROFILE.lap("field")
        try:
            u, beacon, telemetry = robot.step(time.monotonic())
        except ControllerError as err:
            transport.send_control(failure(newest.tick, a.slot, err, secret))
            raise
        PROFILE.lap("controller")
        for b in transport.subscribe_around(*robot.true_x):
            robot.radio.receive([b], time.monotonic(), robot.true_x)
        PROFILE.lap("subscribe")
        if beacon is not None:
            transport.publish_beacon(newest.tick, beacon, robot.true_x)
        counts = robot.counts(transport.counts.malformed)
        c = messages.RealtimeControl(
            loop, newest.tick, a.slot, u, telemetry, counts, secret, beacon is not None
        )
        transport.send_control(messages.encode_realtime_control(c))
        PROFILE.lap("publish")
        PROFILE.tick()
        PROFILE.mark(newest.tick, waited, started, time.monotonic())
        loop += 1
        # The first step fetches the robot's field tile and meets its neighbours: not
        # what its period is for.
        if loop > 1 and time.monotonic() - started > robot.pace.period:
            robot.overruns += 1
