"""Where a robot tick goes: a lock-step emulation measured per part, per process, per wake-up.

    python benchmarks/robot_tick_bench.py [--robots 81] [--ticks 400] [--naive PATH/run.sh]
                                          [--out result.json]

Runs, one after the other on the same machine:
- "real": `fluidswarm run --engine processes` (fig3 up to 81 robots, fig4's star above,
  as benchmarks/scale_bench.py) with FLUIDSWARM_PROFILE set, so that every robot
  reports the CPU of its Python thread per part of its lock-step loop at stop
  (agent/profile.py);
- "floor", "floor+field": benchmarks/floor_robot.py, robots that send and receive the
  same zenoh messages and do nothing else, replaying the real run's positions, without
  and with one field query per robot-tick (to the real field service); they profile the
  same parts of their loop;
- the naive baseline (`--naive` or $FLUIDSWARM_NAIVE_BASELINE: a `run.sh N TICKS [PORT]`
  that prints `ticks/s=...`, run with PYTHON set to this interpreter), if given, before
  each of those runs and after the last: a run's ratio is to the mean of the naive runs
  just before and just after it, minutes apart at most.

For each of them the script reads /proc twice mid-run, after --warmup ticks and --tail
ticks before the end (start-up and shut-down left out), and reports per process kind
(robots; the orchestrator with its in-process zenoh router; the field service): cores
used and CPU per tick (utime + stime of all threads, /proc/PID/stat), the share of the
main thread (/proc/PID/task/PID/stat), voluntary context switches (wake-ups: every
thread's /proc/PID/task/TID/status) per tick and per robot-tick, and the ticks per second
of that window (the tick count from the orchestrator's progress output, interpolated to
the moments /proc was read). Memory: the median PSS of a robot process
(/proc/PID/smaps_rollup), read right after the window. The whole machine's busy cores
over the window (/proc/stat) show how much other jobs took. The naive runs are read
the same way every few seconds while they tick (their window's ticks estimated from the
ticks/s they print), and each run's CPU per tick is also given against theirs.

Output: a table on stdout; with --out, the same numbers as JSON.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import json
import math
import os
import re
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fluidswarm import scenarios
from fluidswarm.agent.profile import ENV as PROFILE_ENV
from fluidswarm.agent.profile import PARTS

HERE = Path(__file__).resolve().parent


def scenario_for(n: int) -> Path:
    """fig3 (room for 81 in front of its obstacle) up to 81 robots, fig4's star above."""
    return scenarios.path("fig3_circle_obstacle" if n <= 81 else "fig4_star")


def settings(n: int, ticks: int) -> list[str]:
    """The scenario with n robots on a grid of rows x cols >= n (spacing as shipped)."""
    cols = math.ceil(math.sqrt(n))
    rows = math.ceil(n / cols)
    out = [f"swarm.count={n}", f"swarm.start.rows={rows}", f"swarm.start.cols={cols}"]
    return [*out, f"time.duration={ticks * 0.01:.6g}"]


NAIVE_ENV = "FLUIDSWARM_NAIVE_BASELINE"
CLK_TCK = os.sysconf("SC_CLK_TCK")
KINDS = ("robots", "orchestrator", "fieldsvc")
TQDM = re.compile(rb"(\d+)/(\d+) \[")
FLOOR_TICK = re.compile(rb"^tick (\d+)$")
STOP_WAIT_S = 15.0
"""How long a child gets after SIGTERM to its process group before SIGKILL."""


# ---------------------------------------------------------------- children


class Stopped(Exception):
    """SIGTERM: the same clean-up as Ctrl-C."""


def _on_sigterm(signum: int, frame: object) -> None:
    raise Stopped


CHILDREN: list[subprocess.Popen] = []


