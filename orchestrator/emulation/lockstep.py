"""The lock-step multi-process engine: every robot its own process, the field its own.

The orchestrator opens the run's zenoh router, starts `fluidswarm fieldsvc` and N
`fluidswarm agent` processes as its clients, gives each joined robot a slot, then runs
the in-process engine's tick (orchestrator.sim.engine) with one change: the robots' think
step happens in their processes. Per tick k it publishes state_k to every robot, waits
for every control_k, and integrates and records exactly as `Engine` does, so a scenario
and seed give the same trajectory bits with either engine (tests/test_emulation.py).

The per-link ledger is accounted here by the same keyed radio model the robots' radio
layers apply (orchestrator.sim.channel over agent.radio), with beacon contents left out:
the draws are keyed per link and tick, so it counts the decisions the robots made.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from fluidswarm.agent.controller import BEACON_WIDTH, ControlOutput
from fluidswarm.agent.node import MOVE_MARGIN
from fluidswarm.common.scenario import Scenario
from fluidswarm.orchestrator.emulation.fleet import Fleet
from fluidswarm.orchestrator.sim.engine import DirectionField, Engine, RunSummary


class ProcessEngine(Engine):
    """`Engine` whose think step runs in the robot processes of a `Fleet`, and whose
    faults act on real processes: a kill kills, a restart starts a new process, an
    outage stops the field service. The orchestrator's own `Radio` only keeps the
    ledger: the same keyed decisions the robots' radio layers take, without contents."""

    def __init__(self, scn: Scenario, field: DirectionField, fleet: Fleet) -> None:
        super().__init__(scn, field)
        self.fleet = fleet
        self.max_move = MOVE_MARGIN * scn.control.comm_range
        self.fast_ticks = 0  # ticks in which a robot moved farther than its cells allow
        self._now_x = self.world.x.copy()  # true positions at this tick and the last
        self._heard_x = self._now_x

    def _apply_faults(self) -> None:
        died = self.fleet.wait_rejoin(self.alive)
        if back := self.fleet.take_rejoined():
            self.faults.log(self.tick, "rejoined", back)
        if died:
            # Not scheduled: the process crashed or lost its link. Noticed, never waited for.
            super()._kill(np.array(died, np.int64))
            self.faults.events[-1]["kind"] = "died"
        super()._apply_faults()

    def _kill(self, robots: np.ndarray) -> None:
        for slot in robots[self.alive[robots]]:
            self.fleet.kill(int(slot))
        super()._kill(robots)

    def _restart(self, robots: np.ndarray) -> None:
        back = []
        for slot in robots:
            if self.alive[slot]:
                self.fleet.kill(int(slot))
            if self.fleet.restart(int(slot), self.world.x[slot], int(self.faults.restarts[slot])):
                back.append(slot)
        if back:
            super()._restart(np.array(back, np.int64))

    def _set_outage(self, down: bool) -> None:
        if down and not self.outage:
            self.fleet.field_down()
        elif self.outage and not down:
            self.fleet.field_up()
        super()._set_outage(down)

    def _think(self) -> ControlOutput:
        self.radio.inbox(self.tick)  # the ledger's radio releases (counts what was heard)
        if self.outage:
            self.faults.field_failures += self.active  # what the robots will report
        heard_channel = self.schedule.channel_at(self.tick - 1)
        x, v = self.sensed()
        u, rho, got = self.fleet.exchange(
            self.tick, x, v, self.world.x, self._heard_x, self.active, heard_channel
        )
        # A robot that missed the deadline is held at zero acceleration, its density kept.
        self.active = self.active & got
        beacon = np.zeros((self.n, BEACON_WIDTH))
        beacon[:, 4] = rho
        return ControlOutput(u, beacon, rho)

    def _final_rho(self) -> np.ndarray:
        self.radio.inbox(self.tick)
        heard_channel = self.schedule.channel_at(self.tick - 1)
        x, v = self.sensed()
        _, rho, got = self.fleet.exchange(
            self.tick, x, v, self.world.x, self._now_x, self.active, heard_channel
        )
        return np.where(self.active & got, rho, self.rho)

    def step(self, sink: Any = None) -> None:
        x0 = self.world.x
        self._heard_x = self._now_x
        self._now_x = x0.copy()
        super().step(sink)
        d = self.world.x - x0
        if (d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]).max() > self.max_move * self.max_move:
            self.fast_ticks += 1

    def run(self, *args: Any, **kwargs: Any) -> RunSummary:
        summary = super().run(*args, **kwargs)
        messages = self.fleet.messages() | {"fast_ticks": self.fast_ticks}
        return replace(summary, ledger=summary.ledger | {"messages": messages})

    def _late_beacons(self) -> dict[tuple[int, int], int]:
        """What the robot processes last reported, per (sender, receiver)."""
        return {
            (sender, receiver): count
            for receiver, pairs in enumerate(self.fleet.late_from)
            for sender, count in pairs
        }
