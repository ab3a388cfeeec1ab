"""The sweep's runs on a Dask distributed cluster: `fluidswarm sweep --cluster ADDRESS`
(a `dask scheduler` with `dask worker`s on any hosts), or `--cluster local` (a local
cluster of --jobs worker processes) (docs/sweeps.md, "Running on a Dask cluster").

One task per cell. The task runs on a worker exactly what the local executor runs
(orchestrator.lab.executors.start: `fluidswarm run ... --out CELL` with the worker's
own interpreter), and the record goes straight into the cell's directory: the sweep
directory must be on a file system every worker sees at the same path (checked when
connecting, like the workers' fluidswarm version). A task returns only the exit status;
the summary is built from the cell directories afterwards. So when a worker is lost,
Dask gives its tasks to another worker, which removes what the lost attempt left and
runs the cell again (the lost attempt's child died with its worker), and the cell
still counts once. A task whose attempt already finished (sweep_cell.json is there: its
result, not its run, was lost with a worker) answers from that file instead of running
again.

Dask's distributed is imported where it is used, not with this module: a worker has it
loaded anyway, and the sweep says at once that nothing listens at an address instead of
loading it first (seconds on a busy host).
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import importlib.util
import logging
import os
import shutil
import signal
import socket
import threading
import time
import uuid
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from fluidswarm.common.errors import ClusterError
from fluidswarm.common.version import fluidswarm_version
from fluidswarm.orchestrator.lab.executors import (
    INTERRUPT_GRACE_S,
    LOCAL_CLUSTER,
    POLL_S,
    Done,
    Job,
    SweepInterrupted,
    finish,
    start,
    stop,
)
from fluidswarm.orchestrator.lab.layout import CELL_JSON
from fluidswarm.orchestrator.lab.record import read_json
from fluidswarm.orchestrator.supervision import STOP_GRACE_S, handling

if TYPE_CHECKING:
    from distributed import Client, Future, LocalCluster

DEFAULT_PORT = 8786  # a Dask scheduler's
CONNECT_TIMEOUT_S = 4.0  # for a scheduler to answer (so the error comes within 10 s)
WORKERS_TIMEOUT_S = 10.0  # for a scheduler that answers to have a worker
STOP_TIMEOUT_S = INTERRUPT_GRACE_S + STOP_GRACE_S + 5.0  # a worker's runs, stopped
LOCAL_CONFIG = {
    # Where the scheduler queues the cells (more of them than twice the threads), a
    # worker gets one when a thread of its is free, not one more to hold behind its run.
    "distributed.scheduler.worker-saturation": 1.0,
    # The workers' sampling profiler (every 10 ms) would take about 2% of a core each
    # from the runs beside them, to profile threads that only wait for a child.
    "distributed.worker.profile.enabled": False,
}
"""Dask settings of a local cluster (a remote one runs with its own)."""
HOW_TO_START = (
    "start a scheduler with `dask scheduler` (it prints its address, tcp://HOST:8786) and "
    "on each host `dask worker ADDRESS --nworkers N --nthreads 1` (docs/sweeps.md)"
)


# ------------------------------------------------------------------ the workers' view


@dataclass(frozen=True)
class View:
    """What one process sees: its fluidswarm version and the SHA-1 of each file that
    must be shared (None: it cannot read it)."""

    version: str
    digests: tuple[str | None, ...]


def view(paths: Sequence[str]) -> View:
    """This process's View of `paths` (run on every worker by Client.run)."""

    def digest(path: str) -> str | None:
        try:
            return hashlib.sha1(Path(path).read_bytes()).hexdigest()
        except OSError:
            return None

    return View(fluidswarm_version(), tuple(digest(p) for p in paths))


def check_workers(address: str, ours: View, theirs: dict[str, View], paths: Sequence[str]) -> None:
    """ClusterError naming the first worker (by address) whose fluidswarm version is not
    ours (both versions named), or that does not read each of `paths` as we do."""
    for worker, v in sorted(theirs.items()):
        if v.version != ours.version:
            raise ClusterError(
                f"--cluster {address}: worker {worker} runs fluidswarm {v.version}, this "
                f"sweep fluidswarm {ours.version}: refused (every worker must run the "
                "sweep's version: install it there, or stop that worker)"
            )
    for worker, v in sorted(theirs.items()):
        for path, mine, its in zip(paths, ours.digests, v.digests, strict=True):
            if its != mine:
                seen = "cannot read" if its is None else "reads other content at"
                raise ClusterError(
                    f"--cluster {address}: worker {worker} {seen} {path}: the sweep "
                    "directory and the scenario must be on a file system every worker "
                    "shares, at the same path (docs/sweeps.md)"
                )


# --------------------------------------------------------------------- on a worker


@dataclass
class _Sweep:
    """On a worker: one sweep's runs in this process (a sweep is told apart by a token
    of its own; a stopped sweep's entry stays, so its later tasks do not start)."""

    stop: threading.Event = field(default_factory=threading.Event)
    running: int = 0


