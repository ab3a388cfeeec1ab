"""Child processes and signals: how a run, a sweep and a deployment start their
children, stop them (wait, then signal, then SIGKILL), turn SIGTERM into the same
clean stop as Ctrl-C, or take Ctrl-C and SIGTERM as a request (or not at all) while
they stop. Nothing here knows what the children do."""

from __future__ import annotations

import contextlib
import ctypes
import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from fluidswarm.common import zenohconf
from fluidswarm.common.errors import EmulationError

__all__ = ["EmulationError"]

STOP_GRACE_S = 5.0
"""How long children get to exit after the stop message or SIGTERM before SIGKILL."""
ZYGOTE_TIMEOUT_S = 60.0
"""How long a fork request may take to be answered (the zygote imports first)."""


class Forked:
    """A robot process the zygote forked (agent/zygote.py): what `Children` and
    `escalate` use of a subprocess.Popen. It is not our child: the zygote reaps it and
    tells its exit status."""

    def __init__(self, pid: int, exited: threading.Condition) -> None:
        self.pid = pid
        self.returncode: int | None = None
        self._exited = exited

    def poll(self) -> int | None:
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        with self._exited:
            if not self._exited.wait_for(lambda: self.returncode is not None, timeout):
                raise subprocess.TimeoutExpired(f"robot {self.pid}", timeout or 0.0)
        assert self.returncode is not None
        return self.returncode

    def send_signal(self, sig: int) -> None:
        # Only while the zygote has not said it ended: its pid cannot have been reused.
        if self.returncode is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.pid, sig)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


class Zygote:
    """The template process robot processes are forked from (agent/zygote.py): one
    interpreter start and one set of imports for the whole swarm."""

    def __init__(self, log: Any, argv: list[str]) -> None:
        # The robots' arguments on its command line too: its robots show them in /proc.
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "fluidswarm.agent.zygote", *argv],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=log,
            text=True,
            start_new_session=True,
            preexec_fn=die_with_parent,
            env=_child_env(),
        )
        self.robots: dict[int, Forked] = {}
        self._exited = threading.Condition()
        self._forked: queue.Queue[Forked | None] = queue.Queue()
        self._reader = threading.Thread(target=self._read, name="zygote", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            word, *rest = line.split()
            if word == "pid":
                # Known before any later line is read: its "exit" may follow at once.
                robot = Forked(int(rest[0]), self._exited)
                with self._exited:
                    self.robots[robot.pid] = robot
                self._forked.put(robot)
            elif word == "exit":
                with self._exited:
                    robot = self.robots.get(int(rest[0]))
                    if robot is not None:
                        robot.returncode = int(rest[1])
                    self._exited.notify_all()
        # The zygote is gone: so are its robots (they die with it).
        with self._exited:
            for robot in self.robots.values():
                if robot.returncode is None:
                    robot.returncode = -signal.SIGKILL
            self._exited.notify_all()
        self._forked.put(None)

    def spawn(self, log: Path, argv: list[str]) -> Forked:
        """Fork one robot process running `fluidswarm agent ARGV...` into `log`."""
        assert self.proc.stdin is not None
        self.proc.stdin.write(f"spawn {log} {json.dumps(argv)}\n")
        self.proc.stdin.flush()
        robot = self._forked.get(timeout=ZYGOTE_TIMEOUT_S)
        if robot is None:
            raise EmulationError(f"the robots' zygote exited (code {self.proc.poll()})")
        return robot

    def close(self) -> None:
        """No more robots: it exits once every robot it forked has ended."""
        if self.proc.stdin is not None and not self.proc.stdin.closed:
            with contextlib.suppress(OSError):
                self.proc.stdin.close()


class Children:
    """The child processes of a run; `stop` ends each: wait, SIGTERM, then SIGKILL.

    Robot processes (`agent`) are forked by one zygote (agent/zygote.py): starting
    hundreds of interpreters on two cores would take minutes."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.procs: dict[str, subprocess.Popen | Forked] = {}
        self.argv: dict[str, list[str]] = {}
        self.tolerated: set[str] = set()  # may exit during the run (robots once admitted)
        self._services: list[str] = []
        self._logs: list[Any] = []
        self._zygote: Zygote | None = None

    def start(self, name: str, argv: list[str], *, stops_itself: bool = True) -> None:
        """Start `fluidswarm ARGV...` (again, if `name` ran before: its log goes on); one
        that does not stop by itself at the end of a run (a service) is sent SIGTERM as
        soon as `stop` is called."""
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.argv[name] = argv
        if argv[0] == "agent":
            if self._zygote is None:
                zlog = open(self.log_dir / "zygote.log", "ab")
                self._logs.append(zlog)
                self._zygote = Zygote(zlog, argv[1:])
            self.procs[name] = self._zygote.spawn(self.log_dir / f"{name}.log", argv[1:])
            return
        log = open(self.log_dir / f"{name}.log", "ab")
        self._logs.append(log)
        # Own session: a terminal's Ctrl-C reaches the orchestrator only, which stops
        # the children in order.
        self.procs[name] = subprocess.Popen(
            fluidswarm_command(*argv),
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            preexec_fn=die_with_parent,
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
        if self._zygote is not None and self._zygote.proc.poll() is not None:
            dead["zygote"] = self._zygote.proc.returncode
        if dead:
            first = sorted(dead)[0]
            raise EmulationError(
                f"{len(dead)} child process(es) exited during the run, e.g. {first} with "
                f"code {dead[first]} (see {self.log_dir / (first + '.log')})"
            )

    def stop(self, grace: float = STOP_GRACE_S) -> None:
        """Give every child `grace` s to exit (services get SIGTERM at once), then
        SIGTERM, then SIGKILL after STOP_GRACE_S; the robots' zygote last (its robots
        would die with it)."""
        for name in self._services:
            self._terminate(self.procs[name])
        escalate(list(self.procs.values()), [(None, grace), (signal.SIGTERM, STOP_GRACE_S)])
        if self._zygote is not None:
            self._zygote.close()
            escalate([self._zygote.proc], [(None, STOP_GRACE_S), (signal.SIGTERM, STOP_GRACE_S)])
        for log in self._logs:
            log.close()

    @staticmethod
    def _terminate(p: subprocess.Popen | Forked) -> None:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)


def fluidswarm_command(*argv: str) -> list[str]:
    """The command line of `fluidswarm ARGV...` run by this interpreter (so a child runs
    the same installation as its parent, whatever is on PATH)."""
    return [sys.executable, "-m", "fluidswarm.orchestrator.cli", *argv]


def _child_env() -> dict[str, str]:
    """This process's environment without its zenoh credentials: a child never acts
    with the orchestrator's role (docs/security.md)."""
    secret = (zenohconf.USER_ENV, zenohconf.PASSWORD_ENV, zenohconf.CREDENTIALS_FILE_ENV)
    return {k: v for k, v in os.environ.items() if k not in secret}


