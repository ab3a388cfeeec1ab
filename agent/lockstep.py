"""One robot in lock-step: its local state, and its loop (docs/architecture.md).

The robot holds only local state: its controller (agent/runtime.py: the controller's own
memory, the last field answer), its radio (agent.receiver.RobotRadio) and the beacons
that arrived for steps it has not heard yet. Per control step k (a state arrives):
1. the radio layer hears the beacons sent at the previous control step (`heard_tick` of
   the state): every one of them has arrived before state_k (the ordering argument);
   the range cut uses the sender's attached true position and this robot's true
   position then; loss, burst and latency are agent.radio's keyed draws, exactly as the
   in-process engine makes them;
2. the radio releases its inbox for k; the field answer at the sensed x comes from the
   robot's tile or a point query (agent.fieldcache) when the controller uses the field;
   the controller's step computes u, the beacon (or none) and the telemetry;
3. the beacon goes out on the cell of its true position with that position attached (the
   controller never sees it), then the control. A controller that fails is reported to
   the orchestrator (a failure message) and the process exits.
Beacons from a later step (a fast neighbour) wait in a buffer keyed by their send tick.
"""

from __future__ import annotations

import os

from fluidswarm.agent import profile
from fluidswarm.agent.controller import Controller
from fluidswarm.agent.fieldcache import FieldCache
from fluidswarm.agent.receiver import RobotRadio
from fluidswarm.agent.runtime import RobotRuntime
from fluidswarm.agent.switching import Programs
from fluidswarm.agent.transport import Transport
from fluidswarm.common import messages
from fluidswarm.common.channel import ChannelState
from fluidswarm.common.errors import ControllerError
from fluidswarm.common.robotconfig import RobotConfig

PROFILE = profile.from_env()
"""Per-part CPU of the lock-step loop (agent/profile.py): profile.OFF, whose calls do
nothing, unless FLUIDSWARM_PROFILE is set."""


class LockstepRobot:
    """A robot's local state and its radio layer: no zenoh, so it is testable alone."""

    def __init__(
        self,
        config: RobotConfig,
        slot: int,
        cls: type[Controller],
        start_tick: int = 0,
        secret: bytes = messages.NO_SECRET,
    ) -> None:
        """secret: this process's slot secret, which authenticates switches."""
        self.slot = slot
        self.dt = config.dt
        self.comm2 = config.radio.comm_range * config.radio.comm_range
        self.radio = RobotRadio(config.radio, slot)
        self.runtime = RobotRuntime.of_config(cls, slot, config, start_tick)
        self.programs = Programs(config, cls, slot, secret)
        self.tick = -1  # the last tick computed; -1 before the first
        self.late = 0  # beacons for a step already heard: the ordering claim failed
        self.late_from: dict[int, int] = {}  # the same per sender slot
        self._buffer: dict[int, dict[int, messages.Beacon]] = {}

    @property
    def field_failures(self) -> int:
        return self.runtime.field_failures

    def buffer(self, b: messages.Beacon) -> None:
        """Keep a received beacon until its send tick is heard (own beacons are dropped)."""
        if b.sender == self.slot:
            return
        if b.tick < self.tick:
            self.late += 1
            self.late_from[b.sender] = self.late_from.get(b.sender, 0) + 1
            return
        self._buffer.setdefault(b.tick, {})[b.sender] = b

    def _hear(self, tick: int, channel: ChannelState, at: tuple[float, float]) -> None:
        """The radio layer's decisions on the beacons sent at `tick` (range, loss, latency,
        the channel's zones and cuts), with this robot's true position `at` then."""
        got = self._buffer.pop(tick, None)
        if not got:
            return
        rx, ry = at
        senders, beacons, where = [], [], []
        for s in sorted(got):
            b = got[s]
            dx, dy = b.true_x[0] - rx, b.true_x[1] - ry
            if dx * dx + dy * dy <= self.comm2:  # agent.radio.within_range, in floats
                senders.append(s)
                beacons.append(b.beacon)
                where.append(b.true_x)
        if senders:
            self.radio.hear(tick, senders, beacons, channel, where, at)

    def step(
        self, state: messages.State, direction: tuple[float, float] | None
    ) -> tuple[tuple[float, float], tuple[float, ...] | None, tuple[float, ...]]:
        """Tick state.tick: hear the previous control step (unless this is the robot's
        first: it was not listening before), release the inbox, run the controller:
        (u, beacon or None, telemetry). direction: the field's answer at the sensed
        position, None if none came (the robot keeps its last one). Beacons of older
        steps (sent while this robot was frozen) are dropped unheard, as the engine's
        radio never hears them."""
        if self.tick >= 0:
            self._hear(state.heard_tick, state.channel, state.heard_x)
        for old in [t for t in self._buffer if t < state.tick]:
            del self._buffer[old]
        self.tick = state.tick
        heard = self.radio.inbox(state.tick)
        PROFILE.lap("radio")
        out = self.runtime.step(
            state.tick, state.tick * self.dt, state.x, state.v, heard, state.bodies, direction
        )
        PROFILE.lap("controller")
        return out


