"""The orchestrator's zenoh side of an emulation: hellos and join tokens, slots and
their secrets, assignments, states out, controls in, and the faults that act on the
robot processes (kill, restart, field service down and up).

Every robot proves its slot on every control with the secret of its hello (agent.process):
the Fleet binds a slot to the secret of the zid it assigns it to, and refuses (drops and
counts per slot, never applies) a control whose secret is not its slot's, so a rogue
control never counts as the robot's for the tick (docs/security.md).
"""

from __future__ import annotations

import hmac
import math
import time
from collections.abc import Callable
from typing import Any, TypeVar

import numpy as np
import zenoh

from fluidswarm.agent.batch import Bodies
from fluidswarm.common import messages, wire
from fluidswarm.common.errors import ControllerError
from fluidswarm.common.faults import OWN, ChannelState
from fluidswarm.common.geometry import start_positions
from fluidswarm.common.scenario import Scenario
from fluidswarm.common.zenohconf import PUT, PUT_DROP, Sender
from fluidswarm.orchestrator.loading import (
    compromise_controllers,
    compromise_programs,
    robot_config,
    robot_configs,
    slot_controllers,
)
from fluidswarm.orchestrator.sim.engine import TickView
from fluidswarm.orchestrator.supervision import Children, EmulationError

C = TypeVar("C", messages.Control, messages.RealtimeControl)

