"""The orchestrator's zenoh side of an emulation: assignments, states out, controls in,
and the faults that act on the robot processes (kill, restart, compromise switches,
field service down and up). It composes what each concern holds: the hellos and secrets
(orchestrator.emulation.admission), the join tokens (.liveliness), the compromise
switches (.switches), the processes it owns (.processes) and what the robots report
(.reports).

Every robot proves its slot on every control with the secret of its hello (agent.process):
the Fleet binds a slot to the secret of the zid it assigns it to, and refuses (drops and
counts per slot, never applies) a control whose secret is not its slot's, so a rogue
control never counts as the robot's for the tick (docs/security.md).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any, TypeVar

import numpy as np
import zenoh

from fluidswarm.agent.batch import Bodies
from fluidswarm.common import messages, wire
from fluidswarm.common.errors import ControllerError
from fluidswarm.common.faults import ChannelState
from fluidswarm.common.geometry import start_positions
from fluidswarm.common.scenario import Scenario
from fluidswarm.common.zenohconf import PUT, PUT_DROP, Sender
from fluidswarm.orchestrator.emulation.admission import Admission
from fluidswarm.orchestrator.emulation.liveliness import REJOIN_GRACE_S, Liveliness
from fluidswarm.orchestrator.emulation.processes import FIELDSVC, Processes
from fluidswarm.orchestrator.emulation.reports import RobotReports
from fluidswarm.orchestrator.emulation.switches import Switches
from fluidswarm.orchestrator.loading import robot_config, robot_configs
from fluidswarm.orchestrator.sim.engine import TickView
from fluidswarm.orchestrator.supervision import EmulationError

__all__ = ["FIELDSVC", "JOIN_TIMEOUT_S", "REJOIN_GRACE_S", "Fleet"]

C = TypeVar("C", messages.Control, messages.RealtimeControl)

JOIN_TIMEOUT_S = 120.0
"""Starting Python, numpy and zenoh in N processes on 2 cores takes a while."""
TOKEN_WAIT_S = 5.0
"""How long a kill or an outage waits for zenoh to see the process gone."""
POLL_S = 0.5
"""While waiting for controls: how often to look for dead children and departures."""
IDLE_S = 0.0001
"""First sleep between polls of an empty control queue (the GIL stays free for the rest);
it doubles while the queue stays empty, up to IDLE_MAX_S: the robots need the CPU more
than the orchestrator needs to notice the last control of a tick at once."""
IDLE_MAX_S = 0.001
CONTROL_QUEUE = 1 << 16
CONTROL_RING = 1 << 14
"""Controls the real-time ring keeps between two ticks (at most one per robot and state
are sent, so it only overflows, dropping the oldest, after a long stall)."""


class Fleet:
    """The orchestrator's zenoh side of a run: hello and join (`admission`,
    `liveliness`), assignment, state out, controls in (refused unless they carry their
    slot's secret), and the faults on the processes (`processes`, `switches`); what the
    robots report in `reports`."""

    def __init__(
        self,
        session: zenoh.Session,
        run: str,
        scn: Scenario,
        check: Callable[[], None],
        mode: str = "lockstep",
        time_scale: float = 1.0,
        deadline: float = math.inf,
    ) -> None:
        """mode: "lockstep" or "realtime" (with time_scale, simulated s per wall s): what
        the robots are told in their assignments, and how states go out and controls
        come in (`exchange` in lock-step; `publish_newest` and `take_newest` in real
        time). deadline: lock-step wall seconds a robot has for a control before it is
        held at zero acceleration for the tick and counted (a deadline miss)."""
        if mode not in messages.MODES:
            raise ValueError(f"mode must be one of {messages.MODES}, not {mode!r}")
        self.mode, self.time_scale = mode, time_scale
        self.session = session
        self.run = run
        self.scn = scn
        self.check = check
        self.x0 = start_positions(scn)
        self.n = len(self.x0)
        self.configs = robot_configs(scn)  # what each robot is told, by slot
        self.controller = robot_config(scn).controller  # the run's own
        self.m = len(self.controller.telemetry)
        self.uses_field = any(c.controller.uses_field for c in self.configs)
        self.counts = wire.MessageCounts()
        self.unexpected = 0  # well-formed controls for a tick not being waited for
        self.deadline = deadline
        self.switches = Switches(scn, self.n)
        self.processes = Processes()  # its children are set when it owns the processes
        self.reports = RobotReports(self.n)
        self.admission = Admission(session, run, self.n)
        # Controls wait in a channel that the main thread polls. Not a Python callback:
        # this process is the router, and a callback would make zenoh's threads wait for
        # the GIL whenever the main thread works. In real time a ring: it never blocks
        # the router, and after a long stall only the oldest controls are lost.
        handler = (
            zenoh.handlers.FifoChannel(CONTROL_QUEUE)
            if mode == "lockstep"
            else zenoh.handlers.RingChannel(CONTROL_RING)
        )
        self._controls = session.declare_subscriber(wire.control_pattern(run), handler)
        self.liveliness = Liveliness(session, run, self.n)
        # Lock-step states and every stop message: blocking, nothing may be dropped.
        self._states = [Sender(session, wire.state_key(run, i), PUT) for i in range(self.n)]
        # Real-time states: dropped rather than blocked (only the newest matters, and a
        # blocked put would stall the physics clock, and possibly the router, zenoh issue
        # #1876, for every robot because of one slow link); a dropped state is superseded
        # one tick later.
        self._newest = (
            [Sender(session, wire.state_key(run, i), PUT_DROP) for i in range(self.n)]
            if mode == "realtime"
            else []
        )
        net = scn.network
        # The channel every real-time state carries (lock-step's radio reads it; a
        # real-time robot takes its channel from the scenario: no channel faults there).
        self.channel = ChannelState(net.loss, net.latency, net.jitter)

    @property
    def gone(self) -> dict[int, float]:
        """The slots whose token is away, with since when (Liveliness.gone)."""
        return self.liveliness.gone

    def _control(
        self, sample: zenoh.Sample, decode: Callable[[bytes, int], C | messages.Failure]
    ) -> C | None:
        """The control in `sample` if it is well-formed (with the controller's telemetry
        count), of a slot of this run and carries that slot's secret; else None, counted
        as malformed or refused. An authentic Failure stops the run: ControllerError."""
        try:
            c = decode(sample.payload.to_bytes(), self.m)
            if c.slot >= self.n:
                raise wire.MalformedMessage(f"slot {c.slot} out of range")
        except wire.MalformedMessage as err:
            self.counts.count_malformed(err)
            return None
        if not self.authentic(c.slot, c.secret):
            return None
        self.counts.count_ok()
        if isinstance(c, messages.Failure):
            raise ControllerError(
                self.switches.names[c.slot], c.slot, c.tick, c.text, log=self.log_of(c.slot)
            )
        return c

    def log_of(self, slot: int) -> str:
        """Where the slot's robot process writes its log ("" when not ours)."""
        return self.processes.log_of(int(self.reports.pids[slot]))

    def authentic(self, slot: int, secret: bytes) -> bool:
        """True if `secret` is the slot's; else the control is refused and counted."""
        if self.admission.matches(slot, secret):
            return True
        self.counts.count_refused(slot)
        return False

    def _notice_departures(self) -> None:
        """Track hellos and join tokens: `liveliness.joined` holds the zids with a token
        now; slots whose robot's token vanished (crash, kill, lost link) go to `gone`."""
        self.admission.notice()
        self.liveliness.notice(self.admission.slot_of)

    def wait_rejoin(self, alive: np.ndarray) -> list[int]:
        """Wait until every alive slot's token is back or the slot is dead (`dead`): the
        dead slots, sorted. The lock-step does not advance meanwhile."""
        died: list[int] = []
        while True:
            self._notice_departures()
            died += self.dead(alive)
            if not any(alive[s] for s in self.gone):
                return sorted(died)
            self.check()
            time.sleep(0.05)

    def dead(self, alive: np.ndarray) -> list[int]:
        """The alive slots whose token has been away REJOIN_GRACE_S, or whose process of
        ours has exited, sorted; they leave `gone` (their death is the caller's to act on)."""
        return self.liveliness.dead(alive, self.exited)

    def take_rejoined(self) -> list[int]:
        """The slots whose token came back since the last call, sorted."""
        return self.liveliness.take_rejoined()

    def exited(self, slot: int) -> bool:
        """True if the slot's process is a child of ours that has exited."""
        return self.processes.exited(int(self.reports.pids[slot]))

    def wait_field(self, timeout: float = JOIN_TIMEOUT_S) -> None:
        """Block until the field service answers a query."""
        deadline = time.monotonic() + timeout
        request = wire.encode_field_request(self.x0[0], batch=False)
        while time.monotonic() < deadline:
            for reply in self.session.get(wire.field_key(self.run), payload=request, timeout=1):
                if reply.ok is not None:
                    return
            self.check()
            time.sleep(0.1)
        raise EmulationError(f"no field service answered on {wire.field_key(self.run)}")

    def _ready_zids(self) -> list[str]:
        """The zids with a join token and a hello, sorted: those a slot can go to."""
        return self.admission.ready(self.liveliness.joined)

    def ready(self) -> int:
        """How many robot processes have joined (a token) and said hello so far."""
        self._notice_departures()
        return len(self._ready_zids())

    def admit(self, timeout: float = JOIN_TIMEOUT_S) -> list[str]:
        """Wait for n join tokens with a hello; slot i goes to the i-th zid in sorted order
        (the slot only routes messages and indexes records, the control law never reads
        it), starts at start position i and takes that zid's secret. Returns the zids by
        slot once all are ready. mode and time_scale go into the assignments
        (messages.Assignment)."""
        deadline = time.monotonic() + timeout
        zids: list[str] = []
        while time.monotonic() < deadline:
            self._notice_departures()
            zids = self._ready_zids()
            if len(zids) >= self.n:
                break
            self.check()
            time.sleep(0.05)
        else:
            silent = len(self.liveliness.joined) - len(zids)
            raise EmulationError(
                f"{len(zids)} of {self.n} robots joined within {timeout:g} s"
                + (f" ({silent} more without a hello: an older robot program?)" if silent else "")
            )
        zids = zids[: self.n]
        # Every slot is bound before any assignment (which names its zid) is published.
        self.admission.assign(zids)
        for slot, zid in enumerate(zids):
            self._assign(slot, zid, self.x0[slot])
        self._collect(messages.READY_TICK, timeout)
        return zids

    def _assign(self, slot: int, zid: str, x0: np.ndarray, tick: int = 0) -> None:
        """Give `slot`, starting at true position x0 (m) at tick `tick`, to the robot
        process `zid`."""
        a = messages.Assignment(
            slot, self.n, (float(x0[0]), float(x0[1])), self.configs[slot], self.mode,
            self.time_scale, tick,
        )  # fmt: skip
        self.session.put(wire.assign_key(self.run, zid), messages.encode_assignment(a), **PUT)

    def exchange(
        self, view: TickView, field_version: int = 0
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Publish state_tick to the active robots (what the view gives each: sensed x,
        v; for its radio layer the true x now, the previous control step, the true x
        then and that step's channel; the tick's field version). Then wait for their
        controls: u (n, 2), telemetry
        (n, M), which robots answered (n,) and which broadcast a beacon (n,). One that
        has not answered within `deadline` s is a deadline miss; one whose token
        vanished is not waited for."""
        tick, heard, channel = view.tick, view.heard_tick, view.heard_channel
        x, v, true_x, heard_x = (a.tolist() for a in (view.x, view.v, view.true_x, view.heard_x))
        sensed = view.bodies
        switching = self.switches.messages
        for i in np.flatnonzero(view.active).tolist():
            bodies = () if sensed is None else sensed.robot(i)
            state = messages.encode_state(
                tick, heard, x[i], v[i], true_x[i], heard_x[i], channel, bodies, field_version
            )
            if i in switching:
                self._states[i].put(switching[i])
            self._states[i].put(state)
        return self._collect(tick, self.deadline, view.active)

    def _collect(
        self, tick: int, timeout: float, expect: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Controls of `tick` from the `expect`ed slots (default all): u, telemetry, got,
        sent.

        Plain Python per control (a list of flags, the controls kept as they are) and
        numpy once at the end: at 81 robots a numpy call per control costs more than the
        control's decoding."""
        waiting = [True] * self.n if expect is None else expect.tolist()
        remaining = sum(waiting)
        taken: list[messages.Control] = []
        deadline = time.monotonic() + timeout
        next_check = time.monotonic() + POLL_S
        idle = IDLE_S
        while remaining:
            sample = self._controls.handler.try_recv()
            if sample is None:
                if time.monotonic() < next_check:
                    time.sleep(idle)
                    idle = min(2.0 * idle, IDLE_MAX_S)
                    continue
                next_check = time.monotonic() + POLL_S
                self._notice_departures()
                if tick == messages.READY_TICK:
                    self._refused(np.array(waiting))  # before check(): say why a robot left
                self.check()
                for slot in self.gone:
                    remaining -= waiting[slot]
                    waiting[slot] = False
                if time.monotonic() > deadline and remaining:
                    late = np.flatnonzero(waiting)
                    if tick == messages.READY_TICK:
                        raise EmulationError(
                            f"{len(late)} robot(s) never got ready within {timeout:g} s, "
                            f"e.g. slots {late[:10].tolist()}"
                        ) from None
                    self.reports.deadline_misses[late] += 1
                    break
                continue
            idle = IDLE_S
            c = self._control(sample, messages.decode_control)
            if c is None:
                continue  # never this robot's control: the wait for the real one goes on
            if c.tick != tick or not waiting[c.slot]:
                self.unexpected += 1
                continue
            waiting[c.slot] = False
            remaining -= 1
            taken.append(c)
        u = np.zeros((self.n, 2))
        telemetry = np.zeros((self.n, self.m))
        got = np.zeros(self.n, bool)
        sent = np.zeros(self.n, bool)
        if taken:
            slots = [c.slot for c in taken]
            got[slots] = True
            u[slots] = [c.u for c in taken]
            telemetry[slots] = [c.telemetry for c in taken]
            sent[slots] = [c.sent for c in taken]
            self.reports.take(taken)
        return u, telemetry, got, sent

    def publish_newest(
        self,
        tick: int,
        x: np.ndarray,
        v: np.ndarray,
        true_x: np.ndarray,
        bodies: Bodies | None = None,
        field_version: int = 0,
        slots: list[int] | None = None,
    ) -> None:
        """Real time: state_tick of the robots in `slots` (default every one; the robots
        whose phase this tick is, orchestrator.emulation.realtime_robots.phases): sensed x, v
        and true x, each (n, 2), the bodies each senses (None: none) and the field
        version of the world's tick."""
        xs, vs, ts = x.tolist(), v.tolist(), true_x.tolist()
        switching = self.switches.messages
        for i in range(self.n) if slots is None else slots:
            pub = self._newest[i]
            sensed = () if bodies is None else bodies.robot(i)
            # heard_tick and heard_x (lock-step's previous control step) are not read by a
            # real-time robot.
            state = messages.encode_state(
                tick, tick - 1, xs[i], vs[i], ts[i], ts[i], self.channel, sensed, field_version
            )
            if i in switching:
                pub.put(switching[i])
            pub.put(state)

    def take_newest(self) -> list[messages.RealtimeControl]:
        """Real time: every well-formed control with its slot's secret that has arrived
        (malformed and refused ones are counted)."""
        out = []
        while (sample := self._controls.handler.try_recv()) is not None:
            c = self._control(sample, messages.decode_realtime_control)
            if c is not None:  # not the slot's robot: never held, never counted as its own
                out.append(c)
        return out

    def poll(self) -> None:
        """EmulationError if a child that must live died (the field service); note the
        robots whose liveliness token vanished (in `gone`)."""
        self.check()
        self._notice_departures()

    def _refused(self, waiting: np.ndarray) -> None:
        """EmulationError naming a robot that refused its assignment and left (its token
        is gone, or a child of ours exited: a refusal alone, which any robot could
        forge, stops nothing)."""
        try:
            self.check()
            exited = False
        except EmulationError:
            exited = True
        refusals = self.admission.refusals
        for slot in np.flatnonzero(waiting).tolist():
            zid = self.admission.zids[slot]
            if zid in refusals and (exited or zid not in self.liveliness.joined):
                raise EmulationError(
                    f"robot slot {slot} (zenoh id {zid}) refused its assignment and exited: "
                    f"{refusals[zid]}"
                )

    def switch(self, slots: np.ndarray, fault: int, tick: int) -> None:
        """From `tick` on these slots run their own controller (fault OWN) or compromise
        fault `fault`'s: a Switch before each of their states from now on, authenticated
        with the slot's secret (only the orchestrator may put on state keys, and only it
        and the robot know the secret)."""
        self.switches.switch(slots, fault, tick, self.admission.slot_secrets)

    def kill(self, slot: int) -> None:
        """The robot's process dies now: SIGKILL if it is our child, else a KILLED stop
        (it exits at once); then wait (briefly) until its token is gone."""
        if not self.processes.kill(int(self.reports.pids[slot])):
            self._states[slot].put(messages.encode_stop(messages.KILLED))
        deadline = time.monotonic() + TOKEN_WAIT_S
        while slot not in self.gone and time.monotonic() < deadline:
            time.sleep(0.005)
            self._notice_departures()
        self.gone.pop(slot, None)

    def restart(self, slot: int, x: np.ndarray, restarts: int, tick: int) -> bool:
        """Start a new robot process and give it `slot` at true position x at tick
        `tick` (it starts with empty state). False if this orchestrator does not own the
        processes."""
        if self.processes.children is None:
            return False
        known = set(self.admission.zids)
        self.processes.start_robot(slot, restarts)
        deadline = time.monotonic() + JOIN_TIMEOUT_S
        while time.monotonic() < deadline:
            self._notice_departures()
            new = self.admission.ready(self.liveliness.joined - known)
            if new:
                break
            self.check()
            time.sleep(0.05)
        else:
            raise EmulationError(f"the restarted robot {slot} did not join in time")
        self.admission.reassign(slot, new[0])  # the old process's controls: refused
        # A switch in force goes on in the new process, signed with its secret.
        self.switches.sign(slot, self.admission.slot_secrets[slot])
        self._assign(slot, new[0], x, tick)
        only = np.zeros(self.n, bool)
        only[slot] = True
        self._collect(messages.READY_TICK, JOIN_TIMEOUT_S, only)
        self.processes.tolerate_all()
        return True

    def field_down(self) -> None:
        """Stop the field service and wait until the router no longer routes to it, so
        that every query of the outage fails at once (deterministic outage)."""
        self.processes.stop_field()
        request = wire.encode_field_request(self.x0[0], batch=False)
        deadline = time.monotonic() + TOKEN_WAIT_S
        while time.monotonic() < deadline:
            if not list(self.session.get(wire.field_key(self.run), payload=request, timeout=1)):
                return
            time.sleep(0.01)
        raise EmulationError("the stopped field service still answers")

    def field_up(self) -> None:
        self.processes.start_field()
        self.wait_field()

    def stop(self, reason: str) -> None:
        for pub in self._states:
            pub.put(messages.encode_stop(reason))

    def messages(self) -> dict[str, Any]:
        """What the message layer saw, for the ledger: the orchestrator's own counts and,
        per robot process, what it last reported."""
        hellos, reports, rejoins = self.admission, self.reports, self.liveliness.rejoins
        return {
            "controls_ok": self.counts.ok,
            "controls_malformed": self.counts.malformed,
            "controls_unexpected": self.unexpected,
            "controls_refused": sum(self.counts.refused.values()),
            "robots_controls_refused": self.counts.refused_by_slot(self.n),
            "hellos_ok": hellos.counts.ok,
            "hellos_malformed": hellos.counts.malformed,
            "hellos_refused": hellos.refused,
            "robots_malformed": reports.malformed.tolist(),
            "robots_switches_refused": reports.switches_refused.tolist(),
            "switches_refused": int(reports.switches_refused.sum()),
            "robots_field_failures": reports.field_failures.tolist(),
            "robots_late_beacons": reports.late.tolist(),
            "robots_deadline_misses": reports.deadline_misses.tolist(),
            "robots_rejoins": rejoins.tolist(),
            "rejoins": int(rejoins.sum()),
            "deadline_misses": int(reports.deadline_misses.sum()),
            "last_error": self.counts.last_error,
        }
