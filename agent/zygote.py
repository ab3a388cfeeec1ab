"""Robot processes forked from one template: `python -m fluidswarm.agent.zygote`.

Starting a Python interpreter and importing zenoh, msgpack and the robot's code costs a
robot process ~0.2 s of CPU, which for a swarm of hundreds started at once on a 2-core
machine is most of its start-up (docs/benchmarks.md). The zygote pays it once: it imports
everything a robot needs, opens no zenoh session (zenoh starts its threads only with a
session, and a process with threads must not fork), and then forks one robot process
per request. Each robot is still a process of its own: its own session (hence its own
autogroup for the scheduler), log, zenoh session, secret and state; it shares with its
siblings only the pages of the imported code until it writes them (copy on write).

Its command line gives the arguments of its robots (`python -m fluidswarm.agent.zygote
--connect ENDPOINT --run RUN`), which a forked robot shows in /proc; its protocol on stdin
and stdout, one line each (orchestrator/supervision.py speaks it):
    in:  spawn <log path> <JSON list: the `fluidswarm agent` arguments>
    out: pid <pid>                     the robot forked for the last spawn
    out: exit <pid> <status>           a robot ended (status as subprocess gives it)
At the end of its stdin it forks no more and exits once every robot it forked has ended;
a robot dies with the zygote (PR_SET_PDEATHSIG), and the zygote with the orchestrator.
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import os
import select
import signal
import sys
import traceback

from fluidswarm.agent import process  # everything a robot runs, imported before any fork

PR_SET_PDEATHSIG = 1
REAP_S = 0.1
"""How often the zygote looks for robots that ended while no request comes."""


def _child(log: str, argv: list[str], zygote: int) -> None:
    """In a forked robot: its own session, its log as stdout and stderr, death with the
    zygote, then the robot program; never returns."""
    code = 1
    try:
        os.setsid()
        fd = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        os.dup2(fd, 1)
        os.dup2(fd, 2)
        os.close(fd)
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        os.close(null)
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
        if os.getppid() != zygote:
            os._exit(1)  # the zygote died before the line above: so does its robot
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGCHLD):
            signal.signal(sig, signal.SIG_DFL)
        parser = process.parser()
        code = int(process.main(parser.parse_args(argv)) or 0)
    except SystemExit as done:
        code = done.code if isinstance(done.code, int) else 1
    except BaseException:
        traceback.print_exc()
    finally:
        with contextlib.suppress(Exception):
            sys.stdout.flush()
            sys.stderr.flush()
        os._exit(code)


def _status(raw: int) -> int:
    """A wait status as subprocess.Popen.returncode gives it (-N: killed by signal N)."""
    return -os.WTERMSIG(raw) if os.WIFSIGNALED(raw) else os.WEXITSTATUS(raw)


def serve() -> int:
    me = os.getpid()
    robots: set[int] = set()
    open_input = True

    def say(text: str) -> None:
        sys.stdout.write(text + "\n")
        sys.stdout.flush()

    def reap() -> None:
        while robots:
            try:
                pid, raw = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:
                return
            if pid == 0:
                return
            robots.discard(pid)
            say(f"exit {pid} {_status(raw)}")

    while open_input or robots:
        ready = select.select([sys.stdin], [], [], REAP_S)[0] if open_input else []
        if not open_input:
            select.select([], [], [], REAP_S)
        if ready:
            line = sys.stdin.readline()
            if not line:
                open_input = False
            elif line.startswith("spawn "):
                _, log, args = line.rstrip("\n").split(" ", 2)
                sys.stdout.flush()  # nothing buffered may be written twice
                pid = os.fork()
                if pid == 0:
                    _child(log, json.loads(args), me)
                robots.add(pid)
                say(f"pid {pid}")
        reap()
    return 0


if __name__ == "__main__":
    sys.exit(serve())