def _sigterm_with_parent() -> None:
    """In a child before exec: SIGTERM when this script dies, even by SIGKILL
    (PR_SET_PDEATHSIG = 1): a run and the floor driver then stop their own children."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)


def spawn(argv: list[str], **kwargs: Any) -> subprocess.Popen:
    """Start a child in its own process group (session), remembered for `stop_children`."""
    p = subprocess.Popen(
        argv,
        stdin=subprocess.DEVNULL,
        start_new_session=True,
        preexec_fn=_sigterm_with_parent,
        **kwargs,
    )
    CHILDREN.append(p)
    return p


def stop_child(p: subprocess.Popen, wait: float = STOP_WAIT_S) -> None:
    """SIGTERM the child's process group, SIGKILL it after `wait` s; reap the child.

    A `fluidswarm run` stops its own robots and field service on SIGTERM (they run in
    their own sessions and die with it: PR_SET_PDEATHSIG); the floor driver's and the
    naive baseline's processes are in the child's group."""
    for sig, grace in ((signal.SIGTERM, wait), (signal.SIGKILL, 5.0)):
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(p.pid, sig)  # the group is the child's: start_new_session
        with contextlib.suppress(subprocess.TimeoutExpired):
            p.wait(timeout=grace)
            if not _group_alive(p.pid):
                return


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except (ProcessLookupError, PermissionError):
        return False
    return True


def stop_children() -> None:
    for p in CHILDREN:
        if p.poll() is None or _group_alive(p.pid):
            stop_child(p)
    CHILDREN.clear()


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# ---------------------------------------------------------------- /proc


@dataclass
class ProcSample:
    kind: str
    cpu_s: float  # utime + stime, all threads (/proc/PID/stat)
    main_s: float  # the same, main thread only (/proc/PID/task/PID/stat)
    switches: dict[int, tuple[int, int]]  # thread id -> (voluntary, involuntary)


def _stat_cpu(path: Path) -> float:
    text = path.read_text()
    fields = text[text.rindex(")") + 2 :].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK  # utime, stime (fields 14, 15)


def _switches(pid: int) -> dict[int, tuple[int, int]]:
    """Per thread: (voluntary, involuntary) context switches so far. Per thread, because
    the kernel shows no process total: a thread that exits takes its counts along."""
    out = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        with contextlib.suppress(OSError, ValueError):
            vol = inv = 0
            for line in (task / "status").read_text().splitlines():
                if line.startswith("voluntary_ctxt_switches:"):
                    vol = int(line.split()[1])
                elif line.startswith("nonvoluntary_ctxt_switches:"):
                    inv = int(line.split()[1])
            out[int(task.name)] = (vol, inv)
    return out


def switch_delta(a: ProcSample, b: ProcSample) -> tuple[int, int, int]:
    """Context switches between two samples: (voluntary, involuntary, threads that came
    or went). A thread new in b counts from 0 (it started in between); one gone from b
    is missing from the sums (its last switches are lost: none of zenoh's long-lived
    threads, so `churn` says how much that can be)."""
    vol = inv = 0
    for tid, (v, i) in b.switches.items():
        v0, i0 = a.switches.get(tid, (0, 0))
        vol, inv = vol + v - v0, inv + i - i0
    return vol, inv, len(a.switches.keys() ^ b.switches.keys())


def _ppid(pid: int) -> int | None:
    """The parent of `pid`, from /proc/PID/stat; None if it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
        return int(text[text.rindex(")") + 2 :].split()[1])
    except (OSError, ValueError, IndexError):
        return None


def descendants(root: int) -> list[int]:
    """root and every process below it (any depth), from /proc/*/stat."""
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit() and (ppid := _ppid(int(entry.name))) is not None:
            children.setdefault(ppid, []).append(int(entry.name))
    out, todo = [], [root]
    while todo:
        pid = todo.pop()
        out.append(pid)
        todo += children.get(pid, [])
    return out


NAIVE_KINDS = {b"agent.py": "robots", b"field.py": "fieldsvc"}
NAIVE_KINDS |= {b"router.py": "orchestrator", b"orch.py": "orchestrator"}
"""The naive baseline's scripts (`python SCRIPT ...`): its router is a process of its own."""


