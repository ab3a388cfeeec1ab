"""The in-process robots: every robot's controller and radio in this process, as one batch.

Each robot's local state is a row here: its density memory, its radio (agent.radio, one
`Radio` serving all receivers) and the last field answer it got. The controller
(agent.controller) and the field sampler are elementwise and the radio's draws keyed per
link and tick, so this batch computes the bits that one process per robot computes
(orchestrator.emulation.lockstep; tests/test_emulation.py).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from fluidswarm.agent.controller import RobotState, control
from fluidswarm.agent.radio import Radio
from fluidswarm.common.geometry import start_positions
from fluidswarm.common.robotconfig import RobotConfig
from fluidswarm.common.scenario import Scenario
from fluidswarm.fieldsvc.field import Field
from fluidswarm.orchestrator.sim.engine import Engine, Thought, TickView
from fluidswarm.orchestrator.sim.fieldcache import FieldCacheModel


class InprocRobots:
    """`Robots` computed here: think = agent.controller.control for all active robots."""

    def __init__(self, scn: Scenario, field: Field, n: int) -> None:
        self.n = n
        self.field = field
        self.period = scn.period_ticks
        config = RobotConfig.from_scenario(scn)
        self.params = config.controller
        self.rho0 = scn.sph.rho0
        self.radio: Radio = Radio(config.radio, np.arange(n), n)
        self.cache = FieldCacheModel(field, n, config.field_query)
        self.rho = np.full(n, scn.sph.rho0)  # each robot's density memory (A1)
        self.last_direction = np.zeros((n, 2))  # what each robot last got from the field

    def notice(self, tick: int, alive: np.ndarray) -> tuple[list[int], list[int]]:
        return [], []  # nothing here dies unless the schedule says so

    def kill(self, slots: np.ndarray) -> None:
        pass  # a dead row is simply never asked again

    def restart(self, slots: np.ndarray, x: np.ndarray) -> np.ndarray:
        """Empty state: density rho0, no beacons, no field answer yet."""
        self.rho[slots] = self.rho0
        self.last_direction[slots] = 0.0
        self.radio.forget(slots)
        self.cache.forget(slots)
        return slots

    def set_outage(self, down: bool) -> None:
        pass  # `think` reads view.outage

    def _directions(self, view: TickView) -> np.ndarray:
        """The field answer each active robot uses at its sensed position: from its tile
        or a point query (orchestrator.sim.fieldcache), its last one where it got none."""
        answered = self.cache.answered(view.x, view.active, view.outage)
        if answered.any():
            d = self.field.direction(view.x)
            if answered.all():
                self.last_direction = d
            else:
                self.last_direction = np.where(answered[:, None], d, self.last_direction)
        return answered

    def think(self, view: TickView) -> Thought:
        nbrs = self.radio.inbox(view.tick)
        answered = self._directions(view)
        field_failed = view.active & ~answered
        direction = self.last_direction
        state = RobotState(view.x, view.v, self.rho)
        out = control(self.params, state, nbrs, direction, view.bodies)
        a = view.active
        self.rho = out.rho if a.all() else np.where(a, out.rho, self.rho)
        return Thought(out.u, out.rho, np.ones(self.n, bool), field_failed, out.beacon)

    def final_rho(self, view: TickView) -> Thought:
        nbrs = self.radio.inbox(view.tick)
        out = control(self.params, RobotState(view.x, view.v, self.rho), nbrs, self.last_direction)
        ones = np.ones(self.n, bool)
        return Thought(out.u, out.rho, ones, ~ones)

    def ledger(self) -> dict[str, Any]:
        return {}


def inproc_engine(scn: Scenario, field: Field) -> Engine:
    """The in-process engine of a scenario: its robots at their start positions."""
    x0 = start_positions(scn)
    return Engine(scn, InprocRobots(scn, field, len(x0)), x0)
