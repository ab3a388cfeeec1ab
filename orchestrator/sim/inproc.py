"""The in-process robots: every robot's controller and radio in this process.

Each robot's local state is a row here: its controller's memory, its radio (agent.radio,
one `Radio` serving all receivers) and the last field answer it got. Two ways to run the
controllers, the same bits:
- robot by robot: one agent.runtime.RobotRuntime per robot, the very code a robot
  process runs, fed with its row of the radio (`Radio.lists`) and of the field;
- the controller's batch twin (`Controller.batch`, agent/batch.py), all robots in one
  numpy evaluation, when the controller has one (the paper's law does).
The radio's draws are keyed per link and tick and the field sampler is elementwise, so
either computes the bits that one process per robot computes
(orchestrator.emulation.lockstep_robots; tests/test_emulation.py, tests/test_controllers.py).
"""

from __future__ import annotations

import math
import traceback
from typing import Any

import numpy as np

from fluidswarm.agent.batch import BatchObservation, BatchRobots, Bodies
from fluidswarm.agent.controller import Controller
from fluidswarm.agent.radio import Radio
from fluidswarm.agent.runtime import RobotRuntime
from fluidswarm.common.errors import ControllerError
from fluidswarm.common.faults import OWN
from fluidswarm.common.geometry import start_positions
from fluidswarm.common.robotconfig import RadioModel
from fluidswarm.common.scenario import Scenario
from fluidswarm.fieldsvc.fieldset import FieldSet
from fluidswarm.orchestrator.loading import (
    compromise_controllers,
    controller_of,
    params_of,
    slot_controllers,
)
from fluidswarm.orchestrator.sim.engine import Engine, Thought, TickView
from fluidswarm.orchestrator.sim.field_cache_model import FieldCacheModel