_SWEEPS: dict[str, _Sweep] = {}
_LOCK = threading.Lock()


def _sweep(token: str) -> _Sweep:
    with _LOCK:
        return _SWEEPS.setdefault(token, _Sweep())


def sweep_host_environ() -> dict[str, str | None]:
    """On the sweep host: its values (None: not set) of the variables a Dask nanny sets
    for the worker it starts (`distributed.nanny.pre-spawn-environ`: MALLOC_TRIM_THRESHOLD_
    and the BLAS thread counts). They tune a worker's own memory; a run that inherited
    MALLOC_TRIM_THRESHOLD_=65536 (glibc handing freed memory back at once) was 1.47 times
    slower (fig3 at latency 10, docs/sweeps.md), so each run gets the sweep host's.
    (And PYTHONHASHSEED, which a nanny fixes.) Call it before starting a local cluster:
    its nannies write their variables into this very process's environment."""
    import dask

    keys = dask.config.get("distributed.nanny.pre-spawn-environ", default={}) or {}
    return {k: os.environ.get(k) for k in [*keys, "PYTHONHASHSEED"]}


def child_environ(sweep_host: Mapping[str, str | None]) -> dict[str, str]:
    """On a worker: its environment with the sweep host's values of `sweep_host`'s
    variables (removed where the sweep host has none): what a run gets under --jobs."""
    env = dict(os.environ)
    for key, value in sweep_host.items():
        if value is None:
            env.pop(key, None)
        else:
            env[key] = value
    return env


def run_cell(job: Job, token: str, version: str, environ: Mapping[str, str | None]) -> int | None:
    """The task, on a worker: run the job's child (in child_environ(environ)) to its end
    and return its exit status (None: the sweep was stopped first). ClusterError if
    this worker's fluidswarm is not `version` (a worker that joined after the sweep's
    check)."""
    if (mine := fluidswarm_version()) != version:
        from distributed import get_worker

        raise ClusterError(
            f"worker {get_worker().address} runs fluidswarm {mine}, the sweep fluidswarm "
            f"{version}: refused"
        )
    marker = read_json(job.cell_dir / CELL_JSON)
    if isinstance(marker, dict) and "exit_status" in marker:
        return marker["exit_status"]  # an attempt finished; only its answer was lost
    sweep = _sweep(token)
    with _LOCK:
        if sweep.stop.is_set():
            return None
        shutil.rmtree(job.cell_dir, ignore_errors=True)  # what a lost attempt left
        child = start(job, child_environ(environ))
        sweep.running += 1
    try:
        while child.proc.poll() is None and not sweep.stop.wait(POLL_S):
            pass
        if child.proc.poll() is None:  # the sweep is stopping
            stop([child])
            return None
        return finish(child)
    except BaseException:
        if child.proc.poll() is None:  # the run never outlives its task
            stop([child])
        raise
    finally:
        with _LOCK:
            sweep.running -= 1


async def stop_sweep(token: str) -> int:
    """On a worker (Client.run): stop the sweep's runs here and wait (at most
    STOP_TIMEOUT_S) until they have ended; how many are left running."""
    sweep = _sweep(token)
    sweep.stop.set()
    deadline = time.monotonic() + STOP_TIMEOUT_S
    while sweep.running and time.monotonic() < deadline:
        await asyncio.sleep(POLL_S)
    return sweep.running


# ------------------------------------------------------------------ on the sweep host


@dataclass
class DaskCluster:
    """The executor: one task per job on the cluster `client` is connected to, `slots`
    worker threads in all, each worker checked to run fluidswarm `version`."""

    client: Client
    slots: int
    version: str
    environ: dict[str, str | None] = field(default_factory=dict)
    """sweep_host_environ(): what each run gets of the sweep host's environment."""

    def run(self, jobs: Sequence[Job], on_done: Done, stopped: Callable[[], bool]) -> None:
        """Submit every job, on_done as each ends (in the order they end). When
        stopped() turns true, cancel the tasks not started, stop the running ones on
        their workers and raise SweepInterrupted."""
        token = uuid.uuid4().hex
        futures: dict[Future, Job] = {
            self.client.submit(
                run_cell, job, token, self.version, self.environ, key=f"fluidswarm-{token}-{i}"
            ): job
            for i, job in enumerate(jobs)
        }
        try:
            while futures and not stopped():
                for f in [f for f in futures if f.done()]:
                    on_done(futures.pop(f), *_outcome(f))
                time.sleep(POLL_S)
        except BaseException:
            with contextlib.suppress(Exception):  # the cluster may be why we are here
                self._stop(token, list(futures))
            raise
        if futures:
            self._stop(token, list(futures))
            raise SweepInterrupted

    def _stop(self, token: str, futures: list[Future]) -> None:
        self.client.cancel(futures)
        self.client.run(stop_sweep, token)