def die_with_parent() -> None:
    """In the child, before exec: Linux sends it SIGKILL when the thread that started it
    dies (PR_SET_PDEATHSIG; with its process, so even a SIGKILLed orchestrator or sweep
    worker leaves no child behind)."""
    with contextlib.suppress(OSError, AttributeError):
        _LIBC.prctl(PR_SET_PDEATHSIG, signal.SIGKILL)


PR_SET_PDEATHSIG = 1
# Loaded here, not in the child: a forked child of a process with threads (a Dask
# worker) must not take the dynamic loader's lock that another thread may have held.
try:
    _LIBC = ctypes.CDLL(None, use_errno=True)
except (OSError, TypeError):  # no C library to load: children do not die with us
    _LIBC = None


def escalate(
    procs: Sequence[subprocess.Popen | Forked], steps: Sequence[tuple[int | None, float]]
) -> None:
    """Stop processes: for each (signal, grace) step send the signal (None: none) to every
    one still running and wait up to `grace` s for all of them; then SIGKILL whatever is
    left, and reap every one."""
    for sig, grace in steps:
        if sig is not None:
            for p in procs:
                if p.poll() is None:
                    p.send_signal(sig)
        deadline = time.monotonic() + grace
        for p in procs:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(timeout=max(0.0, deadline - time.monotonic()))
    for p in procs:
        if p.poll() is None:
            p.kill()
        p.wait()


def raise_interrupt(_signum: int, _frame: Any) -> None:
    """A signal handler that stops like Ctrl-C does."""
    raise KeyboardInterrupt


Handler = Callable[[int, Any], Any] | int


@contextlib.contextmanager
def handling(signals: Sequence[int], handler: Handler) -> Iterator[None]:
    """Inside the block `handler` handles each of `signals`; the previous handlers are
    put back after it, however it ends."""
    previous = {s: signal.signal(s, handler) for s in signals}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def sigterm_interrupts() -> contextlib.AbstractContextManager[None]:
    """Inside the block SIGTERM raises KeyboardInterrupt, like Ctrl-C."""
    return handling((signal.SIGTERM,), raise_interrupt)


def ignoring_signals() -> contextlib.AbstractContextManager[None]:
    """Inside the block Ctrl-C and SIGTERM are ignored: for a cleanup that must finish
    (a second Ctrl-C during it would leave children or containers behind)."""
    return handling((signal.SIGINT, signal.SIGTERM), signal.SIG_IGN)


@contextlib.contextmanager
def stop_requests() -> Iterator[Callable[[], bool]]:
    """While inside, Ctrl-C (SIGINT) and SIGTERM only set a flag, which the yielded
    function reads. No exception is raised at an arbitrary point, so a child is never
    started without being tracked, and a second Ctrl-C cannot cut the cleanup short."""
    got: list[int] = []

    def note(signum: int, _frame: Any) -> None:
        got.append(signum)

    with handling((signal.SIGINT, signal.SIGTERM), note):
        yield lambda: bool(got)