class InprocRobots:
    """`Robots` computed here: think = every active robot's control step."""

    def __init__(
        self,
        scn: Scenario,
        field: FieldSet | None,
        n: int,
        cls: type[Controller] | None = None,
        batch: bool = True,
    ) -> None:
        """cls: the controller (default the scenario's); batch: use its batch twin if it
        has one (False: robot by robot, as the robot processes do)."""
        self.n = n
        self.cls = cls = cls or controller_of(scn)
        self.period = scn.period_ticks
        self.dt = scn.time.dt
        model = RadioModel.from_scenario(scn)
        self.radio: Radio = Radio(model, np.arange(n), n, len(cls.beacon))
        self.uses_field = cls.uses_field
        if self.uses_field and field is None:
            raise ValueError(f"controller {cls.name} uses the field: give the run's FieldSet")
        self.fields = None if field is None else FieldSet.of(field)
        self.cache = FieldCacheModel(self.fields, n, scn.field.query) if self.uses_field else None
        self.last_direction = np.zeros((n, 2))  # what each robot last got from the field
        self.m = len(cls.telemetry)
        self.width = len(cls.beacon)
        params = params_of(scn, cls)
        self._robot_args = (
            model.seed,
            scn.time.dt,
            scn.period_ticks,
            scn.control.comm_range,
            scn.sensing.range,
        )
        # Each slot's controller and parameters: the run's, or its group's. A run with
        # groups goes robot by robot (each robot's own controller; the same bits).
        self.slots = slot_controllers(scn, cls) if scn.controller.groups else [(cls, params)] * n
        self.own_slots = list(self.slots)  # what each robot runs when not compromised
        self.compromises = compromise_controllers(scn)
        self.run_params = params
        self.robots = BatchRobots(np.arange(n), *self._robot_args, params)
        self._no_bodies = Bodies.empty(n)
        self._all = np.ones(n, bool)
        batch = batch and not scn.controller.groups and not self.compromises
        self.twin = self._call(lambda: cls.batch(self.robots), 0) if batch else None
        self.runtimes: list[RobotRuntime] = []
        if self.twin is None:
            self.runtimes = [self._runtime(i) for i in range(n)]

    def _runtime(self, slot: int, tick: int = 0) -> RobotRuntime:
        cls, params = self.slots[slot]
        layout = (tuple(self.cls.beacon), tuple(self.cls.telemetry))  # the run's
        honest = (self.cls, self.run_params)
        return RobotRuntime(cls, slot, *self._robot_args, params, tick, layout, honest)

    def notice(self, tick: int, alive: np.ndarray) -> tuple[list[int], list[int]]:
        return [], []  # nothing here dies unless the schedule says so

    def kill(self, slots: np.ndarray) -> None:
        pass  # a dead row is simply never asked again

    def restart(self, slots: np.ndarray, x: np.ndarray, tick: int) -> np.ndarray:
        """Empty state: a new controller (its construction's draws at `tick`), no
        beacons, no field answer yet."""
        self.last_direction[slots] = 0.0
        self.radio.forget(slots)
        if self.cache is not None:
            self.cache.forget(slots)
        if self.twin is not None:
            self.robots.tick = tick
            self._call(lambda: self.twin.restart(np.asarray(slots)), tick)
        else:
            for s in np.asarray(slots).tolist():
                self.runtimes[s] = self._runtime(s, tick)
        return slots

    def switch(self, slots: np.ndarray, tick: int, fault: int) -> None:
        """A new controller instance of compromise fault `fault`'s (OWN: the robot's own)
        from `tick` on; the robot's radio and field answer go on (engine.Robots)."""
        honest = (self.cls, self.run_params)
        for s in np.asarray(slots).tolist():
            self.slots[s] = self.own_slots[s] if fault == OWN else self.compromises[fault]
            self.runtimes[s].switch(*self.slots[s], tick, honest)

    def set_outage(self, down: bool) -> None:
        pass  # `think` reads view.outage

    def _directions(self, view: TickView) -> np.ndarray | None:
        """Which active robots got a field answer at their sensed positions (from their
        tile or a point query, orchestrator.sim.field_cache_model), their answers in
        `last_direction` (the last one where none came); None without the field."""
        if self.cache is None:
            return None
        answered = self.cache.answered(view.x, view.active, view.outage, view.tick)
        if answered.any():
            d = self.fields.at_tick(view.tick).direction(view.x)
            if answered.all():
                self.last_direction = d
            else:
                self.last_direction = np.where(answered[:, None], d, self.last_direction)
        return answered

    def think(self, view: TickView) -> Thought:
        answered = self._directions(view)
        field_failed = view.active & ~answered if answered is not None else np.zeros(self.n, bool)
        if self.twin is not None:
            return self._think_batch(view, field_failed)
        n, tick = self.n, view.tick
        heard = self.radio.lists(tick)
        # Plain lists robot by robot, one array each at the end: a numpy row assignment
        # per robot costs more than most controllers' steps.
        u = [(0.0, 0.0)] * n
        telemetry = [(0.0,) * self.m] * n
        beacon = [(0.0,) * self.width] * n
        sent = [False] * n
        x, v = map(tuple, view.x.tolist()), map(tuple, view.v.tolist())
        directions = self.last_direction.tolist() if answered is not None else None
        hits = answered.tolist() if answered is not None else None
        t = tick * self.dt
        for i, (xi, vi, active) in enumerate(zip(x, v, view.active.tolist(), strict=True)):
            if not active:
                continue
            bodies = () if view.bodies is None else view.bodies.robot(i)
            field = tuple(directions[i]) if hits is not None and hits[i] else None
            u[i], bi, telemetry[i] = self.runtimes[i].step(tick, t, xi, vi, heard[i], bodies, field)
            if bi is not None:
                beacon[i], sent[i] = bi, True
        arrays = [np.array(rows, float).reshape(n, -1) for rows in (u, telemetry, beacon)]
        return Thought(arrays[0], arrays[1], self._all, field_failed, arrays[2], np.array(sent))

    def _think_batch(self, view: TickView, field_failed: np.ndarray) -> Thought:
        n = self.n
        self.robots.tick = view.tick
        obs = BatchObservation(
            view.tick,
            view.tick * self.dt,
            view.active,
            view.x,
            view.v,
            self.radio.inbox(view.tick),
            self._no_bodies if view.bodies is None else view.bodies,
            self.last_direction if self.uses_field else None,
        )
        act = self._call(lambda: self.twin.step(obs), view.tick)
        beacon, sent = act.beacon, act.sent  # sent None: every robot broadcast
        if beacon is None:
            beacon, sent = np.zeros((n, self.width)), np.zeros(n, bool)
        elif sent is not None:
            sent = np.asarray(sent, bool)
        self._check(view, act.accel, beacon, sent, act.telemetry)
        return Thought(act.accel, act.telemetry, self._all, field_failed, beacon, sent)

    def _call(self, fn: Any, tick: int) -> Any:
        """The batch twin's call; what it raises is said as the controller's failure."""
        try:
            return fn()
        except Exception as err:  # the controller's code may raise anything
            raise ControllerError(
                self.cls.name, -1, tick, f"its batch twin raised {type(err).__name__}: {err}",
                "".join(traceback.format_exception(err)),
            ) from err  # fmt: skip

    def _check(
        self,
        view: TickView,
        accel: np.ndarray,
        beacon: np.ndarray,
        sent: np.ndarray | None,
        telemetry: np.ndarray,
    ) -> None:
        """The batch twin's action has the shapes declared and, in the active robots'
        rows, only finite numbers (what RobotRuntime checks of `step`)."""
        n, a = self.n, view.active
        shapes = (getattr(accel, "shape", None), getattr(beacon, "shape", None))
        shapes += (getattr(telemetry, "shape", None),)
        if shapes == ((n, 2), (n, self.width), (n, self.m)) and math.isfinite(
            accel.sum() + beacon.sum() + telemetry.sum()
        ):
            return  # the common case, in three sums; else find the culprit below
        for what, arr, shape in (
            ("accel", accel, (n, 2)),
            ("beacon", beacon, (n, self.width)),
            ("telemetry", telemetry, (n, self.m)),
        ):
            if np.shape(arr) != shape:
                raise ControllerError(
                    self.cls.name, -1, view.tick,
                    f"its batch twin's {what} has shape {np.shape(arr)}, not {shape}",
                )  # fmt: skip
            rows = a & sent if what == "beacon" and sent is not None else a
            bad = rows[:, None] & ~np.isfinite(arr)
            if bad.any():
                i, j = (int(k[0]) for k in np.nonzero(bad))
                names = ("x", "y") if what == "accel" else getattr(self.cls, what)
                raise ControllerError(
                    self.cls.name, i, view.tick,
                    f"{what}[{j}] ({names[j]}) is {arr[i, j]}, not a finite number",
                )  # fmt: skip

    def ledger(self) -> dict[str, Any]:
        return {}


def inproc_engine(
    scn: Scenario, field: FieldSet | None, cls: type[Controller] | None = None, batch: bool = True
) -> Engine:
    """The in-process engine of a scenario: its robots at their start positions."""
    x0 = start_positions(scn)
    robots = InprocRobots(scn, field, len(x0), cls, batch)
    return Engine(scn, robots, x0, robots.m)
