"""The engine: one tick loop for every way of running the robots.

Two parts are plugged in (docs/architecture.md, "Engines"):
- `Robots`: where a tick's controls come from. In-process (orchestrator.sim.inproc:
  every controller and radio of the swarm in this process, one batch), lock-step robot
  processes (orchestrator.emulation.lockstep_robots) or real-time robot processes
  (orchestrator.emulation.realtime_robots). Faults that act on robots (kill, restart, field
  outage) go through it, so that in emulation they act on real processes.
- `Clock`: what drives the ticks. `Unclocked` runs them back to back (lock-step: as
  fast as the robots answer); orchestrator.sim.clock.WallClock runs them on the wall
  clock at a time scale (real time).

One tick k:
1. the clock lets tick k begin; the fault schedule's changes of tick k act, and robots
   the Robots noticed dead (crashed processes) die;
2. the beacons sent at the previous tick reach the radios of the robots in range that
   listen now (true distances; orchestrator.sim.radio_channel over agent.radio);
3. the Robots think: each active robot senses its state (orchestrator.sim.sensing),
   hears what its radio released and computes its control u and beacon;
4. the frame is recorded (to the run's FrameSink: orchestrator.sim.frames), the pairs
   are accounted (collisions), the beacons of tick k go in the outbox, and the world
   integrates to k + 1 with the controls (orchestrator.sim.physics; a robot that did not
   act is held at zero acceleration).
A scenario with its seed gives the same trajectory bits with in-process and lock-step
robots (tests/test_emulation.py): every draw is keyed, every batch operation elementwise.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from fluidswarm.agent.batch import Bodies
from fluidswarm.agent.radio import Radio, squared_distance
from fluidswarm.common.faults import OWN, ChannelState, RobotEvent, Schedule
from fluidswarm.common.scenario import Scenario
from fluidswarm.orchestrator.sim.frames import FrameSink
from fluidswarm.orchestrator.sim.physics import World
from fluidswarm.orchestrator.sim.proximity import PairList, Pairs
from fluidswarm.orchestrator.sim.radio_channel import Channel
from fluidswarm.orchestrator.sim.sensing import BodySensor, sense

SKIN = 0.25
"""Verlet skin of the pair list, in comm_range (0.5 h at the SPH default 2 h): larger
means fewer rebuilds but more candidates."""


class DirectionField(Protocol):
    def direction(self, xy: np.ndarray) -> np.ndarray:
        """E/|E| (n, 2) at points (n, 2); 0 where there is no direction (the band)."""
        ...


class FaultLog:
    """What the fault schedule did: per robot counters and a time line of events."""

    def __init__(self, n: int) -> None:
        self.deaths = np.zeros(n, np.int64)
        self.restarts = np.zeros(n, np.int64)
        self.frozen_ticks = np.zeros(n, np.int64)
        self.field_failures = np.zeros(n, np.int64)  # ticks a robot got no field answer
        self.events: list[dict[str, Any]] = []

    def log(self, tick: int, kind: str, robots: Any) -> None:
        self.events.append({"tick": tick, "kind": kind, "robots": [int(r) for r in robots]})

    def as_dict(self, alive: np.ndarray) -> dict[str, Any]:
        return {
            "events": self.events,
            "robots": {
                "alive_at_end": alive.tolist(),
                "deaths": self.deaths.tolist(),
                "restarts": self.restarts.tolist(),
                "frozen_ticks": self.frozen_ticks.tolist(),
                "field_failures": self.field_failures.tolist(),
            },
            "totals": {
                "alive_at_end": int(alive.sum()),
                "deaths": int(self.deaths.sum()),
                "restarts": int(self.restarts.sum()),
                "frozen_ticks": int(self.frozen_ticks.sum()),
                "field_failures": int(self.field_failures.sum()),
            },
        }


@dataclass(frozen=True)
class RunSummary:
    """What a run produced besides its frames: physics events, the ledger, timing."""

    events: dict[str, Any]
    ledger: dict[str, Any]
    ticks: int
    wall_seconds: float

    @property
    def ticks_per_second(self) -> float:
        return self.ticks / self.wall_seconds if self.wall_seconds > 0 else float("inf")


@dataclass(frozen=True)
class TickView:
    """What the world gives the robots at tick k: for their controllers the sensed state
    (true state plus `[sensing]` noise: x (n, 2) m, v (n, 2) m/s); for their radio
    layers the tick of the previous control step, the true positions then and its
    channel (the beacons they hear now were sent then), and the true positions now; who
    acts (alive and not frozen), whether the field service is down, and the bodies each
    senses around it (None when `sensing.range` is 0)."""

    tick: int
    heard_tick: int
    x: np.ndarray
    v: np.ndarray
    true_x: np.ndarray
    heard_x: np.ndarray
    heard_channel: ChannelState
    active: np.ndarray
    outage: bool
    bodies: Bodies | None = None


@dataclass(frozen=True)
class Thought:
    """The robots' answer to a TickView: u (n, 2) m/s^2, their telemetry (n, M) for the
    record, which robots answered (n,) bool (a robot that did not is held at zero
    acceleration for the tick, its telemetry kept), which of them got no field answer
    (n,) bool, the beacons (n, W) they broadcast (None: contents not known here, only
    that they were sent) and which robots broadcast one (n,) bool (None: every robot
    that answered)."""

    u: np.ndarray
    telemetry: np.ndarray
    answered: np.ndarray
    field_failed: np.ndarray
    beacon: np.ndarray | None = None
    sent: np.ndarray | None = None


class Robots(Protocol):
    """Where a tick's controls come from, and what the faults on robots act on."""

    n: int
    period: int
    """Ticks between two control steps: the engine asks for controls at ticks 0, period,
    2 period, ... and holds them in between (zero-order hold); 1 asks every tick."""
    radio: Radio | None
    """The radio model the engine's channel feeds with each tick's beacons (true
    distances): the robots' own radios in process, a ledger replay of the robot
    processes' keyed decisions in lock-step, None where no per-link ledger can be kept
    (real time)."""

    def notice(self, tick: int, alive: np.ndarray) -> tuple[list[int], list[int]]:
        """Robots that died on their own since the last tick, and robots that came back
        (a lost link that reconnected), each sorted. Called first in every tick."""
        ...

    def kill(self, slots: np.ndarray) -> None:
        """These alive robots die now (in emulation: their processes)."""
        ...

    def restart(self, slots: np.ndarray, x: np.ndarray, tick: int) -> np.ndarray:
        """Bring these robots back at tick `tick` with empty state (a new controller of
        what they ran) at true positions x (len(slots), 2); the slots that are back."""
        ...

    def switch(self, slots: np.ndarray, tick: int, fault: int) -> None:
        """These alive robots run new software from tick `tick` on: compromise fault
        `fault`'s controller, or with OWN their own again (a restore), a new instance
        (constructed at `tick`) with empty memory; their radio, field answer and motion
        go on."""
        ...

    def set_outage(self, down: bool) -> None:
        """The field service goes down (True) or comes back (False)."""
        ...

    def think(self, view: TickView) -> Thought: ...

    def ledger(self) -> dict[str, Any]:
        """What the Robots add to the run's ledger (e.g. the message layer's counts)."""
        ...


