"""The in-process engine: every robot's controller, the radio and the world in one process.

One tick k (docs/architecture.md, "A lock-step tick"):
1. each robot's radio releases the beacons due at k (sent at k-1 or earlier);
2. each robot senses its state (the true state: no sensor noise yet), gets the field
   direction at its sensed position and computes its control and beacon_k
   (agent.controller, all robots as one batch);
3. the channel hands beacon_k to the radios of the robots in range at k (true
   distance), which draw loss and latency (agent.radio);
4. the world integrates to k + 1 (orchestrator.physics).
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

from agent.controller import ControllerParams, ControlOutput, RobotState, control
from agent.radio import Radio, RadioModel, squared_distance
from common.geometry import start_positions
from common.scenario import Scenario
from orchestrator.channel import Channel
from orchestrator.physics import World
from orchestrator.proximity import PairList, Pairs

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


class Engine:
    """All robots of a scenario in one process, from tick 0."""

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
        comm = scn.control.comm_range
        self.pairs = PairList(comm, SKIN_H * scn.sph.h)
        self.rho = np.full(n, scn.sph.rho0)  # the continuity form's rho(0) (A1)
        self.tick = 0

    def _think(self) -> ControlOutput:
        """Steps 1-2 of tick k: every robot's control and beacon from its local view."""
        nbrs = self.radio.inbox(self.tick)
        x, v = self.world.x, self.world.v
        return control(self.params, RobotState(x, v, self.rho), nbrs, self.field.direction(x))

    def _pairs(self) -> tuple[Pairs, np.ndarray]:
        """Candidate pairs at this tick and their squared true distances (m^2)."""
        x = self.world.x
        pairs = self.pairs.update(x)
        return pairs, squared_distance(x.take(pairs.i, axis=0), x.take(pairs.j, axis=0))

    def _record(self, sink: FrameSink | None, out: ControlOutput) -> None:
        if sink is not None:
            t = self.tick * self.scn.time.dt
            sink.append(self.tick, t, self.world.x, self.world.v, out.beacon[:, 4])

    def step(self, sink: FrameSink | None = None) -> None:
        """One tick: think, broadcast, integrate; the state at the tick goes to sink."""
        out = self._think()
        self.rho = out.rho
        self._record(sink, out)
        pairs, d2 = self._pairs()
        self.world.account_pairs(d2)
        self.channel.broadcast(self.tick, pairs, d2, out.beacon)
        self.world.step(out.u)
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
        self._record(sink, self._think())  # nothing is committed: run() may be called again
        self.world.account_pairs(self._pairs()[1])
        wall = time.perf_counter() - start
        if progress is not None and ticks % every:
            progress(ticks % every)
        events = self.world.log.as_events()
        if not np.isfinite(events["min_pair_distance"]):
            events["min_pair_distance"] = None
        return RunSummary(events, self.channel.ledger_dict(), ticks, wall)
