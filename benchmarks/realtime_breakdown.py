"""Where the time of a real-time control step goes (issue 28, docs/benchmarks.md).

    python benchmarks/realtime_breakdown.py                      # fig3, 81 robots, 1.0
    python benchmarks/realtime_breakdown.py --phases together    # all states at once
    python benchmarks/realtime_breakdown.py --time-scale 0.5 --duration 20

Runs `fluidswarm run SCENARIO --engine processes --realtime` with the control period
0.05 s and FLUIDSWARM_PROFILE set, so that
- the world (orchestrator/emulation/steptimes.py) records when it published each tick's
  states and when it took each control, and
- every robot (agent/realtime.py, agent/profile.py) records when it began to wait for
  a state, when it started its step with one and when its control was sent, and the
  CPU and wall time of each part of its loop;
all on the machine's one monotonic clock. Meanwhile the CPU time of every process of the
run is read from /proc once a second: the robots, the field service, and the
orchestrator's main thread (the physics, the states' encoding) apart from its other
threads (zenoh's runtime: the router that carries every state, beacon and control).

It prints, over the run's physics (the start and the first second left out):
- wake-up: from the world's publication of a state to the robot's step start with it
  (the router's delivery and the robot's wait for a CPU), p50 / p95 / max in ms;
- the step: from its start to its control sent, and each part's wall and CPU time;
- control delivery: from the control sent to the world's taking it (at its next tick);
- reaction: publication to the control taken, the sum (what the control age counts);
- CPU: cores used by the robots, the field service, the physics and the router;
- the run's own verdict: control age p95, robot overruns, skipped states.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

TICK_HZ = os.sysconf("SC_CLK_TCK")


def _stat(path: str) -> tuple[int, int] | None:
    """(parent pid, utime + stime in clock ticks) of /proc/.../stat, None if gone."""
    try:
        text = Path(path).read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2 :].split()
    return int(fields[1]), int(fields[11]) + int(fields[12])


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


class CpuSampler(threading.Thread):
    """Every `every` s: the CPU ticks of each process under `root` and of each thread of
    `root` itself, with the monotonic time of the sample."""

    def __init__(self, root: int, every: float = 1.0) -> None:
        super().__init__(daemon=True)
        self.root, self.every = root, every
        self.samples: list[tuple[float, dict[int, int], dict[int, int]]] = []
        self.kind: dict[int, str] = {}
        self.stop = threading.Event()

    def run(self) -> None:
        while not self.stop.is_set():
            parents: dict[int, int] = {}
            cpu: dict[int, int] = {}
            for entry in os.listdir("/proc"):
                if entry.isdigit():
                    got = _stat(f"/proc/{entry}/stat")
                    if got is not None:
                        parents[int(entry)], cpu[int(entry)] = got
            mine = {self.root}
            grew = True
            while grew:
                more = {p for p, pp in parents.items() if pp in mine} - mine
                grew = bool(more)
                mine |= more
            threads: dict[int, int] = {}
            with_main = Path(f"/proc/{self.root}/task")
            for tid in os.listdir(with_main) if with_main.exists() else []:
                got = _stat(f"/proc/{self.root}/task/{tid}/stat")
                if got is not None:
                    threads[int(tid)] = got[1]
            for pid in mine - set(self.kind):
                line = _cmdline(pid)
                self.kind[pid] = (
                    "orchestrator"
                    if pid == self.root
                    else "field service"
                    if "fieldsvc" in line
                    else "robots"
                )
            self.samples.append((time.monotonic(), {p: cpu[p] for p in mine}, threads))
            self.stop.wait(self.every)

    def cores(self, start: float, end: float) -> dict[str, float]:
        """Cores used per kind between the samples nearest `start` and `end`."""
        inside = [s for s in self.samples if start <= s[0] <= end]
        if len(inside) < 2:
            return {}
        (t0, a, ta), (t1, b, tb) = inside[0], inside[-1]
        span = (t1 - t0) * TICK_HZ
        out: dict[str, float] = {}
        for pid, ticks in b.items():
            if pid == self.root:
                continue
            kind = self.kind.get(pid, "robots")
            out[kind] = out.get(kind, 0.0) + (ticks - a.get(pid, 0)) / span
        main = self.root  # the main thread's id is the process id
        out["physics (orchestrator main thread)"] = (tb.get(main, 0) - ta.get(main, 0)) / span
        others = sum(v - ta.get(t, 0) for t, v in tb.items() if t != main)
        out["router and other orchestrator threads"] = others / span
        return out


def _pct(a: list[float] | np.ndarray) -> str:
    a = np.asarray(a, float) * 1e3
    if not a.size:
        return "n/a"
    p50, p95, top = np.percentile(a, [50, 95, 100])
    return f"{p50:6.1f} {p95:6.1f} {top:7.1f}"


def analyse(profile: Path, sampler: CpuSampler | None, ledger: dict) -> str:
    robots, world = [], None
    for line in profile.read_text().splitlines():
        rec = json.loads(line)
        if rec.get("role") == "world":
            world = rec
        elif "steps" in rec:
            robots.append(rec)
    if world is None or not robots:
        return f"{profile}: no world record or no robot records (profiling off?)"
    published = {int(k): t for k, t, _ in world["published"]}
    start = min(published.values()) + 1.0  # the first second: tiles and neighbours
    end = max(published.values())
    taken = {(int(s), int(k)): t for s, k, t in world["taken"]}
    wake, step, deliver, react = [], [], [], []
    parts_cpu: dict[str, float] = {}
    parts_wall: dict[str, float] = {}
    steps = 0
    for r in robots:
        for tick, _waited, started, done in r["steps"]:
            p = published.get(int(tick))
            if p is None or not start <= p <= end:
                continue
            wake.append(started - p)
            step.append(done - started)
            t = taken.get((int(r["slot"]), int(tick)))
            if t is not None:
                deliver.append(t - done)
                react.append(t - p)
        steps += r["ticks"]
        for part, ns in r["cpu_ns"].items():
            parts_cpu[part] = parts_cpu.get(part, 0.0) + ns
        for part, ns in r["wall_ns"].items():
            parts_wall[part] = parts_wall.get(part, 0.0) + ns
    lines = [
        f"{len(robots)} robots, {len(wake)} control steps measured "
        f"(publication {start:.1f} .. {end:.1f} s of the monotonic clock)",
        "",
        "| from .. to (ms) | p50 | p95 | max |",
        "|---|---|---|---|",
    ]
    for name, values in (
        ("state published .. step start (wake-up)", wake),
        ("step start .. control sent (the step)", step),
        ("control sent .. taken by the world", deliver),
        ("state published .. control taken (reaction)", react),
    ):
        p50, p95, top = _pct(values).split()
        lines.append(f"| {name} | {p50} | {p95} | {top} |")
    lines += ["", "| part of a robot's loop | wall ms per step | CPU ms per step |"]
    lines.append("|---|---|---|")
    for part in parts_wall:
        lines.append(
            f"| {part} | {parts_wall[part] / steps / 1e6:.3f} | "
            f"{parts_cpu.get(part, 0.0) / steps / 1e6:.3f} |"
        )
    if sampler is not None:
        cores = sampler.cores(start, end)
        lines += ["", "| process | cores |", "|---|---|"]
        lines += [f"| {k} | {v:.2f} |" for k, v in cores.items()]
        lines.append(f"| all | {sum(cores.values()):.2f} |")
    verdict = ledger.get("keeping_up", {})
    ages = ledger.get("control_age", {}).get("periods", {})
    lines += [
        "",
        f"control age p50 {ages.get('p50')} p95 {ages.get('p95')} max {ages.get('max')} "
        f"periods; robot overruns {verdict.get('robot_overruns_fraction', 0):.1%} of their "
        f"steps; skipped states {verdict.get('skipped_states_fraction', 0):.1%}; "
        f"verdict: {'keeps up' if verdict.get('ok') else verdict.get('reason')}",
    ]
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("scenario", nargs="?", default="fig3_circle_obstacle")
    parser.add_argument("--time-scale", default="1.0")
    parser.add_argument("--duration", type=float, default=10.0, help="simulated s")
    parser.add_argument("--period", type=float, default=0.05, help="control period, s")
    parser.add_argument("--phases", default="spread", choices=("spread", "together"))
    parser.add_argument("--out", type=Path, help="run folder (default: a temporary one)")
    parser.add_argument("--set", action="append", default=[], help="more scenario overrides")
    args = parser.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="rt-breakdown-"))
    profile = out / "profile.jsonl"
    out.mkdir(parents=True, exist_ok=True)
    profile.unlink(missing_ok=True)
    sets = [
        f"control.period={args.period}",
        f"time.duration={args.duration}",
        f"control.phases={args.phases}",
        *args.set,
    ]
    cmd = [
        sys.executable,
        "-m",
        "fluidswarm.orchestrator.cli",
        "run",
        args.scenario,
        "--engine",
        "processes",
        "--realtime",
        "--time-scale",
        args.time_scale,
        "--allow-unstable",
        "--quiet",
        "--out",
        str(out),
        *[a for s in sets for a in ("--set", s)],
    ]
    env = os.environ | {"FLUIDSWARM_PROFILE": str(profile)}
    proc = subprocess.Popen(cmd, env=env)
    sampler = CpuSampler(proc.pid)
    sampler.start()
    rc = proc.wait()
    sampler.stop.set()
    sampler.join()
    if rc not in (0, 1):
        print(f"the run failed (exit {rc}); its log: {out / 'log.txt'}", file=sys.stderr)
        return rc
    ledger = json.loads((out / "ledger.json").read_text())
    print(f"{args.scenario}, time scale {args.time_scale}, phases {args.phases}, run in {out}")
    print(analyse(profile, sampler, ledger))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
