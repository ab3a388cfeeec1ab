"""The robot runtime around one controller: what fluidswarm does between the robot's radio
and its controller, the same in a robot process and in the in-process engine.

It constructs the controller with what the robot may know of itself (agent.controller
.Robot), builds the observation of each control step (the sensed state, the beacons the
radio layer released, the sensed bodies, the field answer, holding the last one when
none came), calls `step`, and checks the action: the acceleration command, the beacon
(or None: silent) and the telemetry, each of its declared length and finite. Anything
else, and any exception the controller raises, becomes a ControllerError naming the
controller, the slot, the tick and the problem: never a NaN in the physics, never a
beacon another robot would misread.

Plain Python: no numpy (a robot process loads none).
"""

from __future__ import annotations

import math
import traceback
from typing import TYPE_CHECKING, Any

from fluidswarm.agent.controller import Action, Controller, Heard, Observation, Robot
from fluidswarm.common.errors import ControllerError

if TYPE_CHECKING:
    from fluidswarm.common.robotconfig import RobotConfig

Vec = tuple[float, float]
_isfinite = math.isfinite
_new = tuple.__new__  # Observation's own __new__ (defaults, keywords) only costs more
NO_FIELD = (0.0, 0.0)


def honest_of(config: RobotConfig) -> tuple[type[Controller], dict[str, Any]] | None:
    """The run's own controller and its parameters, as an adversary's assignment names
    them (its source already checked by agent/process.py), or None."""
    h = config.honest
    if h is None:
        return None
    from fluidswarm.agent import controllers

    return controllers.load(controllers.Spec(h.use, h.file, h.cls)), dict(h.params)


class RobotRuntime:
    """One robot's controller instance, stepped and checked. `field_failures` counts the
    control steps at which a controller that uses the field got no answer."""

    def __init__(
        self,
        cls: type[Controller],
        slot: int,
        seed: int,
        dt: float,
        period_ticks: int,
        comm_range: float,
        sensing_range: float,
        params: dict[str, Any],
        tick: int = 0,
        layout: tuple[tuple[str, ...], tuple[str, ...]] | None = None,
        honest: tuple[type[Controller], dict[str, Any]] | None = None,
    ) -> None:
        """layout: the run's (beacon names, telemetry names); default the class's own
        (a controller that adopts_layout needs the run's); honest: the run's own
        controller and its parameters, given to a controller that adopts_layout
        (`robot.honest_controller`)."""
        self.slot = slot
        self.beacon, self.telemetry = layout or (tuple(cls.beacon), tuple(cls.telemetry))
        self.width = len(self.beacon)
        self.m = len(self.telemetry)
        self.direction: Vec = NO_FIELD
        self.field_failures = 0
        self._robot_args = (seed, dt, period_ticks, comm_range, sensing_range)
        self.switch(cls, params, tick, honest)

    @classmethod
    def of_config(
        cls, controller: type[Controller], slot: int, config: RobotConfig, start_tick: int
    ) -> RobotRuntime:
        """The runtime of a robot process: `controller` with what its assignment's
        RobotConfig says (the same in lock-step and in real time), from `start_tick`."""
        return cls(
            controller,
            slot,
            config.radio.seed,
            config.dt,
            config.period,
            config.radio.comm_range,
            config.sensing_range,
            config.controller.params,
            start_tick,
            (config.controller.beacon, config.controller.telemetry),
            honest_of(config),
        )

    def switch(
        self,
        cls: type[Controller],
        params: dict[str, Any],
        tick: int,
        honest: tuple[type[Controller], dict[str, Any]] | None = None,
    ) -> None:
        """Run a new instance of `cls` from `tick` on (constructed now, its keyed draws
        those of `tick`): at the start, and when a compromise fault switches the robot.
        Its memory is empty; the robot's radio and its last field answer stay, as a
        robot's firmware does when its control program is replaced."""
        self.cls = cls
        self.uses_field = cls.uses_field
        self.robot = Robot(
            self.slot, *self._robot_args, params, tick, (self.beacon, self.telemetry),
            honest if cls.adopts_layout else None,
        )  # fmt: skip
        self.controller = self._call(cls, tick, "__init__", self.robot)

    def _call(self, fn: Any, tick: int, what: str, *args: Any) -> Any:
        try:
            return fn(*args)
        except Exception as err:  # the user's code may raise anything: name it, with where
            # The controller's frames only: this one is ours.
            tb = err.__traceback__.tb_next if err.__traceback__ is not None else None
            detail = "".join(traceback.format_exception(type(err), err, tb))
            raise ControllerError(
                self.cls.name, self.slot, tick, f"{what} raised {type(err).__name__}: {err}",
                detail,
            ) from err  # fmt: skip

    def step(
        self,
        tick: int,
        time: float,
        position: Vec,
        velocity: Vec,
        heard: list[Heard],
        bodies: tuple[Vec, ...],
        field: Vec | None,
    ) -> tuple[Vec, tuple[float, ...] | None, tuple[float, ...]]:
        """One control step at `tick`: (accel, beacon or None, telemetry). `field` is the
        field's answer at the sensed position (None: none came; the last one is held)."""
        if self.uses_field:
            if field is None:
                self.field_failures += 1
            else:
                self.direction = field
            field = self.direction
        else:
            field = None
        self.robot.tick = tick
        obs = _new(Observation, (tick, time, position, velocity, heard, bodies, field))
        action = self._call(self.controller.step, tick, "step", obs)
        return self._checked(action, tick)

    def _checked(
        self, action: Any, tick: int
    ) -> tuple[Vec, tuple[float, ...] | None, tuple[float, ...]]:
        if type(action) is not Action:
            if not (isinstance(action, tuple) and len(action) == 3):
                self._fail(tick, f"step returned {_kind(action)}, not an Action")
            action = Action(*action)
        accel, beacon, telemetry = action
        accel = self._floats(accel, 2, tick, "accel", ("x", "y"))
        if beacon is not None:
            beacon = self._floats(beacon, self.width, tick, "beacon", self.beacon)
        telemetry = self._floats(telemetry, self.m, tick, "telemetry", self.telemetry)
        return (accel[0], accel[1]), beacon, telemetry

    def _floats(
        self, values: Any, n: int, tick: int, what: str, names: tuple[str, ...]
    ) -> tuple[float, ...]:
        if type(values) is tuple and len(values) == n:
            # The common case, cheaply: a tuple of n finite Python floats, taken as it is.
            for v in values:
                if type(v) is not float:
                    break
            else:
                if _isfinite(sum(values)):
                    return values
        try:
            out = tuple(map(float, values))
        except (TypeError, ValueError):
            self._fail(tick, f"{what} must be {n} numbers, got {_kind(values)}")
        if len(out) != n:
            declared = f" ({', '.join(names)})" if names else ""
            self._fail(tick, f"{what} has {len(out)} values, the controller declares {n}{declared}")
        if not _isfinite(sum(out)):
            for i, v in enumerate(out):
                if not _isfinite(v):
                    self._fail(tick, f"{what}[{i}] ({names[i]}) is {v}, not a finite number")
        return out

    def _fail(self, tick: int, problem: str) -> None:
        raise ControllerError(self.cls.name, self.slot, tick, problem)


def _kind(value: Any) -> str:
    text = repr(value)
    return f"{type(value).__name__} {text[:60]}{'...' if len(text) > 60 else ''}"