def serve_lockstep(
    transport: Transport, assignment: messages.Assignment, secret: bytes, cls: type[Controller]
) -> tuple[str, LockstepRobot, FieldCache]:
    """Run lock-step control steps of controller `cls` until the orchestrator says stop:
    its reason. A ControllerError (the controller raised, or returned what cannot be used)
    is sent to the orchestrator as a Failure, then raised."""
    a = assignment
    field = FieldCache(a.config.field_query, transport.field_point, transport.field_tile)
    pid = os.getpid()
    try:
        robot = LockstepRobot(a.config, a.slot, cls, a.start_tick, secret)
    except ControllerError as err:
        transport.send_control(failure(a.start_tick, a.slot, err, secret))
        raise
    telemetry = (0.0,) * len(a.config.controller.telemetry)  # the run's layout

    def control(tick: int, u: tuple[float, float], tele: tuple[float, ...], sent: bool) -> bytes:
        c = messages.Control(
            tick,
            a.slot,
            u,
            tele,
            transport.counts.malformed,
            pid,
            robot.field_failures,
            robot.late,
            secret,
            tuple(sorted(robot.late_from.items())),
            sent,
            robot.programs.refused,
        )
        return messages.encode_control(c)

    transport.subscribe_around(*a.x0)
    transport.send_control(control(messages.READY_TICK, (0.0, 0.0), telemetry, False))
    PROFILE.start()
    while True:
        state = transport.next_state()
        PROFILE.lap("state")
        if isinstance(state, messages.Stop):
            PROFILE.write(slot=a.slot, pid=pid)
            return state.reason, robot, field
        for b in transport.drain_beacons():
            robot.buffer(b)
        PROFILE.lap("beacons")
        try:
            if transport.switches:  # sent before this state: in force from its tick
                robot.programs.take(transport.take_switches(), robot.runtime)
        except ControllerError as err:
            transport.send_control(failure(state.tick, a.slot, err, secret))
            raise
        if robot.runtime.uses_field:
            direction = field.direction(*state.x, state.field_version)
        else:
            direction = None
        PROFILE.lap("field")
        try:
            u, beacon, telemetry = robot.step(state, direction)
        except ControllerError as err:
            transport.send_control(failure(state.tick, a.slot, err, secret))
            raise
        # Cells chosen now are in place for the beacons of the next step: declared
        # before this control, on the same FIFO link (docs/architecture.md).
        for b in transport.subscribe_around(*state.true_x):
            robot.buffer(b)
        PROFILE.lap("other")
        if beacon is not None:
            transport.publish_beacon(state.tick, beacon, state.true_x)
        transport.send_control(control(state.tick, u, telemetry, beacon is not None))
        PROFILE.lap("publish")
        PROFILE.tick()


def failure(tick: int, slot: int, err: ControllerError, secret: bytes) -> bytes:
    """The Failure message of a controller error (its text: the error's first line)."""
    return messages.encode_failure(messages.Failure(tick, slot, err.problem, secret))
