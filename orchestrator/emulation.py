"""The lock-step multi-process engine: every robot its own process, the field its own.

The orchestrator opens the run's zenoh router, starts `fluidswarm fieldsvc` and N
`fluidswarm agent` processes as its clients, gives each joined robot a slot, then runs
the in-process engine's tick (orchestrator.engine) with one change: the robots' think
step happens in their processes. Per tick k it publishes state_k to every robot, waits
for every control_k, and integrates and records exactly as `Engine` does, so a scenario
and seed give the same trajectory bits with either engine (tests/test_emulation.py).

Every robot proves its slot on every control with the secret of its hello (agent.node):
the Fleet binds a slot to the secret of the zid it assigns it to, and refuses (drops and
counts per slot, never applies) a control whose secret is not its slot's, so a rogue
control never counts as the robot's for the tick (docs/security.md).

The per-link ledger is accounted here by the same keyed radio model the robots' radio
layers apply (orchestrator.channel over agent.radio), with beacon contents left out:
the draws are keyed per link and tick, so it counts the decisions the robots made.
"""

from __future__ import annotations

import contextlib
import ctypes
import hmac
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from agent.controller import BEACON_WIDTH, ControlOutput
from agent.node import BLOCK, MOVE_MARGIN
from common import lockstep, wire, zenohconf
from common.faults import ChannelState
from common.geometry import start_positions
from common.scenario import Scenario, ScenarioError
from orchestrator.engine import DirectionField, Engine, RunSummary

JOIN_TIMEOUT_S = 120.0
"""Starting Python, numpy and zenoh in N processes on 2 cores takes a while."""
TICK_DEADLINE_S = 10.0
"""Lock-step: a robot whose control has not come this long after its state is held at zero
acceleration for the tick and counted (a deadline miss); the run goes on."""
TOKEN_WAIT_S = 5.0
"""How long a kill or an outage waits for zenoh to see the process gone."""
FIELDSVC = "fieldsvc"
STOP_GRACE_S = 5.0
"""How long children get to exit after the stop message or SIGTERM before SIGKILL."""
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


class EmulationError(RuntimeError):
    """A robot or the field service failed or never answered: the run cannot go on."""


def free_endpoint() -> str:
    """tcp/127.0.0.1:<a port free right now> (loopback only)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


class Children:
    """The child processes of a run; `stop` ends each: wait, SIGTERM, then SIGKILL."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.procs: dict[str, subprocess.Popen] = {}
        self.argv: dict[str, list[str]] = {}
        self.tolerated: set[str] = set()  # may exit during the run (robots once admitted)
        self._services: list[str] = []
        self._logs: list[Any] = []

    def start(self, name: str, argv: list[str], *, stops_itself: bool = True) -> None:
        """Start `fluidswarm ARGV...` (again, if `name` ran before: its log goes on); one
        that does not stop by itself at the end of a run (a service) is sent SIGTERM as
        soon as `stop` is called."""
        self.log_dir.mkdir(parents=True, exist_ok=True)
        log = open(self.log_dir / f"{name}.log", "ab")
        self._logs.append(log)
        self.argv[name] = argv
        # Own session: a terminal's Ctrl-C reaches the orchestrator only, which stops
        # the children in order.
        self.procs[name] = subprocess.Popen(
            [sys.executable, "-m", "orchestrator.cli", *argv],
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            preexec_fn=_die_with_parent,
            env=_child_env(),
        )
        if not stops_itself and name not in self._services:
            self._services.append(name)

    def by_pid(self, pid: int) -> str | None:
        return next((n for n, p in self.procs.items() if p.pid == pid), None)

    def kill(self, name: str) -> None:
        """SIGKILL a child and reap it: it dies at once, without any cleanup of its own."""
        p = self.procs[name]
        self.tolerated.add(name)
        if p.poll() is None:
            p.kill()
        p.wait()

    def terminate(self, name: str) -> None:
        """SIGTERM a child and wait for it (SIGKILL after STOP_GRACE_S)."""
        p = self.procs[name]
        self.tolerated.add(name)
        self._terminate(p)
        try:
            p.wait(timeout=STOP_GRACE_S)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()

    def restart(self, name: str) -> None:
        """Start a stopped child again with its argv."""
        self.tolerated.discard(name)
        self.start(name, self.argv[name], stops_itself=name not in self._services)

    def check(self) -> None:
        """EmulationError naming any child that has exited and was not allowed to."""
        dead = {
            n: p.returncode
            for n, p in self.procs.items()
            if p.poll() is not None and n not in self.tolerated
        }
        if dead:
            first = sorted(dead)[0]
            raise EmulationError(
                f"{len(dead)} child process(es) exited during the run, e.g. {first} with "
                f"code {dead[first]} (see {self.log_dir / (first + '.log')})"
            )

    def stop(self, grace: float = STOP_GRACE_S) -> None:
        """Give every child `grace` s to exit, then SIGTERM, then SIGKILL after STOP_GRACE_S."""
        for name in self._services:
            self._terminate(self.procs[name])
        self._wait(time.monotonic() + grace)
        for p in self.procs.values():
            self._terminate(p)
        self._wait(time.monotonic() + STOP_GRACE_S)
        for p in self.procs.values():
            if p.poll() is None:
                p.kill()
        for p in self.procs.values():
            p.wait()
        for log in self._logs:
            log.close()

    @staticmethod
    def _terminate(p: subprocess.Popen) -> None:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)

    def _wait(self, deadline: float) -> None:
        for p in self.procs.values():
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(timeout=max(0.0, deadline - time.monotonic()))