def _outcome(f: Future) -> tuple[int | None, str]:
    """A finished task's (exit status, error) for on_done."""
    if f.status == "finished":
        rc = f.result()
        return (rc, "") if rc is not None else (None, "stopped on its worker")
    if f.status == "error":
        err = f.exception()
        return None, f"the cluster could not run it: {type(err).__name__}: {err}"
    return None, f"the cluster dropped it ({f.status})"


def connect(address: str) -> Client:
    """A client of the scheduler at `address` that has at least one worker, or a
    ClusterError saying how to start one: at once where nothing listens, within
    CONNECT_TIMEOUT_S where nothing answers, WORKERS_TIMEOUT_S where no worker joins."""
    try:
        _listens(address)  # before distributed loads (seconds on a busy host)
        from distributed import Client

        _answers(address)
        client = Client(address, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
    except ValueError as err:
        raise ClusterError(
            f"--cluster {address}: not a scheduler address ({err}); give the tcp://HOST:PORT "
            "that `dask scheduler` prints, or 'local'"
        ) from None
    except (OSError, TimeoutError) as err:
        raise ClusterError(
            f"--cluster {address}: no Dask scheduler answers there ({err}); {HOW_TO_START}"
        ) from None
    try:
        client.wait_for_workers(1, timeout=WORKERS_TIMEOUT_S)
    except TimeoutError:
        client.close()
        raise ClusterError(
            f"--cluster {address}: the scheduler answers but no worker joined it within "
            f"{WORKERS_TIMEOUT_S:g} s; {HOW_TO_START}"
        ) from None
    return client


def _listens(address: str) -> None:
    """OSError at once if nothing listens at a tcp:// (or tls://, or bare HOST:PORT)
    address, or within CONNECT_TIMEOUT_S if nothing answers; ValueError if its port is
    not a number. Other schemes are left to Dask."""
    scheme, _, location = address.rpartition("://")
    if scheme not in ("", "tcp", "tls"):
        return
    host, colon, port = location.rpartition(":")
    if not colon or host.endswith(":"):  # no port (or a bare IPv6 address): Dask's default
        host, port = location, str(DEFAULT_PORT)
    # Refused is an answer: no need to retry it until the timeout, as Dask does.
    socket.create_connection((host.strip("[]"), int(port)), timeout=CONNECT_TIMEOUT_S).close()


def _answers(address: str) -> None:
    """Returns once a Dask server answers at `address` (its handshake), OSError if
    none does within CONNECT_TIMEOUT_S."""
    from distributed.comm import connect as comm_connect

    # Before Client: a Client that fails to connect lingers for twice its timeout when
    # the interpreter exits, and prints a traceback.
    async def handshake() -> None:
        comm = await comm_connect(address, timeout=CONNECT_TIMEOUT_S)
        await comm.close()

    try:
        asyncio.run(handshake())
    except (OSError, TimeoutError, ValueError):
        raise
    except Exception as err:  # what answered does not speak Dask's protocol
        raise OSError(f"what answers there is not a Dask scheduler ({type(err).__name__})") from err


def start_local(workers: int) -> LocalCluster:
    """A cluster on this host: `workers` worker processes of one thread each, on
    loopback, no dashboard."""
    import dask
    from distributed import LocalCluster

    # Its processes start with Ctrl-C ignored (inherited): a terminal's Ctrl-C reaches
    # the sweep, which stops the runs itself, and not the workers running them. (While
    # they start, the sweep ignores it too; a few seconds.)
    with handling((signal.SIGINT,), signal.SIG_IGN), dask.config.set(LOCAL_CONFIG):
        return LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
            silence_logs=logging.ERROR,
            memory_limit=0,  # a worker holds nothing; its runs are processes of their own
        )


@contextlib.contextmanager
def opened(cluster: str, jobs: int, shared: Sequence[Path]) -> Iterator[DaskCluster]:
    """The executor on `cluster` (an address, or LOCAL_CLUSTER: `jobs` local workers), its
    workers checked (check_workers) against the files in `shared`; closed after (a
    local cluster stopped)."""
    if importlib.util.find_spec("distributed") is None:
        raise ClusterError(
            f"--cluster {cluster}: Dask's distributed is not installed here: "
            "pip install 'fluidswarm[cluster]'"
        )
    from distributed import Client

    environ = sweep_host_environ()  # before a local cluster's nannies change ours
    with contextlib.ExitStack() as stack:
        if cluster == LOCAL_CLUSTER:
            local = stack.enter_context(start_local(jobs))
            client = stack.enter_context(Client(local, set_as_default=False))
        else:
            client = stack.enter_context(connect(cluster))
        paths = [str(p) for p in shared]
        check_workers(cluster, view(paths), client.run(view, paths), paths)
        slots = sum(client.nthreads().values())
        yield DaskCluster(client, slots, fluidswarm_version(), environ)