class Clock(Protocol):
    """What drives the ticks."""

    def start(self) -> None: ...

    def wait(self, tick: int) -> None:
        """Return when tick `tick` is due."""
        ...

    def done(self, tick: int) -> None:
        """Tick `tick`'s work is finished."""
        ...

    def ledger(self) -> dict[str, Any]: ...


class Unclocked:
    """Ticks back to back: each starts as soon as the previous one is done (lock-step)."""

    def start(self) -> None:
        pass

    def wait(self, tick: int) -> None:
        pass

    def done(self, tick: int) -> None:
        pass

    def ledger(self) -> dict[str, Any]:
        return {}


@dataclass
class Outbox:
    """Beacons sent at one tick, delivered at the next once it is known who listens."""

    tick: int
    pairs: Pairs
    d2: np.ndarray
    beacon: np.ndarray
    x: np.ndarray
    sending: np.ndarray
    channel: ChannelState


class Engine:
    """The world, the fault schedule and the run loop around a Robots and a Clock."""

    def __init__(
        self,
        scn: Scenario,
        robots: Robots,
        x0: np.ndarray,
        telemetry: int,
        clock: Clock | None = None,
    ) -> None:
        """telemetry: how many floats the controller reports (M)."""
        self.scn = scn
        self.robots = robots
        self.clock = clock or Unclocked()
        n = self.n = len(x0)
        self.world = World(scn, x0)
        self.schedule = Schedule.from_scenario(scn)
        self.channel = None if robots.radio is None else Channel(robots.radio, n)
        self.pairs = PairList(scn.control.comm_range, SKIN * scn.control.comm_range)
        self.sensor = BodySensor(scn) if scn.sensing.range > 0.0 else None
        # The record's telemetry: each robot's of its last control step (none yet: NaN).
        self.telemetry = np.full((n, telemetry), np.nan)
        self.alive = np.ones(n, bool)
        self.active = np.ones(n, bool)  # alive and not frozen at this tick
        self.fresh = np.zeros(n, bool)  # restarted at this tick: heard nothing yet
        self.outage = False
        self.faults = FaultLog(n)
        self.robot_steps = 0  # control steps computed, summed over the robots
        self.tick = 0
        self.u = np.zeros((n, 2))  # the controls held since the last control step
        self._outbox: Outbox | None = None
        self._heard_x = self.world.x.copy()  # true positions at the last control step
        self._heard_tick = -robots.period  # the last control step
        # What each kind of robot event does (common.faults.EVENT_KINDS), by kind: a
        # schedule with a kind that has no action here is refused (ValueError naming it)
        # before the run, never run as another kind.
        self.actions: dict[str, Callable[[np.ndarray, RobotEvent], None]] = {
            "kill": self._kill,
            "restart": self._restart_event,
            "compromise": self._compromise,
            "restore": self._restore,
        }
        for event in self.schedule.events:
            self._action(event)

    # -- faults ----------------------------------------------------------------------

    def _apply_faults(self) -> None:
        """What happened to the robots before tick k: deaths the Robots noticed, then the
        schedule's changes at this tick."""
        died, back = self.robots.notice(self.tick, self.alive)
        if back:
            self.faults.log(self.tick, "rejoined", back)
        if died:
            # Not scheduled: a process crashed or lost its link. Noticed, never waited for.
            self._die(np.array(died, np.int64), "died")
        if self.schedule.empty:
            self.active = self.alive.copy()  # e.g. after a deadline miss, or a crash
            return
        for event in self.schedule.events_at(self.tick):
            self._action(event)(np.array(event.robots, np.int64), event)
        frozen = self.schedule.frozen_at(self.tick, self.n)
        self.faults.frozen_ticks += frozen & self.alive
        self.active = self.alive & ~frozen
        down = self.schedule.outage_at(self.tick)
        if down != self.outage:
            self.robots.set_outage(down)
            self.faults.log(self.tick, "field_outage" if down else "field_back", [])
        self.outage = down

    def _action(self, event: RobotEvent) -> Callable[[np.ndarray, RobotEvent], None]:
        """What the engine does for `event`; ValueError naming a kind it has no action
        for."""
        action = self.actions.get(event.kind)
        if action is None:
            raise ValueError(
                f"unknown robot event kind {event.kind!r} (tick {event.tick}, robots "
                f"{list(event.robots)}): the engine acts on {', '.join(self.actions)}"
            )
        return action

    def _kill(self, robots: np.ndarray, event: RobotEvent) -> None:
        robots = robots[self.alive[robots]]
        self.robots.kill(robots)
        self._die(robots, "kill")

    def _restart_event(self, robots: np.ndarray, event: RobotEvent) -> None:
        self.robots.kill(robots[self.alive[robots]])
        self._restart(self.robots.restart(robots, self.world.x[robots], self.tick))

    def _compromise(self, robots: np.ndarray, event: RobotEvent) -> None:
        self._switch(robots, event.fault, "compromise")

    def _restore(self, robots: np.ndarray, event: RobotEvent) -> None:
        self._switch(robots, OWN, "restore")

    def _switch(self, robots: np.ndarray, fault: int, kind: str) -> None:
        """New software on a running robot (a dead robot stays dead; a restart later
        brings it back with the software it was switched to)."""
        robots = robots[self.alive[robots]]
        if len(robots):
            self.robots.switch(robots, self.tick, fault)
            self.faults.log(self.tick, kind, robots)

    def _die(self, robots: np.ndarray, kind: str) -> None:
        """These robots are dead from now on: their motors stop where they are."""
        self.alive[robots] = False
        self.world.v[robots] = 0.0
        self.faults.deaths[robots] += 1
        self.faults.log(self.tick, kind, robots)

    def _restart(self, robots: np.ndarray) -> None:
        """Back with empty state: a new controller, no beacons, no field answer yet."""
        if not len(robots):
            return
        self.alive[robots] = True
        self.fresh[robots] = True
        self.telemetry[robots] = np.nan
        self.u[robots] = 0.0  # nothing computed yet
        self.faults.restarts[robots] += 1
        self.faults.log(self.tick, "restart", robots)

    # -- one tick --------------------------------------------------------------------

    def deliver(self) -> None:
        """Step 2: the previous control step's beacons reach the radios of the robots that
        listen now (done by `step`; a no-op once done, or without a channel)."""
        box, self._outbox = self._outbox, None
        if box is None or self.channel is None:
            return
        self.channel.broadcast(
            box.tick,
            box.pairs,
            box.d2,
            box.beacon,
            x=box.x,
            sending=box.sending,
            listening=self.active & ~self.fresh,
            channel=box.channel,
        )

    def view(self) -> TickView:
        """What the robots are given at this tick (orchestrator.sim.sensing)."""
        x, v = sense(self.scn.sensing, self.scn.seed, self.tick, self.world.x, self.world.v)
        bodies = None if self.sensor is None else self.sensor.sense(self.tick, self.world.x)
        return TickView(
            self.tick,
            self._heard_tick,
            x,
            v,
            self.world.x,
            self._heard_x,
            self.schedule.channel_at(self._heard_tick),
            self.active,
            self.outage,
            bodies,
        )

    def _pairs(self) -> tuple[Pairs, np.ndarray]:
        """Candidate pairs at this tick and their squared true distances (m^2)."""
        x = self.world.x
        pairs = self.pairs.update(x)
        return pairs, squared_distance(x.take(pairs.i, axis=0), x.take(pairs.j, axis=0))

    def _mixed(self, pairs: Pairs) -> np.ndarray | None:
        """Which candidate pairs join an alive and a dead robot (None: none is dead)."""
        if self.alive.all():
            return None
        return self.alive.take(pairs.i) != self.alive.take(pairs.j)

    def _record(self, sink: FrameSink | None) -> None:
        if sink is not None:
            t = self.tick * self.scn.time.dt
            sink.append(self.tick, t, self.world.x, self.world.v, self.telemetry)

    def step(self, sink: FrameSink | None = None) -> None:
        """One tick: faults; at a control step hear, think and broadcast; record;
        integrate (with the controls of the last control step in between)."""
        self.clock.wait(self.tick)
        self._apply_faults()
        thought = None
        if self.tick % self.robots.period == 0:
            self.deliver()
            self.fresh[:] = False
            thought = self.robots.think(self.view())
            self.faults.field_failures += thought.field_failed
            # A robot that did not answer (deadline) is held at zero acceleration, its
            # telemetry kept.
            self.active &= thought.answered
            self.robot_steps += int(np.count_nonzero(self.active))
            self.u = thought.u
            a = self.active
            tele = thought.telemetry
            self.telemetry = tele if a.all() else np.where(a[:, None], tele, self.telemetry)
        self._record(sink)
        pairs, d2 = self._pairs()
        self.world.account_pairs(d2, self._mixed(pairs))
        if thought is not None:
            self._heard_x, self._heard_tick = self.world.x.copy(), self.tick
            self._post(thought, pairs, d2)
        acting = self.active
        u = self.u if acting.all() else np.where(acting[:, None], self.u, 0.0)
        self.world.step(u)
        self.clock.done(self.tick)
        self.tick += 1

    def _post(self, thought: Thought, pairs: Pairs, d2: np.ndarray) -> None:
        """The beacons of this control step go in the outbox (where a channel is kept)."""
        if self.channel is None:
            return
        channel = self.schedule.channel_at(self.tick)
        beacon = thought.beacon
        if beacon is None:
            beacon = np.zeros((self.n, self.channel.radio.width))
        sending = self.active.copy() if thought.sent is None else self.active & thought.sent
        # Positions are only read for the channel's zones and cuts.
        x = self.world.x if channel.plain else self._heard_x
        self._outbox = Outbox(self.tick, pairs, d2, beacon, x, sending, channel)

    def run(
        self,
        ticks: int | None = None,
        sink: FrameSink | None = None,
        progress: Callable[[int], None] | None = None,
    ) -> RunSummary:
        """Run `ticks` ticks (default: the scenario's duration), then record the final
        state (the telemetry of the last control step; nothing is computed or sent).

        progress(n) is called with the number of ticks done since its previous call.
        """
        ticks = self.scn.ticks if ticks is None else ticks
        every = max(1, ticks // 200)
        start = time.perf_counter()
        self.clock.start()
        for k in range(ticks):
            self.step(sink)
            if progress is not None and (k + 1) % every == 0:
                progress(every)
        # The last tick's beacons go to the radios now (the ledger accounts for them)
        # with the last tick's listeners: a later run() would use the same, unless a
        # fault falls exactly on the tick it goes on from.
        self.deliver()
        self._record(sink)
        pairs, d2 = self._pairs()
        self.world.account_pairs(d2, self._mixed(pairs))
        wall = time.perf_counter() - start
        if progress is not None and ticks % every:
            progress(ticks % every)
        events = self.world.log.as_events()
        # Surface distances (m): robot to robot, robot to wall, the smaller.
        wall_gap = events.pop("min_wall_clearance")
        pair_gap = events["min_pair_distance"] - 2.0 * self.world.radius
        gap = min(wall_gap, pair_gap)
        events["min_clearance"] = float(gap) if np.isfinite(gap) else None
        for key in ("min_pair_distance", "min_dead_distance"):
            if not np.isfinite(events[key]):
                events[key] = None
        events["robot_steps"] = self.robot_steps
        return RunSummary(events, self.ledger(), ticks, wall)

    def ledger(self) -> dict[str, Any]:
        """The run's ledger: per-link radio counts (where kept), faults, and what the
        Robots and the Clock add."""
        own = self.robots.ledger()
        late = own.pop("late_beacons", None)
        links = {} if self.channel is None else self.channel.ledger_dict(late)
        log = self.world.log
        contacts = {
            "robot_wall": log.wall_contacts.tolist(),
            "robot_robot": log.robot_contacts.tolist(),
            "robot_mover": log.mover_contacts.tolist(),
        }
        faults = {"faults": self.faults.as_dict(self.alive), "contacts": contacts}
        return links | own | self.clock.ledger() | faults