class Fleet:
    """The orchestrator's zenoh side of a run: hello and join, assignment, state out,
    controls in (refused unless they carry their slot's secret)."""

    def __init__(
        self, session: zenoh.Session, run: str, scn: Scenario, check: Callable[[], None]
    ) -> None:
        self.session = session
        self.run = run
        self.scn = scn
        self.check = check
        self.x0 = start_positions(scn)
        self.n = len(self.x0)
        self.counts = wire.MessageCounts()
        self.unexpected = 0  # well-formed controls for a tick not being waited for
        self.deadline = TICK_DEADLINE_S
        self.children: Children | None = None  # set when the orchestrator owns the processes
        self._agent_argv: list[str] = []  # how to start one more robot process
        self.mode, self.time_scale = "lockstep", 1.0  # set by admit
        self.zids: list[str] = []  # by slot
        self.pids = np.zeros(self.n, np.int64)
        self.robot_malformed = np.zeros(self.n, np.int64)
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
        self._hellos = session.declare_subscriber(
            wire.hello_pattern(run), zenoh.handlers.FifoChannel(CONTROL_QUEUE)
        )
        # Controls wait in a FifoChannel that the main thread polls. Not a Python
        # callback: this process is the router, and a callback would make zenoh's
        # threads wait for the GIL whenever the main thread works.
        self._controls = session.declare_subscriber(
            wire.control_pattern(run), zenoh.handlers.FifoChannel(CONTROL_QUEUE)
        )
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
        self._states = [
            session.declare_publisher(wire.state_key(run, i), **BLOCK) for i in range(self.n)
        ]

    def _notice_hellos(self) -> None:
        """Take the hellos that arrived: the first secret of a zid is its secret."""
        while (sample := self._hellos.handler.try_recv()) is not None:
            zid = str(sample.key_expr).rsplit("/", 1)[1]
            try:
                hello = lockstep.decode_hello(sample.payload.to_bytes())
            except wire.MalformedMessage as err:
                self.hello_counts.count_malformed(err)
                continue
            self.hello_counts.count_ok()
            known = self.secrets.setdefault(zid, hello.secret)
            if not hmac.compare_digest(known, hello.secret):
                self.hellos_refused += 1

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

    def admit(
        self, timeout: float = JOIN_TIMEOUT_S, mode: str = "lockstep", time_scale: float = 1.0
    ) -> list[str]:
        """Wait for n join tokens with a hello; slot i goes to the i-th zid in sorted order
        (the slot only routes messages and indexes records, the control law never reads
        it), starts at start position i and takes that zid's secret. Returns the zids by
        slot once all are ready. mode and time_scale go into the assignments
        (lockstep.Assignment)."""
        deadline = time.monotonic() + timeout
        zids: list[str] = []
        while time.monotonic() < deadline:
            self._notice_departures()
            zids = sorted(z for z in self.joined if z in self.secrets)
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
        self.zids, self.mode, self.time_scale = zids, mode, time_scale
        # Every slot is bound before any assignment (which names its zid) is published.
        self.slot_secrets = [self.secrets[zid] for zid in zids]
        text = robot_scenario(self.scn)
        for slot, zid in enumerate(zids):
            a = lockstep.Assignment(slot, self.n, text, self.x0[slot], mode, time_scale)
            self.session.put(
                wire.assign_key(self.run, zid),
                lockstep.encode_assignment(a),
                congestion_control=zenoh.CongestionControl.BLOCK,
            )
        self._collect(lockstep.READY_TICK, timeout)
        return zids

    def exchange(
        self,
        tick: int,
        x: np.ndarray,
        v: np.ndarray,
        true_x: np.ndarray,
        heard_x: np.ndarray,
        active: np.ndarray,
        channel: ChannelState,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Publish state_tick to the active robots: sensed x, v (n, 2); for their radio
        layers true_x (n, 2) now, heard_x (n, 2) and `channel` of tick - 1, for the
        beacons they hear now. Then wait for their
        controls: u (n, 2), rho (n,) and which robots answered (n,). One that has not
        answered within `deadline` s is a deadline miss; one whose token vanished is not
        waited for."""
        for i in np.flatnonzero(active):
            state = lockstep.encode_state(tick, x[i], v[i], true_x[i], heard_x[i], channel)
            self._states[i].put(state)
        return self._collect(tick, self.deadline, active)

    def _collect(
        self, tick: int, timeout: float, expect: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Controls of `tick` from the `expect`ed slots (default all): u, rho, got."""
        u = np.zeros((self.n, 2))
        rho = np.zeros(self.n)
        got = np.zeros(self.n, bool)
        waiting = np.ones(self.n, bool) if expect is None else expect.copy()
        deadline = time.monotonic() + timeout
        next_check = time.monotonic() + POLL_S
        idle = IDLE_S
        while waiting.any():
            sample = self._controls.handler.try_recv()
            if sample is None:
                if time.monotonic() < next_check:
                    time.sleep(idle)
                    idle = min(2.0 * idle, IDLE_MAX_S)
                    continue
                next_check = time.monotonic() + POLL_S
                self.check()
                self._notice_departures()
                waiting[list(self.gone)] = False
                if time.monotonic() > deadline:
                    late = np.flatnonzero(waiting)
                    if tick == lockstep.READY_TICK:
                        raise EmulationError(
                            f"{len(late)} robot(s) never got ready within {timeout:g} s, "
                            f"e.g. slots {late[:10].tolist()}"
                        ) from None
                    self.deadline_misses[late] += 1
                    break
                continue
            idle = IDLE_S
            try:
                c = lockstep.decode_control(sample.payload.to_bytes())
                if c.slot >= self.n:
                    raise wire.MalformedMessage(f"slot {c.slot} out of range")
            except wire.MalformedMessage as err:
                self.counts.count_malformed(err)
                continue
            if not self.authentic(c.slot, c.secret):
                continue  # never this robot's control: the wait for the real one goes on
            self.counts.count_ok()
            if c.tick != tick or not waiting[c.slot]:
                self.unexpected += 1
                continue
            waiting[c.slot] = False
            got[c.slot] = True
            u[c.slot] = c.u
            rho[c.slot] = c.rho
            self.robot_malformed[c.slot] = c.malformed
            self.pids[c.slot] = c.pid
            self.field_failures[c.slot] = c.field_failures
            self.late[c.slot] = c.late
            self.late_from[c.slot] = c.late_from
        return u, rho, got

    def kill(self, slot: int) -> None:
        """The robot's process dies now: SIGKILL if it is our child, else a KILLED stop
        (it exits at once); then wait (briefly) until its token is gone."""
        name = self.children.by_pid(int(self.pids[slot])) if self.children else None
        if name is not None:
            self.children.kill(name)
        else:
            self._states[slot].put(lockstep.encode_stop(lockstep.KILLED))
        deadline = time.monotonic() + TOKEN_WAIT_S
        while slot not in self.gone and time.monotonic() < deadline:
            time.sleep(0.005)
            self._notice_departures()
        self.gone.pop(slot, None)

    def restart(self, slot: int, x: np.ndarray, restarts: int) -> bool:
        """Start a new robot process and give it `slot` at true position x (it starts
        with empty state). False if this orchestrator does not own the processes."""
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
        text = robot_scenario(self.scn)
        a = lockstep.Assignment(slot, self.n, text, x, self.mode, self.time_scale)
        self.session.put(
            wire.assign_key(self.run, new[0]),
            lockstep.encode_assignment(a),
            congestion_control=zenoh.CongestionControl.BLOCK,
        )
        only = np.zeros(self.n, bool)
        only[slot] = True
        self._collect(lockstep.READY_TICK, JOIN_TIMEOUT_S, only)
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
            pub.put(lockstep.encode_stop(reason))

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
            "robots_field_failures": self.field_failures.tolist(),
            "robots_late_beacons": self.late.tolist(),
            "robots_deadline_misses": self.deadline_misses.tolist(),
            "robots_rejoins": self.rejoins.tolist(),
            "rejoins": int(self.rejoins.sum()),
            "deadline_misses": int(self.deadline_misses.sum()),
            "last_error": self.counts.last_error,
        }


