"""Lock-step robot processes: the `Robots` of an emulation whose ticks wait for them.

The orchestrator runs the engine's tick (orchestrator.sim.engine) with the robots'
think step in their processes: per tick k it publishes state_k to every active robot
(through the Fleet), waits for every control_k, and the engine integrates and records
exactly as with in-process robots, so a scenario and seed give the same trajectory bits
(tests/test_emulation.py). Faults act on real processes: a kill kills, a restart starts
a new process, an outage stops the field service.

The per-link ledger is accounted here by the same keyed radio model the robots' radio
layers apply (orchestrator.sim.radio_channel over agent.radio), with beacon contents left out:
the draws are keyed per link and tick, so it counts the decisions the robots made.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from fluidswarm.agent.radio import Radio, RadioModel
from fluidswarm.common import cells
from fluidswarm.common.scenario import Scenario
from fluidswarm.fieldsvc.fieldset import FieldSet
from fluidswarm.orchestrator.emulation.fleet import Fleet
from fluidswarm.orchestrator.sim.engine import Thought, TickView
from fluidswarm.orchestrator.sim.field_cache_model import FieldCacheModel


class LockstepRobots:
    """`Robots` whose think step is one exchange with the robot processes of a Fleet.
    Its `radio` only keeps the ledger: the robots' keyed decisions, without contents."""

    def __init__(self, scn: Scenario, field: FieldSet | None, fleet: Fleet) -> None:
        self.n = fleet.n
        self.period = scn.period_ticks
        self.fleet = fleet
        self.m = fleet.m
        self.radio = Radio(RadioModel.from_scenario(scn), np.arange(self.n), self.n)
        # What the robots' field caches will do, for the ledger's field failures.
        self.fields = None if field is None else FieldSet.of(field)
        self.cache = (
            FieldCacheModel(self.fields, self.n, scn.field.query) if fleet.uses_field else None
        )
        self.max_move = cells.MOVE_MARGIN * scn.control.comm_range
        self.fast_ticks = 0  # ticks in which a robot moved farther than its cells allow
        self.restarts = np.zeros(self.n, np.int64)

    def notice(self, tick: int, alive: np.ndarray) -> tuple[list[int], list[int]]:
        """Wait until every alive robot's token is back or it counts as dead."""
        died = self.fleet.wait_rejoin(alive)
        return died, self.fleet.take_rejoined()

    def kill(self, slots: np.ndarray) -> None:
        for slot in slots:
            self.fleet.kill(int(slot))

    def restart(self, slots: np.ndarray, x: np.ndarray, tick: int) -> np.ndarray:
        """New robot processes for `slots` (engine.Robots), assigned what they ran."""
        back = []
        for slot, xy in zip(slots, x, strict=True):
            if self.fleet.restart(int(slot), xy, int(self.restarts[slot]), tick):
                self.restarts[slot] += 1
                back.append(slot)
        back_slots = np.array(back, np.int64)
        self.radio.forget(back_slots)
        if self.cache is not None:
            self.cache.forget(back_slots)
        return back_slots

    def switch(self, slots: np.ndarray, tick: int, fault: int) -> None:
        self.fleet.switch(slots, fault, tick)

    def set_outage(self, down: bool) -> None:
        if down:
            self.fleet.field_down()
        else:
            self.fleet.field_up()

    def think(self, view: TickView) -> Thought:
        if self.cache is None:
            field_failed = np.zeros(self.n, bool)
        else:
            answered = self.cache.answered(view.x, view.active, view.outage, view.tick)
            field_failed = view.active & ~answered
        self.radio.inbox(view.tick)  # the ledger's radio releases (counts what was heard)
        d = view.true_x - view.heard_x
        if view.tick > 0 and (d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]).max() > self.max_move**2:
            self.fast_ticks += 1
        version = self.fields.version_at(view.tick) if self.fields is not None else 0
        u, telemetry, got, sent = self.fleet.exchange(view, version)
        return Thought(u, telemetry, got, field_failed, None, sent)

    def ledger(self) -> dict[str, Any]:
        late = {
            (sender, receiver): count
            for receiver, pairs in enumerate(self.fleet.reports.late_from)
            for sender, count in pairs
        }
        messages = self.fleet.messages() | {"fast_ticks": self.fast_ticks}
        return {"late_beacons": late, "messages": messages}