ZYGOTE = b"fluidswarm.agent.zygote"
"""Robots forked from the zygote (agent/zygote.py) show its command line."""


def _argv(pid: int) -> list[bytes]:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return []


def kind_of(pid: int, root: int) -> str | None:
    """robots, fieldsvc or orchestrator (the root: the orchestrator or the floor driver,
    unless it is a shell), or None (a shell, `timeout`, a process already gone)."""
    argv = _argv(pid)
    if not argv:
        return None
    if pid == root:
        return None if argv[0].endswith(b"bash") else "orchestrator"
    if ZYGOTE in argv:  # the zygote (the orchestrator's child) or a robot forked from it
        return "robots" if _ppid(pid) != root else None
    if b"agent" in argv or b"robot" in argv:
        return "robots"
    if b"fieldsvc" in argv:
        return "fieldsvc"
    return NAIVE_KINDS.get(argv[1].rsplit(b"/", 1)[-1]) if len(argv) > 1 else None


def sample_procs(root: int) -> dict[int, ProcSample]:
    out = {}
    for pid in descendants(root):
        kind = kind_of(pid, root)
        if kind is None:
            continue
        with contextlib.suppress(OSError, ValueError):
            cpu = _stat_cpu(Path(f"/proc/{pid}/stat"))
            main = _stat_cpu(Path(f"/proc/{pid}/task/{pid}/stat"))
            out[pid] = ProcSample(kind, cpu, main, _switches(pid))
    return out


def machine_busy_s() -> tuple[float, float]:
    """(busy, total) CPU seconds of the whole machine so far (/proc/stat, all cores)."""
    values = [int(v) for v in Path("/proc/stat").read_text().split("\n")[0].split()[1:]]
    idle = values[3] + values[4]  # idle, iowait
    total = sum(values[:8])  # without guest time (already in user)
    return (total - idle) / CLK_TCK, total / CLK_TCK


def pss_mb(pid: int) -> float | None:
    with contextlib.suppress(OSError, ValueError):
        for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
            if line.startswith("Pss:"):
                return int(line.split()[1]) / 1024
    return None


# ---------------------------------------------------------------- progress