def robot_scenario(scn: Scenario) -> str:
    """The resolved scenario as a robot gets it: without the fault schedule, which only
    the orchestrator knows (a robot learns of a channel change when it takes effect)."""
    return scn.model_copy(update={"faults": []}).to_toml()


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


@contextlib.contextmanager
def launched(
    scn: Scenario,
    field: DirectionField,
    scenario_file: Path,
    out_dir: Path,
    listen: str | None = None,
    log: Callable[[str], None] = print,
    deadline: float = TICK_DEADLINE_S,
    **external: Any,
) -> Iterator[ProcessEngine]:
    """A ProcessEngine with its router, field service and robot processes running;
    every child is stopped on leaving, whatever happened (also on KeyboardInterrupt).

    scenario_file: the resolved scenario as TOML (the field service's input).
    external: connect, spawn_robots, spawn_fieldsvc of fleet_launched (deployments).
    """
    with fleet_launched(scn, scenario_file, out_dir, listen, log, **external) as fleet:
        fleet.deadline = deadline
        yield ProcessEngine(scn, field, fleet)


@contextlib.contextmanager
def fleet_launched(
    scn: Scenario,
    scenario_file: Path,
    out_dir: Path,
    listen: str | None = None,
    log: Callable[[str], None] = print,
    *,
    mode: str = "lockstep",
    time_scale: float = 1.0,
    make_fleet: Callable[[zenoh.Session, str, Scenario, Callable[[], None]], Fleet] = Fleet,
    connect: Sequence[str] = (),
    spawn_robots: bool = True,
    spawn_fieldsvc: bool = True,
) -> Iterator[Fleet]:
    """The router, the field service and the robot processes of a run, the robots admitted
    in `mode` (with `time_scale` for "realtime"), as a Fleet made by make_fleet(session,
    run, scn, check); on leaving the robots are told to stop and every child is stopped,
    whatever happened (also on KeyboardInterrupt).

    Deployments (docker/, orchestrator/deploy.py) start some of these elsewhere: with
    `connect` the orchestrator is a client of the router(s) there instead of opening its
    own; without spawn_robots it waits for scn.swarm.count robots to join (anonymous,
    slots given on joining, as always), without spawn_fieldsvc for a field service to
    answer. A robot it did not start is killed by a KILLED stop and is not restarted;
    field outages need the field service and the robots started here."""
    if not (spawn_fieldsvc and spawn_robots) and any(f.kind == "field_outage" for f in scn.faults):
        raise ScenarioError(
            "field_outage faults need the robots and field service started by the run"
        )
    endpoint = connect[0] if connect else listen or free_endpoint()
    run = scn.name
    children = Children(out_dir / "processes")
    previous = signal.getsignal(signal.SIGTERM)
    signal.signal(signal.SIGTERM, _interrupt)
    try:
        conf = (
            zenohconf.client_config(list(connect))
            if connect
            else zenohconf.router_config([endpoint])
        )
        with zenoh.open(conf) as session:
            log(f"processes: {'client of' if connect else 'router on'} {endpoint}, run {run}")
            fleet = make_fleet(session, run, scn, children.check)
            argv_connect = ["--connect", endpoint]
            # Faults act on the processes (None: on robots it does not own, see above).
            fleet.children = children if spawn_robots else None
            fleet._agent_argv = ["agent", *argv_connect, "--run", run]
            t0 = time.perf_counter()  # from the first spawn: starting N interpreters is most of it
            if spawn_fieldsvc:
                children.start(
                    FIELDSVC,
                    # No polling after a query: with N robots on 2 cores it steals their CPU.
                    ["fieldsvc", str(scenario_file), *argv_connect, "--run", run, "--spin-us", "0"],
                    stops_itself=False,
                )
            for i in range(fleet.n if spawn_robots else 0):
                children.start(f"agent-{i:04d}", ["agent", *argv_connect, "--run", run])
            fleet.wait_field()
            fleet.admit(mode=mode, time_scale=time_scale)
            children.tolerated.update(n for n in children.procs if n != FIELDSVC)
            log(
                f"processes: field service and {fleet.n} robots up in "
                f"{time.perf_counter() - t0:.1f} s"
            )
            try:
                yield fleet
            finally:
                fleet.stop("run over")
                children.stop()
    finally:
        children.stop(grace=0.0)
        signal.signal(signal.SIGTERM, previous)


def _child_env() -> dict[str, str]:
    """This process's environment without its zenoh credentials: a child never acts
    with the orchestrator's role (docs/security.md)."""
    secret = (zenohconf.USER_ENV, zenohconf.PASSWORD_ENV)
    return {k: v for k, v in os.environ.items() if k not in secret}


def _die_with_parent() -> None:
    """In the child, before exec: Linux sends it SIGKILL when the orchestrator dies
    (PR_SET_PDEATHSIG), so even a SIGKILLed orchestrator leaves no child behind."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)


PR_SET_PDEATHSIG = 1


def _interrupt(_signum: int, _frame: Any) -> None:
    raise KeyboardInterrupt


def live_children(pid: int | None = None) -> list[int]:
    """Pids of the live processes whose parent is `pid` (default this one; from /proc)."""
    pid = os.getpid() if pid is None else pid
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()
        if int(fields[1]) == pid and fields[0] != "Z":
            out.append(int(entry.name))
    return out