JOIN_TIMEOUT_S = 120.0
"""Starting Python, numpy and zenoh in N processes on 2 cores takes a while."""
TOKEN_WAIT_S = 5.0
"""How long a kill or an outage waits for zenoh to see the process gone."""
FIELDSVC = "fieldsvc"
REJOIN_GRACE_S = 5.0
"""A robot whose liveliness token vanished is dead only if the token has not come back
this long after: a router restart withdraws every token at once, and the robots'
sessions re-declare theirs on reconnecting (about 1 s with zenohconf.RETRY). The
lock-step waits (the world does not advance) while a live robot's token is away."""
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
    """The orchestrator's zenoh side of a run: hello and join, assignment, state out,
    controls in (refused unless they carry their slot's secret)."""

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
        self.controller_names = [cls.name for cls, _ in slot_controllers(scn)]
        self._own_names = list(self.controller_names)  # when not compromised
        self._programs = compromise_programs(scn)  # by fault index
        self._compromise_names = {i: c.name for i, (c, _) in compromise_controllers(scn).items()}
        # The switch in force of each slot (None: never switched): its (tick, program),
        # and the message, authenticated with the slot's secret, that goes before each
        # of its states (agent/switching.py says why it is repeated).
        self.switched: list[tuple[int, int] | None] = [None] * self.n
        self._switch_messages: dict[int, bytes] = {}
        self.m = len(self.controller.telemetry)
        self.uses_field = any(c.controller.uses_field for c in self.configs)
        self.counts = wire.MessageCounts()
        self.unexpected = 0  # well-formed controls for a tick not being waited for
        self.deadline = deadline
        self.children: Children | None = None  # set when the orchestrator owns the processes
        self._agent_argv: list[str] = []  # how to start one more robot process
        self.zids: list[str] = []  # by slot
        self.pids = np.zeros(self.n, np.int64)
        self.robot_malformed = np.zeros(self.n, np.int64)
        self.switches_refused = np.zeros(self.n, np.int64)  # as each robot last reported
        self.field_failures = np.zeros(self.n, np.int64)
        self.late = np.zeros(self.n, np.int64)
        self.late_from: list[tuple[tuple[int, int], ...]] = [()] * self.n  # per receiver
        self.deadline_misses = np.zeros(self.n, np.int64)
        # slot -> monotonic time its liveliness token vanished (it has not come back yet)
        self.gone: dict[int, float] = {}
        self.rejoins = np.zeros(self.n, np.int64)  # tokens that came back (reconnects)
        self.rejoined: list[int] = []  # slots back since the engine last looked
        # Slot secrets: the first hello of a zid binds its secret (a rogue cannot know a
        # zid before its assignment is published, and a later hello cannot rebind it);
        # a slot takes the secret of the zid it is assigned to.
        self.secrets: dict[str, bytes] = {}
        self.slot_secrets: list[bytes | None] = [None] * self.n
        self.hello_counts = wire.MessageCounts()
        self.hellos_refused = 0  # a second, different secret for a zid already known
        self.refusals: dict[str, str] = {}  # zid -> why it refused its assignment
        self._hellos = session.declare_subscriber(
            wire.hello_pattern(run), zenoh.handlers.FifoChannel(CONTROL_QUEUE)
        )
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
        # No Python callback here either: one that waits for the GIL inside zenoh while
        # the main thread waits inside zenoh deadlocked a 324-robot start-up.
        # Join tokens are tracked from this subscriber (with the tokens that exist
        # already: robots may start first), not by repeated liveliness queries, which
        # cost the router O(N) each and under a 324-robot start-up never all came back
        # within their timeout.
        self.joined: set[str] = set()
        self._liveliness = session.liveliness().declare_subscriber(
            wire.join_pattern(run), zenoh.handlers.FifoChannel(CONTROL_QUEUE), history=True
        )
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

    def _notice_hellos(self) -> None:
        """Take the hellos that arrived: the first secret of a zid is its secret."""
        while (sample := self._hellos.handler.try_recv()) is not None:
            zid = str(sample.key_expr).rsplit("/", 1)[1]
            if not wire.is_key_chunk(zid):
                self.hello_counts.count_malformed(wire.MalformedMessage(f"zenoh id {zid!r}"))
                continue  # no key can be made for it: it can never be assigned
            try:
                hello = messages.decode_hello(sample.payload.to_bytes())
            except wire.MalformedMessage as err:
                self.hello_counts.count_malformed(err)
                continue
            self.hello_counts.count_ok()
            if isinstance(hello, messages.Refusal):
                self.refusals[zid] = hello.reason  # believed once its token is gone too
                continue
            known = self.secrets.setdefault(zid, hello.secret)
            if not hmac.compare_digest(known, hello.secret):
                self.hellos_refused += 1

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
                self.controller_names[c.slot], c.slot, c.tick, c.text, log=self.log_of(c.slot)
            )
        return c

    def log_of(self, slot: int) -> str:
        """Where the slot's robot process writes its log ("" when not ours)."""
        if self.children is None:
            return ""
        name = self.children.by_pid(int(self.pids[slot]))
        return "" if name is None else str(self.children.log_dir / f"{name}.log")

    def authentic(self, slot: int, secret: bytes) -> bool:
        """True if `secret` is the slot's; else the control is refused and counted."""
        expected = self.slot_secrets[slot]
        if expected is not None and hmac.compare_digest(expected, secret):
            return True
        self.counts.count_refused(slot)
        return False

    def _notice_departures(self) -> None:
        """Track hellos and join tokens: `joined` holds the zids with a token now; slots
        whose robot's token vanished (crash, kill, lost link) go to `gone`."""
        self._notice_hellos()
        while (sample := self._liveliness.handler.try_recv()) is not None:
            zid = str(sample.key_expr).rsplit("/", 1)[1]
            if not wire.is_key_chunk(zid):
                continue  # its hello was refused too (_notice_hellos)
            slot = self.zids.index(zid) if zid in self.zids else None
            if sample.kind != zenoh.SampleKind.DELETE:
                self.joined.add(zid)
                if slot is not None and self.gone.pop(slot, None) is not None:
                    self.rejoins[slot] += 1  # its session reconnected (e.g. router restart)
                    self.rejoined.append(slot)
                continue
            self.joined.discard(zid)
            if slot is not None:
                self.gone.setdefault(slot, time.monotonic())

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
        now = time.monotonic()
        died = sorted(
            s
            for s, since in self.gone.items()
            if alive[s] and (now - since >= REJOIN_GRACE_S or self.exited(s))
        )
        for s in died:
            del self.gone[s]
        return died

    def take_rejoined(self) -> list[int]:
        """The slots whose token came back since the last call, sorted."""
        back = sorted(set(self.rejoined))
        self.rejoined.clear()
        return back

    def exited(self, slot: int) -> bool:
        """True if the slot's process is a child of ours that has exited."""
        name = self.children.by_pid(int(self.pids[slot])) if self.children else None
        return name is not None and self.children.procs[name].poll() is not None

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
        return sorted(z for z in self.joined if z in self.secrets)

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
            silent = len(self.joined) - len(zids)
            raise EmulationError(
                f"{len(zids)} of {self.n} robots joined within {timeout:g} s"
                + (f" ({silent} more without a hello: an older robot program?)" if silent else "")
            )
        zids = zids[: self.n]
        self.zids = zids
        # Every slot is bound before any assignment (which names its zid) is published.
        self.slot_secrets = [self.secrets[zid] for zid in zids]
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
        for i in np.flatnonzero(view.active).tolist():
            bodies = () if sensed is None else sensed.robot(i)
            state = messages.encode_state(
                tick, heard, x[i], v[i], true_x[i], heard_x[i], channel, bodies, field_version
            )
            if i in self._switch_messages:
                self._states[i].put(self._switch_messages[i])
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
                    self.deadline_misses[late] += 1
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
            self.robot_malformed[slots] = [c.malformed for c in taken]
            self.switches_refused[slots] = [c.switches_refused for c in taken]
            self.pids[slots] = [c.pid for c in taken]
            self.field_failures[slots] = [c.field_failures for c in taken]
            self.late[slots] = [c.late for c in taken]
            for c in taken:
                self.late_from[c.slot] = c.late_from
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
        whose phase this tick is, orchestrator.emulation.realtime.phases): sensed x, v
        and true x, each (n, 2), the bodies each senses (None: none) and the field
        version of the world's tick."""
        xs, vs, ts = x.tolist(), v.tolist(), true_x.tolist()
        for i in range(self.n) if slots is None else slots:
            pub = self._newest[i]
            sensed = () if bodies is None else bodies.robot(i)
            # heard_tick and heard_x (lock-step's previous control step) are not read by a
            # real-time robot.
            state = messages.encode_state(
                tick, tick - 1, xs[i], vs[i], ts[i], ts[i], self.channel, sensed, field_version
            )
            if i in self._switch_messages:
                pub.put(self._switch_messages[i])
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
        for slot in np.flatnonzero(waiting).tolist():
            zid = self.zids[slot]
            if zid in self.refusals and (exited or zid not in self.joined):
                raise EmulationError(
                    f"robot slot {slot} (zenoh id {zid}) refused its assignment and exited: "
                    f"{self.refusals[zid]}"
                )

    def switch(self, slots: np.ndarray, fault: int, tick: int) -> None:
        """From `tick` on these slots run their own controller (fault OWN) or compromise
        fault `fault`'s: a Switch before each of their states from now on, authenticated
        with the slot's secret (only the orchestrator may put on state keys, and only it
        and the robot know the secret)."""
        program = 0 if fault == OWN else self._programs[fault]
        for s in np.asarray(slots).tolist():
            self.switched[s] = (tick, program)
            self._sign(s)
            own = fault == OWN
            self.controller_names[s] = self._own_names[s] if own else self._compromise_names[fault]

    def _sign(self, slot: int) -> None:
        """The message of the slot's switch in force, under its (current) secret."""
        switched, secret = self.switched[slot], self.slot_secrets[slot]
        if switched is not None and secret is not None:
            self._switch_messages[slot] = messages.encode_switch(secret, slot, *switched)

    def kill(self, slot: int) -> None:
        """The robot's process dies now: SIGKILL if it is our child, else a KILLED stop
        (it exits at once); then wait (briefly) until its token is gone."""
        name = self.children.by_pid(int(self.pids[slot])) if self.children else None
        if name is not None:
            self.children.kill(name)
        else:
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
        if self.children is None:
            return False
        known = set(self.zids)
        self.children.start(f"agent-{slot:04d}-restart{restarts}", self._agent_argv)
        deadline = time.monotonic() + JOIN_TIMEOUT_S
        while time.monotonic() < deadline:
            self._notice_departures()
            new = sorted(z for z in self.joined - known if z in self.secrets)
            if new:
                break
            self.check()
            time.sleep(0.05)
        else:
            raise EmulationError(f"the restarted robot {slot} did not join in time")
        self.zids[slot] = new[0]
        self.slot_secrets[slot] = self.secrets[new[0]]  # the old process's controls: refused
        self._sign(slot)  # a switch in force goes on in the new process
        self._assign(slot, new[0], x, tick)
        only = np.zeros(self.n, bool)
        only[slot] = True
        self._collect(messages.READY_TICK, JOIN_TIMEOUT_S, only)
        self.children.tolerated.update(self.children.procs)
        return True

    def field_down(self) -> None:
        """Stop the field service and wait until the router no longer routes to it, so
        that every query of the outage fails at once (deterministic outage)."""
        self.children.terminate(FIELDSVC)
        request = wire.encode_field_request(self.x0[0], batch=False)
        deadline = time.monotonic() + TOKEN_WAIT_S
        while time.monotonic() < deadline:
            if not list(self.session.get(wire.field_key(self.run), payload=request, timeout=1)):
                return
            time.sleep(0.01)
        raise EmulationError("the stopped field service still answers")

    def field_up(self) -> None:
        self.children.restart(FIELDSVC)
        self.wait_field()

    def stop(self, reason: str) -> None:
        for pub in self._states:
            pub.put(messages.encode_stop(reason))

    def messages(self) -> dict[str, Any]:
        """What the message layer saw, for the ledger: the orchestrator's own counts and,
        per robot process, what it last reported."""
        return {
            "controls_ok": self.counts.ok,
            "controls_malformed": self.counts.malformed,
            "controls_unexpected": self.unexpected,
            "controls_refused": sum(self.counts.refused.values()),
            "robots_controls_refused": self.counts.refused_by_slot(self.n),
            "hellos_ok": self.hello_counts.ok,
            "hellos_malformed": self.hello_counts.malformed,
            "hellos_refused": self.hellos_refused,
            "robots_malformed": self.robot_malformed.tolist(),
            "robots_switches_refused": self.switches_refused.tolist(),
            "switches_refused": int(self.switches_refused.sum()),
            "robots_field_failures": self.field_failures.tolist(),
            "robots_late_beacons": self.late.tolist(),
            "robots_deadline_misses": self.deadline_misses.tolist(),
            "robots_rejoins": self.rejoins.tolist(),
            "rejoins": int(self.rejoins.sum()),
            "deadline_misses": int(self.deadline_misses.sum()),
            "last_error": self.counts.last_error,
        }
