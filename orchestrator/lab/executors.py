"""Where a sweep's runs run: the executor interface and its default, local processes
(docs/sweeps.md). orchestrator.lab.cluster is the other variant, a Dask cluster.

An executor is given jobs (a cell's directory and the `fluidswarm` arguments that write
its record there) and runs them; it knows nothing of grids or reports. Both variants
start the child the same way (`start`): its output in the cell's run_output.txt, in a
session of its own, and killed if whoever started it dies; and both mark the end the
same way (`finish`: sweep_cell.json, with the exit status). Whether a cell is complete
is decided afterwards from its directory alone (layout.cell_done), never from what an
executor says, so a run done twice is still one cell and one row.
"""

from __future__ import annotations

import signal
import subprocess
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, Protocol

from fluidswarm.orchestrator.lab.layout import CELL_OUTPUT, note, write_marker
from fluidswarm.orchestrator.supervision import (
    STOP_GRACE_S,
    die_with_parent,
    escalate,
    fluidswarm_command,
)

POLL_S = 0.05  # how often running children are polled
INTERRUPT_GRACE_S = 15.0  # after SIGINT: a processes-engine run stops its robots (<= 10 s)
STOP_STEPS = ((signal.SIGINT, INTERRUPT_GRACE_S), (signal.SIGTERM, STOP_GRACE_S))
"""How a running child is stopped: SIGINT (so it marks its record interrupted), then
SIGTERM, then SIGKILL, each after its grace period in s."""
LOCAL_CLUSTER = "local"  # --cluster local: a Dask cluster of --jobs workers on this host


class SweepInterrupted(Exception):
    """Ctrl-C or SIGTERM reached the sweep while runs were left."""


@dataclass(frozen=True)
class Job:
    """One cell's run: `fluidswarm ARGS...` writes the cell's record into cell_dir.
    Both are as the host that runs it sees them: with a cluster, absolute paths on a
    file system every worker shares."""

    cell_dir: Path
    args: tuple[str, ...]

    @property
    def name(self) -> str:
        return self.cell_dir.name


Done = Callable[[Job, int | None, str], None]
"""on_done(job, exit status, error): after each job. The exit status is None and the
error says why when the executor could not run the job to its end (a cluster's task
that failed); the error is "" otherwise."""


class Executor(Protocol):
    """Runs a sweep's jobs. `slots` is how many run at once (for the sweep's message)."""

    slots: int

    def run(self, jobs: Sequence[Job], on_done: Done, stopped: Callable[[], bool]) -> None:
        """Run every job, on_done after each. When stopped() turns true, stop the
        running children (STOP_STEPS) and raise SweepInterrupted."""
        ...


# ------------------------------------------------------------------------- one child


@dataclass
class Child:
    """A job's running `fluidswarm` child, with its open output file."""

    job: Job
    proc: subprocess.Popen
    output: BinaryIO
    t0: float  # time.monotonic() at the start, s


def start(job: Job, env: Mapping[str, str] | None = None) -> Child:
    """Start the job's child (its directory created) with this host's interpreter, in
    `env` (default: this process's environment)."""
    job.cell_dir.mkdir(parents=True, exist_ok=True)
    output = open(job.cell_dir / CELL_OUTPUT, "wb")
    try:
        # Own session: a terminal's Ctrl-C reaches the sweep only, which then stops
        # each child itself (SIGINT, so the child marks its record interrupted).
        proc = subprocess.Popen(
            fluidswarm_command(*job.args),
            stdin=subprocess.DEVNULL,
            stdout=output,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            preexec_fn=_child_setup,
            env=env,
        )
    except BaseException:
        output.close()
        raise
    return Child(job, proc, output, time.monotonic())


def _child_setup() -> None:
    """In the child, before exec: it dies with whoever started it (a cluster worker that
    is killed takes its run with it, so the attempt that replaces it is alone in the
    cell's directory), and takes SIGINT as Ctrl-C even where that starter ignores it (a
    local cluster's workers do: orchestrator.lab.cluster.start_local)."""
    die_with_parent()
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def finish(child: Child) -> int:
    """The child has exited: sweep_cell.json says so, with its exit status (returned)."""
    child.output.close()
    rc = child.proc.returncode
    write_marker(child.job.cell_dir, rc, time.monotonic() - child.t0)
    return rc


def stop(children: Sequence[Child]) -> None:
    """Stop children (STOP_STEPS); note in each one's output how it ended. No
    sweep_cell.json: a stopped cell did not finish."""
    escalate([c.proc for c in children], STOP_STEPS)
    for c in children:
        c.output.write(note(f"stopped (exit status {c.proc.returncode})"))
        c.output.close()


# ------------------------------------------------------------------ local processes


@dataclass
class LocalProcesses:
    """The default executor: `slots` children of this process at a time (--jobs)."""

    slots: int

    def run(self, jobs: Sequence[Job], on_done: Done, stopped: Callable[[], bool]) -> None:
        """Run `jobs` at most `slots` at a time. The children are stopped on any
        exception too. A second Ctrl-C while they stop is only noted: stopping is
        bounded by the grace periods anyway."""
        pending = deque(jobs)
        running: list[Child] = []
        try:
            while (pending or running) and not stopped():
                while pending and len(running) < self.slots and not stopped():
                    running.append(start(pending.popleft()))
                for c in [c for c in running if c.proc.poll() is not None]:
                    running.remove(c)
                    on_done(c.job, finish(c), "")
                time.sleep(POLL_S)
            left = bool(pending or running)
        finally:
            stop(running)
        if left:
            raise SweepInterrupted