class Progress:
    """(time, tick) pairs read from a child's progress stream in a thread."""

    def __init__(self, stream: Any, pattern: re.Pattern[bytes]) -> None:
        self.points: list[tuple[float, int]] = []
        self.text = bytearray()  # everything read, for error messages
        self._pattern = pattern
        self._cond = threading.Condition()
        self._thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self._thread.start()

    def _read(self, stream: Any) -> None:
        pending = b""
        while chunk := os.read(stream.fileno(), 65536):
            now = time.monotonic()
            self.text += chunk
            *lines, pending = re.split(rb"[\r\n]", pending + chunk)
            ticks = [int(m.group(1)) for line in lines if (m := self._pattern.search(line))]
            if ticks:
                with self._cond:
                    self.points.append((now, ticks[-1]))
                    self._cond.notify_all()
        with self._cond:
            self._cond.notify_all()

    @property
    def tick(self) -> int:
        return self.points[-1][1] if self.points else 0

    def wait_tick(self, tick: int, proc: subprocess.Popen, timeout: float) -> bool:
        """Block until `tick` was reported; False if the child ended or `timeout` passed."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while self.tick < tick:
                if proc.poll() is not None or time.monotonic() > deadline:
                    return False
                self._cond.wait(0.2)
        return True

    def at(self, t: float) -> float:
        """Ticks done at monotonic time t, interpolated between the reports around it."""
        pts = self.points
        before = [p for p in pts if p[0] <= t]
        after = [p for p in pts if p[0] > t]
        if not before:
            return float(after[0][1]) if after else 0.0
        if not after:
            return float(before[-1][1])
        (t0, k0), (t1, k1) = before[-1], after[0]
        return k0 + (k1 - k0) * (t - t0) / (t1 - t0)

    def join(self, timeout: float) -> None:
        self._thread.join(timeout)


# ---------------------------------------------------------------- one measured run


@dataclass
class Snapshot:
    t: float  # the middle of the reading
    ticks: float
    procs: dict[int, ProcSample]
    machine: tuple[float, float]
    took_s: float  # how long the reading took (~1 ms per process)


def snapshot(root: int) -> Snapshot:
    t0 = time.monotonic()
    machine = machine_busy_s()
    procs = sample_procs(root)
    t1 = time.monotonic()
    return Snapshot(0.5 * (t0 + t1), 0.0, procs, machine, t1 - t0)


@dataclass
class Measured:
    """What one run measured between its two snapshots."""

    name: str
    robots: int
    ticks_per_s: float  # over the window
    window_ticks: float
    window_s: float
    kinds: dict[str, dict[str, float]] = field(default_factory=dict)
    machine_busy_cores: float = 0.0
    pss_mb_median: float | None = None
    run_ticks_per_s: float | None = None  # what the run itself says, start-up excluded
    profile: dict[str, Any] | None = None
    naive_ticks_per_s: float | None = None  # the naive baseline just before and after
    naive_cpu_ms_per_tick: float | None = None  # the same, their CPU per tick
    load_avg: float = 0.0
    snapshot_s: list[float] = field(default_factory=list)  # how long each /proc reading took
    notes: list[str] = field(default_factory=list)


def window(name: str, n: int, a: Snapshot, b: Snapshot) -> Measured:
    dt, dk = b.t - a.t, b.ticks - a.ticks
    m = Measured(name, n, dk / dt, dk, dt, snapshot_s=[a.took_s, b.took_s])
    m.machine_busy_cores = (
        (b.machine[0] - a.machine[0]) / (b.machine[1] - a.machine[1]) * (os.cpu_count() or 1)
    )
    for kind in KINDS:
        pids = [p for p, s in b.procs.items() if s.kind == kind and p in a.procs]
        if not pids:
            continue
        cpu = sum(b.procs[p].cpu_s - a.procs[p].cpu_s for p in pids)
        main = sum(b.procs[p].main_s - a.procs[p].main_s for p in pids)
        deltas = [switch_delta(a.procs[p], b.procs[p]) for p in pids]
        vol, inv, churn = (sum(d[i] for d in deltas) for i in range(3))
        row = {
            "processes": len(pids),
            "threads": sum(len(b.procs[p].switches) for p in pids),
            "threads_churn": churn,
            "cores": cpu / dt,
            "cpu_ms_per_tick": 1e3 * cpu / dk,
            "main_thread_share": main / cpu if cpu else 0.0,
            "wakeups_per_tick": vol / dk,
            "involuntary_per_tick": inv / dk,
        }
        if kind == "robots":
            row["cpu_us_per_robot_tick"] = 1e6 * cpu / dk / len(pids)
            row["main_thread_us_per_robot_tick"] = 1e6 * main / dk / len(pids)
            row["wakeups_per_robot_tick"] = vol / dk / len(pids)
        m.kinds[kind] = row
    return m


def measured_run(
    name: str,
    argv: list[str],
    n: int,
    ticks: int,
    warmup: int,
    tail: int,
    stream: str,
    pattern: re.Pattern[bytes],
    log: Path,
    env: dict[str, str] | None = None,
    timeout: float = 900.0,
) -> tuple[Measured, str]:
    """Run argv, read /proc after `warmup` ticks and `tail` ticks before the end."""
    load = os.getloadavg()[0]
    with open(log, "wb") as out:
        pipe = {stream: subprocess.PIPE}
        other = "stdout" if stream == "stderr" else "stderr"
        proc = spawn(argv, env=env, **pipe, **{other: out})
        progress = Progress(getattr(proc, stream), pattern)
        snaps = []
        for k in (warmup, ticks - tail):
            if not progress.wait_tick(k, proc, timeout):
                stop_child(proc)
                raise SystemExit(f"{name}: stopped before tick {k}: {progress.text[-2000:]!r}")
            snaps.append(snapshot(proc.pid))
        pss = [
            v
            for pid, s in snaps[1].procs.items()
            if s.kind == "robots" and (v := pss_mb(pid)) is not None
        ]
        if proc.wait(timeout) != 0:
            raise SystemExit(f"{name}: exit code {proc.returncode}: {progress.text[-2000:]!r}")
        progress.join(10.0)
        CHILDREN.remove(proc)
    for s in snaps:
        s.ticks = progress.at(s.t)
    m = window(name, n, *snaps)
    m.load_avg = load
    m.pss_mb_median = statistics.median(pss) if pss else None
    return m, progress.text.decode(errors="replace")


# ---------------------------------------------------------------- the runs


def real_run(args: argparse.Namespace, work: Path) -> tuple[Measured, Path]:
    out = work / "real"
    profile = work / "profile.jsonl"
    profile.unlink(missing_ok=True)
    scenario = args.scenario or scenario_for(args.robots)
    argv = [sys.executable, "-m", "fluidswarm.orchestrator.cli", "run", str(scenario)]
    argv += ["--out", str(out), "--engine", "processes", "--record-every", "1"]
    argv += [a for s in settings(args.robots, args.ticks) for a in ("--set", s)]
    env = os.environ | {PROFILE_ENV: str(profile)}
    m, _ = measured_run(
        "real",
        argv,
        args.robots,
        args.ticks,
        args.warmup,
        args.tail,
        "stderr",
        TQDM,
        work / "real.out",
        env,
    )
    text = (out / "log.txt").read_text()
    if found := re.search(r"(\d+) ticks in ([\d.]+) s", text):
        m.run_ticks_per_s = int(found.group(1)) / float(found.group(2))
    m.profile = read_profile(profile, args.robots)
    ledger = json.loads((out / "ledger.json").read_text())["messages"]
    if misses := ledger.get("deadline_misses"):
        m.notes.append(f"{misses} deadline misses")
    if late := sum(ledger.get("robots_late_beacons", [])):
        m.notes.append(f"{late} late beacons")
    return m, out


def floor_run(args: argparse.Namespace, work: Path, real: Path | None, field: bool) -> Measured:
    name = "floor+field" if field else "floor"
    argv = [sys.executable, str(HERE / "floor_robot.py"), "drive", "--ticks", str(args.ticks)]
    if real is not None:
        argv += [str(real / "scenario.toml"), "--trajectory", str(real / "trajectory.npz")]
    else:
        scenario = args.scenario or scenario_for(args.robots)
        argv += [
            str(scenario),
            *(a for s in settings(args.robots, args.ticks) for a in ("--set", s)),
        ]
    argv += ["--logs", str(work / name), *(["--field"] if field else [])]
    log = work / f"{name}.err"
    profile = work / f"{name}.profile.jsonl"
    profile.unlink(missing_ok=True)
    env = os.environ | {PROFILE_ENV: str(profile)}
    m, text = measured_run(
        name, argv, args.robots, args.ticks, args.warmup, args.tail, "stdout", FLOOR_TICK, log, env
    )
    m.profile = read_profile(profile, args.robots)
    if found := re.search(r"\(([\d.]+) ticks/s\)", text):
        m.run_ticks_per_s = float(found.group(1))
    return m


NAIVE_SAMPLE_S = 2.0
"""How often /proc is read while the naive baseline ticks."""


def _alive(pid: int) -> bool:
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return text[text.rindex(")") + 2] != "Z"


def naive_run(script: Path, n: int, ticks: int, timeout: float = 600.0) -> Measured:
    """The naive baseline's ticks/s (its own figure: from its 6th tick to its last) and,
    from /proc read every NAIVE_SAMPLE_S while its orchestrator ticks (from 5 s after
    that process starts: it sleeps 3 s, then ticks), the per-kind figures of the other
    runs; the window's ticks are estimated from its ticks/s, as it prints nothing per
    tick. PSS: right after the first sample."""
    load = os.getloadavg()[0]
    env = os.environ | {"PYTHON": sys.executable}
    argv = ["bash", str(script), str(n), str(ticks), str(free_port())]
    proc = spawn(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    out = bytearray()
    reader = threading.Thread(target=lambda: out.extend(proc.stdout.read()), daemon=True)
    reader.start()
    orch, since, ended = 0, 0.0, 0.0
    snaps: list[Snapshot] = []
    pss: list[float] = []
    deadline = time.monotonic() + timeout
    while proc.poll() is None and time.monotonic() < deadline:
        now = time.monotonic()
        if not orch:
            is_orch = [p for p in descendants(proc.pid) if _argv(p)[1:2] == [b"orch.py"]]
            orch, since = (is_orch[0] if is_orch else 0), now
        elif not ended and not _alive(orch):
            ended = now
        elif (
            not ended and now >= since + 5.0 and (not snaps or now >= snaps[-1].t + NAIVE_SAMPLE_S)
        ):
            snaps.append(snapshot(proc.pid))
            if len(snaps) == 1:
                pss = [
                    v
                    for pid, s in snaps[0].procs.items()
                    if s.kind == "robots" and (v := pss_mb(pid)) is not None
                ]
        time.sleep(0.1)
    ended = ended or time.monotonic()  # the shell may end before orch was seen gone
    if proc.poll() is None:
        stop_child(proc)
        raise SystemExit(f"naive baseline: not done in {timeout:g} s: {bytes(out[-1000:])!r}")
    reader.join(5.0)
    CHILDREN.remove(proc)
    stop_child(proc, wait=2.0)  # anything of its group still running
    found = re.search(rb"ticks/s=([\d.]+)", out)
    if not found:
        raise SystemExit(f"naive baseline printed no ticks/s: {bytes(out[-1000:])!r}")
    rate = float(found.group(1))
    # Its last tick came >= 0.5 s before it ended (it sleeps, then closes its session).
    usable = [s for s in snaps if s.t <= ended - 1.5]
    if len(usable) >= 2:
        a, b = usable[0], usable[-1]
        a.ticks, b.ticks = 0.0, rate * (b.t - a.t)
        m = window("naive", n, a, b)
        m.notes.append("window ticks from its ticks/s")
    else:
        m = Measured("naive", n, rate, 0.0, 0.0)
        m.notes.append("too short for a /proc window")
    m.run_ticks_per_s, m.load_avg = rate, load
    m.pss_mb_median = statistics.median(pss) if pss else None
    return m


def read_profile(path: Path, n: int) -> dict[str, Any] | None:
    """Mean over robots of each part's CPU and wall time per tick (us)."""
    if not path.exists():
        return None
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    rows = [r for r in rows if r["ticks"] > 0]
    if not rows:
        return None

    def mean(key: str, part: str) -> float:
        return statistics.fmean(r[key][part] / r["ticks"] / 1e3 for r in rows)

    cpu = {p: mean("cpu_ns", p) for p in PARTS}
    wall = {p: mean("wall_ns", p) for p in PARTS}
    return {
        "robots_reporting": len(rows),
        "robots": n,
        "ticks": statistics.median(r["ticks"] for r in rows),
        "cpu_us": cpu,
        "wall_us": wall,
        "cpu_us_total": sum(cpu.values()),
        "wall_us_total": sum(wall.values()),
    }


