"""`fluidswarm sweep --cluster`: the runs on a Dask cluster (docs/sweeps.md, "Running on a
Dask cluster"): summary.csv byte-equal to `--jobs 2` with a worker killed mid-sweep,
Ctrl-C, resume across executors, a local cluster, an address that does not answer, a
worker of another version.

The cluster is a `dask scheduler` and two `dask worker`s started here, on loopback only,
with no dashboard, always stopped at the end. The runs are test_sweep.py's tiny ones
(9 robots, 2 s), three seeds: on this busy 2-core host every run is mostly start-up, so
each test runs as few as shows its point."""

from __future__ import annotations

import contextlib
import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from loopback import free_port
from procscan import live_children, processes_with
from test_sweep import WAIT_S, fluidswarm, mtimes, sweep_args

from fluidswarm.orchestrator import cli
from fluidswarm.orchestrator.lab import layout
from fluidswarm.orchestrator.lab.executors import Job
from fluidswarm.orchestrator.supervision import escalate

SCHEDULER = [sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1"]
SCHEDULER += ["--no-dashboard"]
WORKER = [sys.executable, "-m", "distributed.cli.dask_worker", "--host", "127.0.0.1"]
WORKER += ["--nthreads", "1", "--nworkers", "1", "--no-nanny", "--no-dashboard"]
WORKER += ["--death-timeout", "60"]  # a worker a dead test left behind ends by itself
FLUIDSWARM = [sys.executable, "-m", "fluidswarm.orchestrator.cli"]
SEEDS = ["--seeds", "3"]
CELLS = ["seed=1", "seed=2", "seed=3"]


@dataclass
class Cluster:
    """A scheduler on loopback and its workers (--no-nanny: a worker is one process)."""

    address: str
    workers: list[subprocess.Popen]


@contextlib.contextmanager
def dask_cluster(tmp: Path, workers: int, env: dict[str, str] | None = None) -> Iterator[Cluster]:
    """`dask scheduler` and `workers` x `dask worker --nthreads 1` on 127.0.0.1, each
    worker up and registered before this yields; all killed after."""
    from distributed import Client

    procs: list[subprocess.Popen] = []
    tmp.mkdir(parents=True, exist_ok=True)

    def spawn(name: str, argv: list[str], **kw: object) -> subprocess.Popen:
        log = open(tmp / f"{name}.log", "wb")
        procs.append(
            subprocess.Popen(
                argv, stdout=log, stderr=subprocess.STDOUT, cwd=tmp, start_new_session=True, **kw
            )
        )
        log.close()
        return procs[-1]

    try:
        port = free_port()
        address = f"tcp://127.0.0.1:{port}"
        spawn("scheduler", [*SCHEDULER, "--port", str(port)])
        started = [spawn(f"worker{i}", [*WORKER, address], env=env) for i in range(workers)]
        with Client(address, timeout=WAIT_S, set_as_default=False) as client:
            client.wait_for_workers(workers, timeout=WAIT_S)
        yield Cluster(address, started)
    finally:
        escalate(procs, [])  # SIGKILL: nothing of theirs to clean up (a run dies with them)


@pytest.fixture
def cluster(tmp_path: Path) -> Iterator[Cluster]:
    with dask_cluster(tmp_path / "dask", workers=2) as c:
        yield c


@pytest.fixture(scope="module")
def local_grid(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The sweep with `--jobs 2`: what every cluster sweep must equal."""
    out = tmp_path_factory.mktemp("local") / "grid"
    done = fluidswarm(*sweep_args(out, *SEEDS, "--jobs", "2"))
    assert done.returncode == 0, done.stderr
    return out


def summary_seeds(out: Path) -> list[str]:
    with open(out / "summary.csv", newline="") as f:
        return [f"seed={r['seed']}" for r in csv.DictReader(f)]


def run_children(workers: list[subprocess.Popen], out: Path) -> dict[int, str]:
    """{worker pid: the cell its `fluidswarm run` child is running} for each worker
    that is running a cell of `out` that has not finished."""
    found = {}
    for w in workers:
        for pid in live_children(w.pid):
            with contextlib.suppress(OSError):
                argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
                if b"--out" in argv:
                    cell = Path(argv[argv.index(b"--out") + 1].decode())
                    if cell.parent == out and not (cell / layout.CELL_JSON).exists():
                        found[w.pid] = cell.name
    return found


# ------------------------------------------------------------------- on the cluster


@pytest.mark.processes
def test_a_worker_killed_mid_sweep_and_the_summary_equals_a_local_one(
    local_grid: Path, cluster: Cluster, tmp_path: Path
) -> None:
    out = tmp_path / "cluster"
    proc = subprocess.Popen(
        [*FLUIDSWARM, *sweep_args(out, *SEEDS, "--cluster", cluster.address)],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        # After the first cell has finished, kill a worker while its run is under way.
        killed: tuple[int, str] | None = None
        deadline = time.monotonic() + WAIT_S
        while killed is None and proc.poll() is None and time.monotonic() < deadline:
            if any((out / n / layout.CELL_JSON).exists() for n in CELLS):
                if running := run_children(cluster.workers, out):
                    killed = next(iter(running.items()))
                    os.kill(killed[0], signal.SIGKILL)
            time.sleep(0.02)
        _, stderr = proc.communicate(timeout=WAIT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert killed is not None, "no worker was caught running a cell"
    assert proc.returncode == 0, stderr
    assert "3 runs, 0 already complete, 3 to run, 2 at once on the Dask cluster" in stderr
    assert next(w for w in cluster.workers if w.pid == killed[0]).wait(10) == -signal.SIGKILL
    # The lost run was done again (by the other worker), complete, and counted once.
    assert layout.read_cell(out / killed[1]).complete
    assert summary_seeds(out) == CELLS
    assert (out / "summary.csv").read_bytes() == (local_grid / "summary.csv").read_bytes()
    assert processes_with(str(out)) == []


@pytest.mark.processes
def test_ctrl_c_stops_the_runs_on_their_workers(cluster: Cluster, tmp_path: Path) -> None:
    out = tmp_path / "stop"
    long = out / "seed=1"  # 15 s simulated: a few s of wall time, long enough to be caught
    argv = sweep_args(out, "--cluster", cluster.address, duration="15")
    proc = subprocess.Popen(
        [*FLUIDSWARM, *argv],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # the signal goes to the sweep only
    )
    try:
        deadline = time.monotonic() + WAIT_S
        while (
            not (long / "status.json").exists()
            and proc.poll() is None
            and time.monotonic() < deadline
        ):
            time.sleep(0.02)
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=WAIT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, stderr
    assert "interrupted;" in stderr
    assert processes_with(str(out)) == []  # the run on its worker was stopped ...
    assert json.loads((long / "status.json").read_text())["state"] == "interrupted"  # by SIGINT
    assert "fluidswarm sweep: stopped (exit status 130)" in (long / layout.CELL_OUTPUT).read_text()
    assert not (long / layout.CELL_JSON).exists()  # not finished: the next sweep redoes it
    assert all(w.poll() is None for w in cluster.workers)  # and the workers serve on


# ----------------------------------------------------- a local cluster, and resuming


@pytest.mark.processes
def test_resume_across_executors_and_a_local_cluster(local_grid: Path, tmp_path: Path) -> None:
    # Begun with --jobs, finished on a (local) cluster ...
    out = tmp_path / "resume"
    shutil.copytree(local_grid, out)
    shutil.rmtree(out / CELLS[1])
    kept = [CELLS[0], CELLS[2]]
    before = mtimes(out, kept)
    done = fluidswarm(*sweep_args(out, *SEEDS, "--cluster", "local", "--jobs", "2"))
    assert done.returncode == 0, done.stderr
    assert "3 runs, 2 already complete, 1 to run, 1 at once on a local Dask cluster" in done.stderr
    assert mtimes(out, kept) == before  # untouched
    assert (out / "summary.csv").read_bytes() == (local_grid / "summary.csv").read_bytes()
    assert json.loads((out / "sweep.json").read_text())["cluster"] == "local"
    assert processes_with(str(out)) == []  # no run outlives its sweep
    # ... and the other way round: the cluster's cell is as complete to --jobs.
    done = fluidswarm(*sweep_args(out, *SEEDS, "--jobs", "2"))
    assert done.returncode == 0, done.stderr
    assert "3 runs, 3 already complete, 0 to run" in done.stderr
    assert (out / "summary.csv").read_bytes() == (local_grid / "summary.csv").read_bytes()


# ---------------------------------------------------------------------------- refused


@pytest.mark.processes
def test_an_address_that_does_not_answer_is_an_error_within_10_s(tmp_path: Path) -> None:
    address = f"tcp://127.0.0.1:{free_port()}"  # nothing listens there
    t0 = time.monotonic()
    done = fluidswarm(*sweep_args(tmp_path / "none", "--cluster", address))
    assert time.monotonic() - t0 < 10.0
    assert done.returncode == 2
    assert f"--cluster {address}: no Dask scheduler answers there" in done.stderr
    assert "`dask scheduler`" in done.stderr and "`dask worker ADDRESS" in done.stderr
    assert not any(p.is_dir() for p in (tmp_path / "none").glob("*"))  # no cell touched


@pytest.mark.processes
def test_a_worker_of_another_version_is_refused(tmp_path: Path) -> None:
    # A worker whose installed fluidswarm says 9.9.9: package metadata found first on
    # its path, as another installation's would be.
    fake = tmp_path / "other" / "fluidswarm-9.9.9.dist-info"
    fake.mkdir(parents=True)
    (fake / "METADATA").write_text("Metadata-Version: 2.1\nName: fluidswarm\nVersion: 9.9.9\n")
    path = os.pathsep.join(p for p in (str(fake.parent), os.environ.get("PYTHONPATH")) if p)
    ours = fluidswarm("--version").stdout.split()[-1]
    assert ours != "9.9.9"
    with dask_cluster(tmp_path / "dask", 1, env={**os.environ, "PYTHONPATH": path}) as c:
        done = fluidswarm(*sweep_args(tmp_path / "sw", "--cluster", c.address))
    assert done.returncode == 2
    assert f"runs fluidswarm 9.9.9, this sweep fluidswarm {ours}: refused" in done.stderr, (
        done.stderr
    )
    assert not any(p.is_dir() for p in (tmp_path / "sw").glob("*"))  # no cell ran


def test_jobs_with_a_cluster_address_is_refused(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    monkeypatch.setattr(sys, "argv", ["fluidswarm"])  # as a console script would have it
    argv = sweep_args(tmp_path / "sw", "--cluster", "tcp://127.0.0.1:1", "--jobs", "2")
    assert cli.main(argv) == 2
    assert "--jobs with --cluster tcp://127.0.0.1:1" in capsys.readouterr().err
    assert not (tmp_path / "sw").exists()


@pytest.mark.processes
def test_sweep_help_loads_no_dask() -> None:
    code = (
        "import sys\n"
        "from fluidswarm.orchestrator import cli\n"
        "try:\n"
        "    cli.main(['sweep', '--help'])\n"
        "except SystemExit:\n"
        "    pass\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('dask', 'distributed')))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "--cluster ADDRESS" in done.stdout
    assert done.stdout.strip().splitlines()[-1] == "[]"


NANNY_PROBE = """
import json, os
from fluidswarm.orchestrator.lab import cluster
from fluidswarm.orchestrator.lab.executors import LOCAL_CLUSTER


def trim(sweep_host):
    child = cluster.child_environ(sweep_host).get("MALLOC_TRIM_THRESHOLD_")
    return os.environ.get("MALLOC_TRIM_THRESHOLD_"), child


with cluster.opened(LOCAL_CLUSTER, 1, []) as executor:
    ours = os.environ.get("MALLOC_TRIM_THRESHOLD_")
    ((worker, child),) = executor.client.run(trim, executor.environ).values()
    print(json.dumps([ours, executor.environ, worker, child]))
"""
"""A sweep's side of a local cluster (in a process of its own: a local cluster leaves
multiprocessing's resource tracker running in the process that started it): the
sweep's own MALLOC_TRIM_THRESHOLD_ once the nannies ran, what the runs are to get, the
worker's and a run's."""


@pytest.mark.processes
def test_a_nanny_s_environment_does_not_reach_the_runs() -> None:
    """A Dask nanny starts its worker with MALLOC_TRIM_THRESHOLD_=65536 (and BLAS thread
    counts), and a local cluster's nannies write them into the sweep's own environment
    too; a run inheriting the threshold was 1.47 times slower. The runs get what the
    sweep host had before."""
    from fluidswarm.orchestrator.lab import cluster

    env = {k: v for k, v in os.environ.items() if k != "MALLOC_TRIM_THRESHOLD_"}
    done = subprocess.run(
        [sys.executable, "-c", NANNY_PROBE], capture_output=True, text=True, env=env, timeout=120
    )
    assert done.returncode == 0, done.stderr
    ours, environ, worker, child = json.loads(done.stdout.splitlines()[-1])
    assert ours == "65536"  # the nannies' doing, in the sweep's process
    assert environ["MALLOC_TRIM_THRESHOLD_"] is None  # what it had before
    assert "OMP_NUM_THREADS" in environ
    assert worker == "65536"  # the nanny's, in the worker
    assert child is None  # not in its runs
    assert (
        cluster.child_environ({"MALLOC_TRIM_THRESHOLD_": "131072"})["MALLOC_TRIM_THRESHOLD_"]
        == "131072"
    )  # one the sweep host sets is kept


# ------------------------------------------------------------------ the rules, alone


def test_a_finished_attempt_answers_from_its_marker(tmp_path: Path) -> None:
    from fluidswarm.orchestrator.lab import cluster

    cell = tmp_path / "cell"
    cell.mkdir()
    layout.write_marker(cell, 0, 1.0)
    (cell / "metrics.json").write_text("{}")
    job = Job(cell, ("run", "no-such-scenario.toml"))  # would fail if it ran
    assert cluster.run_cell(job, "token", cluster.fluidswarm_version(), {}) == 0
    assert (cell / "metrics.json").read_text() == "{}"  # nothing removed, nothing run


def test_workers_are_checked_for_version_and_shared_files() -> None:
    from fluidswarm.orchestrator.lab.cluster import View, check_workers

    paths = ["/shared/sw/sweep.json", "/shared/scn.toml"]
    ours = View("0.1.0", ("a", "b"))
    check_workers("tcp://h:8786", ours, {"tcp://w1:1": ours, "tcp://w2:2": ours}, paths)
    with pytest.raises(ValueError, match=r"worker tcp://w2:2 runs fluidswarm 0\.2\.0, this sweep "):
        check_workers(
            "tcp://h:8786",
            ours,
            {"tcp://w1:1": ours, "tcp://w2:2": View("0.2.0", ("a", "b"))},
            paths,
        )
    with pytest.raises(ValueError, match=r"worker tcp://w1:1 cannot read /shared/scn\.toml"):
        check_workers("tcp://h:8786", ours, {"tcp://w1:1": View("0.1.0", ("a", None))}, paths)
    with pytest.raises(ValueError, match=r"reads other content at /shared/sw/sweep\.json"):
        check_workers("tcp://h:8786", ours, {"tcp://w1:1": View("0.1.0", ("x", "b"))}, paths)
