"""The in-process engine: every robot's controller, the radio and the world in one process.

One tick k (docs/architecture.md, "A lock-step tick"):
1. each robot's radio releases the beacons due at k (sent at k-1 or earlier);
2. each robot senses its state (the true state plus `[sensing]` noise,
   orchestrator.sim.sensing), gets the field direction at its sensed position and
   computes its control and beacon_k
   (agent.controller, all robots as one batch);
3. the channel hands beacon_k to the radios of the robots in range at k (true
   distance), which draw loss and latency (agent.radio);
4. the world integrates to k + 1 (orchestrator.sim.physics).
The controller, the field sampler and the radio are elementwise or keyed per link, so
this batch of all robots computes the same bits as one process per robot would, and a
scenario with its seed always gives the same trajectory.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from fluidswarm.agent.controller import ControllerParams, ControlOutput, RobotState, control
from fluidswarm.agent.radio import Radio, RadioModel, squared_distance
from fluidswarm.common.faults import ChannelState, Schedule
from fluidswarm.common.geometry import start_positions
from fluidswarm.common.scenario import Scenario
from fluidswarm.orchestrator.sim.channel import Channel
from fluidswarm.orchestrator.sim.physics import World
from fluidswarm.orchestrator.sim.proximity import PairList, Pairs
from fluidswarm.orchestrator.sim.sensing import sense

SKIN_H = 0.5
"""Verlet skin of the pair list, in h: larger means fewer rebuilds but more candidates."""


class DirectionField(Protocol):
    def direction(self, xy: np.ndarray) -> np.ndarray:
        """E/|E| (n, 2) at points (n, 2); 0 where there is no direction (the band)."""
        ...


class FrameSink(Protocol):
    def append(
        self, tick: int, t: float, x: np.ndarray, v: np.ndarray, rho: np.ndarray
    ) -> None: ...


@dataclass
class Frames:
    """An in-memory FrameSink keeping every `every`-th tick and the last one."""

    every: int = 1

    def __post_init__(self) -> None:
        self.tick: list[int] = []
        self.x: list[np.ndarray] = []
        self.v: list[np.ndarray] = []
        self.rho: list[np.ndarray] = []
        self._last: tuple[int, np.ndarray, np.ndarray, np.ndarray] | None = None

    def append(self, tick: int, t: float, x: np.ndarray, v: np.ndarray, rho: np.ndarray) -> None:
        frame = (tick, x.copy(), v.copy(), rho.copy())
        if tick % self.every == 0:
            self._keep(frame)
            self._last = None
        else:
            self._last = frame

    def _keep(self, frame: tuple[int, np.ndarray, np.ndarray, np.ndarray]) -> None:
        self.tick.append(frame[0])
        self.x.append(frame[1])
        self.v.append(frame[2])
        self.rho.append(frame[3])

    def arrays(self, dt: float) -> dict[str, np.ndarray]:
        """tick (T,), t (T,) s, x, v (T, N, 2), rho (T, N)."""
        if self._last is not None:
            self._keep(self._last)
            self._last = None
        tick = np.asarray(self.tick, dtype=np.int64)
        return {
            "tick": tick,
            "t": tick * dt,
            "x": np.stack(self.x),
            "v": np.stack(self.v),
            "rho": np.stack(self.rho),
        }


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
    """All robots of a scenario in one process, from tick 0, with its fault schedule."""

    def __init__(self, scn: Scenario, field: DirectionField) -> None:
        self.scn = scn
        self.field = field
        self.params = ControllerParams.from_scenario(scn)
        x0 = start_positions(scn)
        n = len(x0)
        self.n = n
        self.world = World(scn, x0)
        self.radio = Radio(RadioModel.from_scenario(scn), np.arange(n), n)
        self.channel = Channel(self.radio, n)
        self.schedule = Schedule.from_scenario(scn)
        comm = scn.control.comm_range
        self.pairs = PairList(comm, SKIN_H * scn.sph.h)
        self.rho = np.full(n, scn.sph.rho0)  # the continuity form's rho(0) (A1)
        self.alive = np.ones(n, bool)
        self.active = np.ones(n, bool)  # alive and not frozen at this tick
        self.fresh = np.zeros(n, bool)  # restarted at this tick: heard nothing yet
        self.last_direction = np.zeros((n, 2))  # what each robot last got from the field
        self.outage = False
        self.faults = FaultLog(n)
        self.tick = 0
        self._outbox: Outbox | None = None

    def _apply_faults(self) -> None:
        """The schedule's changes at this tick (before anything of the tick happens)."""
        if self.schedule.empty:
            self.active = self.alive.copy()  # e.g. after a deadline miss, or a crash
            return
        for event in self.schedule.events_at(self.tick):
            robots = np.array(event.robots, np.int64)
            if event.kind == "kill":
                self._kill(robots)
            else:
                self._restart(robots)
        frozen = self.schedule.frozen_at(self.tick, self.n)
        self.faults.frozen_ticks += frozen & self.alive
        self.active = self.alive & ~frozen
        self._set_outage(self.schedule.outage_at(self.tick))

    def _kill(self, robots: np.ndarray) -> None:
        robots = robots[self.alive[robots]]
        self.alive[robots] = False
        self.world.v[robots] = 0.0  # its motors stop: it stays where it died
        self.faults.deaths[robots] += 1
        self.faults.log(self.tick, "kill", robots)

    def _restart(self, robots: np.ndarray) -> None:
        """Back with empty state: density rho0, no beacons, no field answer yet."""
        self.alive[robots] = True
        self.fresh[robots] = True
        self.rho[robots] = self.scn.sph.rho0
        self.last_direction[robots] = 0.0
        self.radio.forget(robots)
        self.faults.restarts[robots] += 1
        self.faults.log(self.tick, "restart", robots)

    def _set_outage(self, down: bool) -> None:
        if down != self.outage:
            self.faults.log(self.tick, "field_outage" if down else "field_back", [])
        self.outage = down

    def deliver(self) -> None:
        """Step 3 of the previous tick: its beacons reach the robots that listen now
        (done by `step`; a no-op once done)."""
        box = self._outbox
        if box is None:
            return
        listening = self.active & ~self.fresh
        self.channel.broadcast(
            box.tick,
            box.pairs,
            box.d2,
            box.beacon,
            x=box.x,
            sending=box.sending,
            listening=listening,
            channel=box.channel,
        )
        self._outbox = None

    def sensed(self) -> tuple[np.ndarray, np.ndarray]:
        """What the robots sense of their own state now (orchestrator.sim.sensing)."""
        return sense(self.scn.sensing, self.scn.seed, self.tick, self.world.x, self.world.v)

    def _directions(self, x: np.ndarray) -> np.ndarray:
        """The field answer each robot uses at its sensed position x: its last one during
        an outage."""
        if not self.outage:
            d = self.field.direction(x)
            if self.active.all():
                self.last_direction = d
            else:
                self.last_direction = np.where(self.active[:, None], d, self.last_direction)
        else:
            self.faults.field_failures += self.active
        return self.last_direction

    def _think(self) -> ControlOutput:
        """Steps 1-2 of tick k: every robot's control and beacon from its local view."""
        nbrs = self.radio.inbox(self.tick)
        x, v = self.sensed()
        return control(self.params, RobotState(x, v, self.rho), nbrs, self._directions(x))

    def _pairs(self) -> tuple[Pairs, np.ndarray]:
        """Candidate pairs at this tick and their squared true distances (m^2)."""
        x = self.world.x
        pairs = self.pairs.update(x)
        return pairs, squared_distance(x.take(pairs.i, axis=0), x.take(pairs.j, axis=0))

    def _record(self, sink: FrameSink | None, rho: np.ndarray) -> None:
        if sink is not None:
            t = self.tick * self.scn.time.dt
            sink.append(self.tick, t, self.world.x, self.world.v, rho)

    def step(self, sink: FrameSink | None = None) -> None:
        """One tick: faults, hear, think, broadcast, integrate; the state goes to sink."""
        self._apply_faults()
        self.deliver()
        self.fresh[:] = False
        out = self._think()
        acting = self.active
        self.rho = out.rho if acting.all() else np.where(acting, out.rho, self.rho)
        self._record(sink, self.rho)
        pairs, d2 = self._pairs()
        self.world.account_pairs(d2)
        channel = self.schedule.channel_at(self.tick)
        # Positions are only read for the channel's zones and cuts.
        x = self.world.x if channel.plain else self.world.x.copy()
        self._outbox = Outbox(self.tick, pairs, d2, out.beacon, x, acting.copy(), channel)
        u = out.u if acting.all() else np.where(acting[:, None], out.u, 0.0)
        self.world.step(u)
        self.tick += 1

    def run(
        self,
        ticks: int | None = None,
        sink: FrameSink | None = None,
        progress: Callable[[int], None] | None = None,
    ) -> RunSummary:
        """Run `ticks` ticks (default: the scenario's duration), then record the final
        state (its density from one more evaluation; nothing is sent or integrated).

        progress(n) is called with the number of ticks done since its previous call.
        """
        ticks = self.scn.ticks if ticks is None else ticks
        every = max(1, ticks // 200)
        start = time.perf_counter()
        for k in range(ticks):
            self.step(sink)
            if progress is not None and (k + 1) % every == 0:
                progress(every)
        # The last tick's beacons go to the radios now (the final densities use them,
        # the ledger accounts for them) with the last tick's listeners: a later run()
        # would use the same, unless a fault falls exactly on the tick it goes on from.
        self.deliver()
        self._record(sink, self._final_rho())
        self.world.account_pairs(self._pairs()[1])
        wall = time.perf_counter() - start
        if progress is not None and ticks % every:
            progress(ticks % every)
        events = self.world.log.as_events()
        if not np.isfinite(events["min_pair_distance"]):
            events["min_pair_distance"] = None
        ledger = self.channel.ledger_dict(self._late_beacons()) | {
            "faults": self.faults.as_dict(self.alive)
        }
        return RunSummary(events, ledger, ticks, wall)

    def _late_beacons(self) -> dict[tuple[int, int], int]:
        """Beacons per (sender, receiver) that came after their tick was heard: none in
        one process (robot processes report theirs, orchestrator.emulation)."""
        return {}

    def _final_rho(self) -> np.ndarray:
        """The densities of the last recorded frame: each active robot's from one more
        evaluation with what its radio holds (nothing is committed), the others'
        unchanged."""
        nbrs = self.radio.inbox(self.tick)
        x, v = self.sensed()
        out = control(self.params, RobotState(x, v, self.rho), nbrs, self.last_direction)
        return np.where(self.active, out.rho, self.rho)