# ---------------------------------------------------------------- output


def _fmt(v: float | None, digits: int = 1) -> str:
    return "-" if v is None else f"{v:,.{digits}f}"


def cpu_ms_per_tick(m: Measured) -> float | None:
    """CPU of every process of the run per tick (ms), None without a /proc window."""
    return sum(r["cpu_ms_per_tick"] for r in m.kinds.values()) if m.kinds else None


def table(runs: list[Measured], naive: list[Measured]) -> Iterator[str]:
    if naive:
        yield "naive baseline, in order (one before each run, one after the last): " + ", ".join(
            f"{r.ticks_per_s:.1f} ticks/s (load {r.load_avg:.0f})" for r in naive
        )
    else:
        yield f"naive baseline: skipped (give --naive PATH/run.sh or ${NAIVE_ENV})"
    profiled = [m for m in runs if m.profile is not None]
    if profiled:
        yield ""
        yield (
            "CPU (and wall) time of a robot's Python thread per robot-tick, by part, us "
            "(agent/profile.py; mean over the robots, every tick of the run)"
        )
        yield f"  {'part':<12}" + "".join(f"{m.name + ' cpu':>17}{'wall':>9}" for m in profiled)
        for part in [*PARTS, "total"]:
            row = f"  {part:<12}"
            for m in profiled:
                p = m.profile
                assert p is not None
                c = p["cpu_us_total"] if part == "total" else p["cpu_us"][part]
                w = p["wall_us_total"] if part == "total" else p["wall_us"][part]
                share = "" if part == "total" else f" ({c / p['cpu_us_total']:.0%})"
                row += f"{c:>11.0f}{share:>6}{w:>9.0f}"
            yield row
    yield ""
    yield (
        "Runs over the window. naive: mean of the naive runs just before and after; CPU: ms per "
        "tick,\n  all processes of the run; busy: cores the machine used, others: of them not "
        "this run's; PSS: median robot process"
    )
    yield (
        f"  {'run':<12}{'ticks/s':>8}{'naive':>7}{'x naive':>8}{'CPU':>7}{'naive':>7}"
        f"{'x naive':>8}{'load':>6}{'busy':>6}{'others':>7}{'PSS MB':>7}"
    )
    for m in [*runs, *naive]:
        base = m.naive_ticks_per_s
        cpu, ncpu = cpu_ms_per_tick(m), m.naive_cpu_ms_per_tick
        others = m.machine_busy_cores - sum(r["cores"] for r in m.kinds.values())
        yield (
            f"  {m.name:<12}{m.ticks_per_s:>8.1f}{_fmt(base):>7}"
            f"{_fmt(m.ticks_per_s / base if base else None, 2):>8}{_fmt(cpu, 0):>7}"
            f"{_fmt(ncpu, 0):>7}{_fmt(cpu / ncpu if cpu and ncpu else None, 2):>8}"
            f"{m.load_avg:>6.0f}{m.machine_busy_cores:>6.2f}{others:>7.2f}"
            f"{_fmt(m.pss_mb_median):>7}" + (f"  ({'; '.join(m.notes)})" if m.notes else "")
        )
    yield ""
    yield "Per process kind over the window (main: the main thread's share of the CPU)"
    yield (
        f"  {'run':<12}{'kind':<13}{'procs':>6}{'cores':>7}{'ms/tick':>9}{'main':>6}"
        f"{'us/robot-tick':>15}{'wake/tick':>10}{'wake/robot-tick':>16}{'invol/tick':>11}"
    )
    for m in [*runs, *naive]:
        for kind, r in m.kinds.items():
            yield (
                f"  {m.name:<12}{kind:<13}{r['processes']:>6}{r['cores']:>7.2f}"
                f"{r['cpu_ms_per_tick']:>9.1f}{r['main_thread_share']:>6.0%}"
                f"{_fmt(r.get('cpu_us_per_robot_tick'), 0):>15}{r['wakeups_per_tick']:>10.0f}"
                f"{_fmt(r.get('wakeups_per_robot_tick')):>16}{r['involuntary_per_tick']:>11.0f}"
            )


