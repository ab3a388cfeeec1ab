"""The lock-step multi-process engine: every robot its own process, the field its own.

The orchestrator opens the run's zenoh router, starts `fluidswarm fieldsvc` and N
`fluidswarm agent` processes as its clients, gives each joined robot a slot, then runs
the in-process engine's tick (orchestrator.engine) with one change: the robots' think
step happens in their processes. Per tick k it publishes state_k to every robot, waits
for every control_k, and integrates and records exactly as `Engine` does, so a scenario
and seed give the same trajectory bits with either engine (tests/test_emulation.py).

The per-link ledger is accounted here by the same keyed radio model the robots' radio
layers apply (orchestrator.channel over agent.radio), with beacon contents left out:
the draws are keyed per link and tick, so it counts the decisions the robots made.
"""

from __future__ import annotations

import contextlib
import os
import queue
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from agent.controller import BEACON_WIDTH, ControlOutput
from agent.node import BLOCK, MOVE_MARGIN
from common import lockstep, wire, zenohconf
from common.geometry import start_positions
from common.scenario import Scenario
from orchestrator.engine import DirectionField, Engine, RunSummary

JOIN_TIMEOUT_S = 120.0
"""Starting Python, numpy and zenoh in N processes on 2 cores takes a while."""
TICK_TIMEOUT_S = 30.0
"""A robot that sends no control for this long is reported (the run stops with an error)."""
STOP_GRACE_S = 5.0
"""How long children get to exit after the stop message or SIGTERM before SIGKILL."""
POLL_S = 0.5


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
        self._services: list[str] = []
        self._logs: list[Any] = []

    def start(self, name: str, argv: list[str], *, stops_itself: bool = True) -> None:
        """Start `fluidswarm ARGV...`; one that does not stop by itself at the end of a
        run (a service) is sent SIGTERM as soon as `stop` is called."""
        self.log_dir.mkdir(parents=True, exist_ok=True)
        log = open(self.log_dir / f"{name}.log", "wb")
        self._logs.append(log)
        # Own session: a terminal's Ctrl-C reaches the orchestrator only, which stops
        # the children in order.
        self.procs[name] = subprocess.Popen(
            [sys.executable, "-m", "orchestrator.cli", *argv],
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        if not stops_itself:
            self._services.append(name)

    def check(self) -> None:
        """EmulationError naming any child that has exited."""
        dead = {n: p.returncode for n, p in self.procs.items() if p.poll() is not None}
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
    """The orchestrator's zenoh side of a run: join, assignment, state out, controls in."""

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
        self.robot_malformed = np.zeros(self.n, np.int64)
        self._inbox: queue.SimpleQueue[bytes] = queue.SimpleQueue()
        # A Python callback only moves bytes to a queue (no zenoh call inside it): the
        # main thread can then wait with a timeout and notice dead children.
        self._controls = session.declare_subscriber(
            wire.control_pattern(run), lambda s: self._inbox.put(s.payload.to_bytes())
        )
        self._states = [
            session.declare_publisher(wire.state_key(run, i), **BLOCK) for i in range(self.n)
        ]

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

    def admit(self, timeout: float = JOIN_TIMEOUT_S) -> list[str]:
        """Wait for n join tokens; slot i goes to the i-th zid in sorted order (the slot
        only routes messages and indexes records, the control law never reads it) and
        starts at start position i. Returns the zids by slot once all are ready."""
        deadline = time.monotonic() + timeout
        zids: list[str] = []
        while time.monotonic() < deadline:
            replies = self.session.liveliness().get(wire.join_pattern(self.run), timeout=1)
            zids = sorted(str(r.ok.key_expr).rsplit("/", 1)[1] for r in replies if r.ok)
            if len(zids) >= self.n:
                break
            self.check()
            time.sleep(0.1)
        else:
            raise EmulationError(f"{len(zids)} of {self.n} robots joined within {timeout:g} s")
        zids = zids[: self.n]
        text = self.scn.to_toml()
        for slot, zid in enumerate(zids):
            a = lockstep.Assignment(slot, self.n, text, self.x0[slot])
            self.session.put(
                wire.assign_key(self.run, zid),
                lockstep.encode_assignment(a),
                congestion_control=zenoh.CongestionControl.BLOCK,
            )
        self._collect(lockstep.READY_TICK, timeout)
        return zids

    def exchange(self, tick: int, x: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Publish state_tick (sensed = true: no sensor noise yet), wait for every control:
        u (n, 2), rho (n,)."""
        for i, pub in enumerate(self._states):
            pub.put(lockstep.encode_state(tick, x[i], v[i], x[i]))
        return self._collect(tick, TICK_TIMEOUT_S)

    def _collect(self, tick: int, timeout: float) -> tuple[np.ndarray, np.ndarray]:
        u = np.zeros((self.n, 2))
        rho = np.zeros(self.n)
        got = np.zeros(self.n, bool)
        missing = self.n
        deadline = time.monotonic() + timeout
        while missing:
            try:
                payload = self._inbox.get(timeout=POLL_S)
            except queue.Empty:
                self.check()
                if time.monotonic() > deadline:
                    late = np.flatnonzero(~got)[:10].tolist()
                    raise EmulationError(
                        f"{missing} robot(s) sent no control for tick {tick} within "
                        f"{timeout:g} s, e.g. slots {late}"
                    ) from None
                continue
            try:
                c = lockstep.decode_control(payload)
                if c.slot >= self.n:
                    raise wire.MalformedMessage(f"slot {c.slot} out of range")
            except wire.MalformedMessage as err:
                self.counts.count_malformed(err)
                continue
            self.counts.count_ok()
            if c.tick != tick or got[c.slot]:
                self.unexpected += 1
                continue
            got[c.slot] = True
            missing -= 1
            u[c.slot] = c.u
            rho[c.slot] = c.rho
            self.robot_malformed[c.slot] = c.malformed
        return u, rho

    def stop(self, reason: str) -> None:
        for pub in self._states:
            pub.put(lockstep.encode_stop(reason))

    def messages(self) -> dict[str, Any]:
        """What the message layer saw, for the ledger."""
        return {
            "controls_ok": self.counts.ok,
            "controls_malformed": self.counts.malformed,
            "controls_unexpected": self.unexpected,
            "robots_malformed": self.robot_malformed.tolist(),
            "last_error": self.counts.last_error,
        }


class ProcessEngine(Engine):
    """`Engine` whose think step runs in the robot processes of a `Fleet`."""

    def __init__(self, scn: Scenario, field: DirectionField, fleet: Fleet) -> None:
        super().__init__(scn, field)
        self.fleet = fleet
        self.max_move = MOVE_MARGIN * scn.control.comm_range
        self.fast_ticks = 0  # ticks in which a robot moved farther than its cells allow

    def _think(self) -> ControlOutput:
        self.radio.inbox(self.tick)  # the ledger's radio releases (counts what was heard)
        u, rho = self.fleet.exchange(self.tick, self.world.x, self.world.v)
        beacon = np.zeros((self.n, BEACON_WIDTH))
        beacon[:, 4] = rho
        return ControlOutput(u, beacon, rho)

    def step(self, sink: Any = None) -> None:
        x0 = self.world.x
        super().step(sink)
        d = self.world.x - x0
        if (d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]).max() > self.max_move * self.max_move:
            self.fast_ticks += 1

    def run(self, *args: Any, **kwargs: Any) -> RunSummary:
        summary = super().run(*args, **kwargs)
        messages = self.fleet.messages() | {"fast_ticks": self.fast_ticks}
        return replace(summary, ledger=summary.ledger | {"messages": messages})


@contextlib.contextmanager
def launched(
    scn: Scenario,
    field: DirectionField,
    scenario_file: Path,
    out_dir: Path,
    listen: str | None = None,
    log: Callable[[str], None] = print,
) -> Iterator[ProcessEngine]:
    """A ProcessEngine with its router, field service and robot processes running;
    every child is stopped on leaving, whatever happened (also on KeyboardInterrupt).

    scenario_file: the resolved scenario as TOML (the field service's input).
    """
    endpoint = listen or free_endpoint()
    run = scn.name
    children = Children(out_dir / "processes")
    previous = signal.getsignal(signal.SIGTERM)
    signal.signal(signal.SIGTERM, _interrupt)
    try:
        with zenoh.open(zenohconf.router_config([endpoint])) as session:
            log(f"processes: router on {endpoint}, run {run}")
            fleet = Fleet(session, run, scn, children.check)
            connect = ["--connect", endpoint]
            children.start(
                "fieldsvc",
                # No polling after a query: with N robots on 2 cores it steals their CPU.
                ["fieldsvc", str(scenario_file), *connect, "--run", run, "--spin-us", "0"],
                stops_itself=False,
            )
            for i in range(fleet.n):
                children.start(f"agent-{i:04d}", ["agent", *connect, "--run", run])
            t0 = time.perf_counter()
            fleet.wait_field()
            fleet.admit()
            log(
                f"processes: field service and {fleet.n} robots up in "
                f"{time.perf_counter() - t0:.1f} s"
            )
            engine = ProcessEngine(scn, field, fleet)
            try:
                yield engine
            finally:
                fleet.stop("run over")
                children.stop()
    finally:
        children.stop(grace=0.0)
        signal.signal(signal.SIGTERM, previous)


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