# ---------------------------------------------------------------- main


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.epilog = __doc__.split("\n\n", 2)[2]
    parser.add_argument("--robots", type=int, default=81, help="robot processes (default 81)")
    parser.add_argument("--ticks", type=int, default=400, help="ticks per run (default 400)")
    parser.add_argument(
        "--scenario", type=Path, help="scenario TOML (default fig3 up to 81 robots, fig4 above)"
    )
    parser.add_argument(
        "--warmup", type=int, help="ticks before the window opens (default ticks / 8)"
    )
    parser.add_argument("--tail", type=int, help="ticks between the window and the end (ticks / 8)")
    parser.add_argument(
        "--runs",
        nargs="+",
        choices=("real", "floor", "floor+field"),
        default=["real", "floor", "floor+field"],
        help="what to measure (default all three; the floors replay the real run's positions)",
    )
    parser.add_argument(
        "--naive",
        type=Path,
        default=os.environ.get(NAIVE_ENV) or None,
        metavar="RUN_SH",
        help=f"the naive baseline's run.sh, run before each run and after the last "
        f"(default ${NAIVE_ENV})",
    )
    parser.add_argument(
        "--naive-ticks", type=int, default=200, help="ticks per naive run (default 200)"
    )
    parser.add_argument("--keep", type=Path, metavar="DIR", help="keep the runs' files in DIR")
    parser.add_argument("--out", type=Path, metavar="FILE", help="write the results as JSON")
    args = parser.parse_args()
    args.warmup = args.ticks // 8 if args.warmup is None else args.warmup
    args.tail = args.ticks // 8 if args.tail is None else args.tail
    if args.warmup < 1 or args.ticks - args.tail <= args.warmup:
        parser.error("the window (--warmup .. ticks - --tail) is empty")

    signal.signal(signal.SIGTERM, _on_sigterm)
    started = time.strftime("%Y-%m-%d %H:%M:%S %Z")
    runs: list[Measured] = []
    naive: list[Measured] = []
    try:
        with contextlib.ExitStack() as stack:
            if args.keep:
                work = args.keep
                work.mkdir(parents=True, exist_ok=True)
            else:
                work = Path(stack.enter_context(tempfile.TemporaryDirectory()))

            def say(text: str) -> None:
                print(text, file=sys.stderr, flush=True)

            def baseline() -> None:
                if args.naive:
                    say("naive baseline ...")
                    naive.append(naive_run(args.naive, args.robots, args.naive_ticks))
                    naive[-1].name = f"naive #{len(naive)}"
                    say(f"  {naive[-1].ticks_per_s} ticks/s")

            real = None
            for kind in ("real", "floor", "floor+field"):
                if kind not in args.runs:
                    continue
                baseline()
                say(f"{kind}: {args.robots} robot processes, {args.ticks} ticks ...")
                if kind == "real":
                    m, real = real_run(args, work)
                else:
                    m = floor_run(args, work, real, kind == "floor+field")
                runs.append(m)
                say(f"  {m.ticks_per_s:.1f} ticks/s")
            baseline()
            for i, m in enumerate(runs):
                around = naive[i : i + 2]
                if around:
                    m.naive_ticks_per_s = statistics.fmean(r.ticks_per_s for r in around)
                cpu = [c for r in around if (c := cpu_ms_per_tick(r)) is not None]
                if cpu:
                    m.naive_cpu_ms_per_tick = statistics.fmean(cpu)
    except (KeyboardInterrupt, Stopped):
        print("interrupted: children stopped", file=sys.stderr)
        return 130
    finally:
        stop_children()
    print("\n".join(table(runs, naive)))
    if args.out:
        result = {
            "started": started,
            "robots": args.robots,
            "ticks": args.ticks,
            "window": [args.warmup, args.ticks - args.tail],
            "cpus": os.cpu_count(),
            "naive": [m.__dict__ for m in naive] or None,
            "runs": [m.__dict__ for m in runs],
        }
        args.out.write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
