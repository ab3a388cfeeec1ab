"""`fluidswarm sweep`: a grid of runs over scenario keys and seeds (docs/sweeps.md).

    fluidswarm sweep scenarios/fig3_circle_obstacle.toml \\
        --set network.loss=0,0.1,0.2,0.4 --set network.latency=0,2,5 --seeds 5 --out runs/sw
    fluidswarm sweep --report-only --out runs/sw

Each `--set KEY=V1,V2,...` is one axis (values are TOML, split on top-level commas
only, so `{a=1, b=2}` and `[1, 2]` are one value each); a `--set` with one value is a
fixed override. The grid is the Cartesian product of the axes (first axis slowest)
times the seeds (seed-base + 0 .. seeds-1, innermost). Every cell is a normal run
record `DIR/<cell name>/` written by a `fluidswarm run` subprocess; DIR/sweep.json
describes the grid and orchestrator.lab.report writes DIR/summary.csv and DIR/report.md.
orchestrator.lab.layout names the files and says when a cell is done (layout.cell_done);
anything else found in a cell directory is removed and the cell is run again.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tqdm import tqdm

from fluidswarm.common.scenario import (
    ScenarioError,
    cfl_problem,
    find_scenario,
    load_scenario,
    parse_override,
)
from fluidswarm.orchestrator.commands.options import SCENARIO_HELP, add_allow_unstable
from fluidswarm.orchestrator.engines import ENGINES, EngineSpec
from fluidswarm.orchestrator.lab.layout import (
    CELL_OUTPUT,
    SWEEP_JSON,
    cell_done,
    cell_name,
    note,
    write_marker,
)
from fluidswarm.orchestrator.lab.record import write_json
from fluidswarm.orchestrator.supervision import (
    STOP_GRACE_S,
    escalate,
    fluidswarm_command,
    stop_requests,
)

POLL_S = 0.05  # how often running children are polled
INTERRUPT_GRACE_S = 15.0  # after SIGINT: a processes-engine run stops its robots (<= 10 s)
_BARE = re.compile(r"^[A-Za-z0-9_.+-]+$")


class SweepInterrupted(Exception):
    """Ctrl-C or SIGTERM reached the sweep while runs were left."""


# ----------------------------------------------------------------------------- the grid


@dataclass(frozen=True)
class Axis:
    """One `--set KEY=V1,V2,...`: the values as parsed (TOML), their canonical labels
    (format_value) and the text as typed (what a cell's `run --set` receives)."""

    key: str
    values: tuple[Any, ...]
    labels: tuple[str, ...]
    raw: tuple[str, ...]

    @property
    def swept(self) -> bool:
        return len(self.values) > 1


@dataclass(frozen=True)
class Cell:
    """One run of the grid: `params` are (key, label) of the swept axes, `index` the
    value index on each swept axis, `overrides` the `--set` texts of every axis."""

    name: str
    params: tuple[tuple[str, str], ...]
    index: tuple[int, ...]
    seed: int
    overrides: tuple[str, ...]


def split_top_level(text: str) -> list[str]:
    """Split on commas outside brackets, braces and TOML strings, stripping blanks:
    `0,[1, 2],{a=1, b=2}` -> ["0", "[1, 2]", "{a=1, b=2}"]."""
    parts: list[str] = []
    buf: list[str] = []
    depth = 0
    quote: str | None = None
    i = 0
    while i < len(text):
        ch = text[i]
        if quote is not None:
            buf.append(ch)
            if quote == '"' and ch == "\\" and i + 1 < len(text):
                buf.append(text[i + 1])  # an escaped character, maybe a quote
                i += 1
            elif ch == quote:
                quote = None
        elif ch in "\"'":
            quote = ch
            buf.append(ch)
        elif ch in "[{":
            depth += 1
            buf.append(ch)
        elif ch in "]}":
            depth -= 1
            if depth < 0:
                raise ScenarioError(f"unbalanced {ch!r} in {text!r}")
            buf.append(ch)
        elif ch == "," and depth == 0:
            parts.append("".join(buf).strip())
            buf = []
        else:
            buf.append(ch)
        i += 1
    if quote is not None or depth != 0:
        raise ScenarioError(f"unclosed string, bracket or brace in {text!r}")
    parts.append("".join(buf).strip())
    return parts


def format_value(value: Any) -> str:
    """A canonical, deterministic text of a TOML value (inline TOML for tables/arrays):
    the label of a value in cell names, summary.csv and the report."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, str):
        return value if _BARE.match(value) else json.dumps(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(format_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {format_value(v)}" for k, v in value.items()) + "}"
    return str(value)  # TOML dates and times


def parse_axis(text: str) -> Axis:
    """`"network.loss=0,0.1"` -> Axis("network.loss", (0, 0.1), ...). Each value is
    parsed exactly as `fluidswarm run --set key=value` parses it."""
    if "=" not in text:
        raise ScenarioError(f"--set {text!r}: expected KEY=V1,V2,...")
    key, rest = text.split("=", 1)
    key = key.strip()
    if not key:
        raise ScenarioError(f"--set {text!r}: empty key")
    if key == "seed":
        raise ScenarioError("--set seed: use --seeds and --seed-base to vary the seed")
    try:
        raw = split_top_level(rest)
    except ScenarioError as err:
        raise ScenarioError(f"--set {key}: {err}") from None
    if any(r == "" for r in raw):
        raise ScenarioError(f"--set {key}: empty value in {rest!r}")
    values = tuple(parse_override(f"{key}={r}")[1] for r in raw)
    labels = tuple(format_value(v) for v in values)
    if len(set(labels)) != len(labels):
        raise ScenarioError(f"--set {key}: a value is repeated in {rest!r}")
    return Axis(key, values, labels, tuple(raw))


def parse_axes(texts: list[str]) -> list[Axis]:
    axes = [parse_axis(t) for t in texts]
    keys = [a.key for a in axes]
    for k in keys:
        if keys.count(k) > 1:
            raise ScenarioError(f"--set {k}: given more than once (list its values in one --set)")
    return axes


def seed_list(seed_base: int, seeds: int) -> list[int]:
    return [seed_base + i for i in range(seeds)]


def expand(axes: list[Axis], seeds: list[int]) -> list[Cell]:
    """The grid in its order: product of the swept axes (first slowest), seeds innermost.
    Fixed axes (one value) add their override to every cell but no name part."""
    swept = [a for a in axes if a.swept]
    cells = []
    for index in itertools.product(*(range(len(a.values)) for a in swept)):
        params = tuple((a.key, a.labels[i]) for a, i in zip(swept, index, strict=True))
        chosen = {a.key: i for a, i in zip(swept, index, strict=True)}
        overrides = tuple(f"{a.key}={a.raw[chosen.get(a.key, 0)]}" for a in axes)
        for seed in seeds:
            cells.append(Cell(cell_name(params, seed), params, index, seed, overrides))
    names = [c.name for c in cells]
    if len(set(names)) != len(names):  # only a SHA-1 prefix collision could do this
        raise ScenarioError("two cells of the grid got the same directory name")
    return cells


def resolved_toml(scenario: Path, cell: Cell, check_cfl: bool = False) -> str:
    """The cell's resolved scenario as `fluidswarm run` will write it (ScenarioError
    naming the cell, the --set and the key if a value is not valid)."""
    overrides = dict(parse_override(o) for o in cell.overrides) | {"seed": cell.seed}
    blame = {parse_override(o)[0]: f"--set {o}" for o in cell.overrides}
    try:
        return load_scenario(scenario, overrides, blame=blame, check_cfl=check_cfl).to_toml()
    except ScenarioError as err:
        raise ScenarioError(f"cell {cell.name}: {err}") from None


# -------------------------------------------------------------------------- the runs


def cell_argv(scenario: Path, cell: Cell, cell_dir: Path, args: argparse.Namespace) -> list[str]:
    """The child's command line: one `fluidswarm run` of the cell."""
    sets = [x for o in cell.overrides for x in ("--set", o)]
    return fluidswarm_command(
        "run",
        str(scenario),
        "--out",
        str(cell_dir),
        "--seed",
        str(cell.seed),
        *EngineSpec(engine=args.engine).argv(),
        "--record-every",
        str(args.record_every),
        "--quiet",
        *(["--allow-unstable"] if args.allow_unstable else []),
        *sets,
    )


@dataclass
class Running:
    cell: Cell
    proc: subprocess.Popen
    output: Any
    t0: float


def _start(argv: list[str], cell: Cell, cell_dir: Path) -> Running:
    cell_dir.mkdir(parents=True, exist_ok=True)
    output = open(cell_dir / CELL_OUTPUT, "wb")
    try:
        # Own session: a terminal's Ctrl-C reaches the sweep only, which then stops
        # each child itself (SIGINT, so the child marks its record interrupted).
        proc = subprocess.Popen(
            argv,
            stdin=subprocess.DEVNULL,
            stdout=output,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    except BaseException:
        output.close()
        raise
    return Running(cell, proc, output, time.monotonic())


def _stop(running: list[Running]) -> None:
    """SIGINT every child (so it marks its record interrupted), then SIGTERM, then
    SIGKILL, each after a grace period; note in each one's output how it ended."""
    escalate(
        [r.proc for r in running],
        [(signal.SIGINT, INTERRUPT_GRACE_S), (signal.SIGTERM, STOP_GRACE_S)],
    )
    for r in running:
        r.output.write(note(f"stopped (exit status {r.proc.returncode})"))
        r.output.close()


def run_cells(
    todo: list[Cell],
    out: Path,
    jobs: int,
    argv: Callable[[Cell], list[str]],
    bar: tqdm,
    on_done: Callable[[Cell, int], None],
    stopped: Callable[[], bool],
) -> None:
    """Run `todo` at most `jobs` at a time; on_done(cell, exit status) after each.
    When stopped() turns true, stop the running children and raise SweepInterrupted
    (the children are stopped on any exception too). A second Ctrl-C while they stop
    is only noted: stopping is bounded by the grace periods anyway."""
    pending = deque(todo)
    running: list[Running] = []
    try:
        while (pending or running) and not stopped():
            while pending and len(running) < jobs and not stopped():
                cell = pending.popleft()
                running.append(_start(argv(cell), cell, out / cell.name))
            for r in [r for r in running if r.proc.poll() is not None]:
                running.remove(r)
                r.output.close()
                rc = r.proc.returncode
                write_marker(out / r.cell.name, rc, time.monotonic() - r.t0)
                on_done(r.cell, rc)
                bar.update(1)
            time.sleep(POLL_S)
        left = bool(pending or running)
    finally:
        _stop(running)
    if left:
        raise SweepInterrupted


# ---------------------------------------------------------------------------- command


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "scenario", type=Path, nargs="?", help=f"{SCENARIO_HELP} (not with --report-only)"
    )
    parser.add_argument("--out", type=Path, required=True, help="sweep directory")
    parser.add_argument(
        "--set",
        dest="axes",
        action="append",
        default=[],
        metavar="KEY=V1,V2,...",
        help="a swept scenario key (TOML values, split on top-level commas); "
        "one value is a fixed override (repeatable)",
    )
    parser.add_argument(
        "--seeds", type=int, default=1, metavar="N", help="seeds per grid point (1)"
    )
    parser.add_argument(
        "--seed-base",
        type=int,
        metavar="S",
        help="first seed; seeds are S .. S+N-1 (default: the scenario's seed)",
    )
    parser.add_argument(
        "--engine", choices=ENGINES, default="inproc", help="how each run's robots run (inproc)"
    )
    parser.add_argument(
        "--jobs",
        type=int,
        metavar="N",
        help="runs at once (default: the number of CPUs with --engine inproc, 1 with "
        "--engine processes, whose every run already starts a process per robot)",
    )
    parser.add_argument(
        "--record-every", type=int, default=10, metavar="N", help="keep every N-th tick (10)"
    )
    parser.add_argument(
        "--report-only",
        action="store_true",
        help="only rewrite summary.csv and report.md from the cells in --out",
    )
    add_allow_unstable(parser)


def main(args: argparse.Namespace) -> int:
    # Lazily, and only this way round (report imports nothing of the sweep): matplotlib
    # and scipy.stats load only when there is something to report.
    from fluidswarm.orchestrator.lab import report

    out: Path = args.out
    if args.report_only:
        if not (out / SWEEP_JSON).is_file():
            raise ScenarioError(f"{out}: no {SWEEP_JSON} (not a sweep directory)")
        paths = report.build(out)
        print(report_note(paths))
        return 0
    if args.scenario is None:
        raise ScenarioError("a scenario file is required (or --report-only)")
    if args.seeds < 1:
        raise ScenarioError(f"--seeds must be >= 1, got {args.seeds}")
    if args.record_every < 1:
        raise ScenarioError(f"--record-every must be >= 1, got {args.record_every}")
    jobs = args.jobs if args.jobs is not None else default_jobs(args.engine)
    if jobs < 1:
        raise ScenarioError(f"--jobs must be >= 1, got {jobs}")

    scenario = find_scenario(args.scenario).resolve()  # a shipped one by name, too
    axes = parse_axes(args.axes)
    # The scenario's name and seed (the first value of each axis, as a sample).
    base = load_scenario(
        scenario,
        {a.key: a.values[0] for a in axes},
        blame={a.key: f"--set {a.key}={','.join(a.raw)}" for a in axes},
        check_cfl=not args.allow_unstable,
    )
    if (problem := cfl_problem(base)) is not None:
        print(f"fluidswarm sweep: warning: {problem} (--allow-unstable)", file=sys.stderr)
    seed_base = args.seed_base if args.seed_base is not None else base.seed
    cells = expand(axes, seed_list(seed_base, args.seeds))
    check = not args.allow_unstable
    expected = {c.name: resolved_toml(scenario, c, check) for c in cells}  # fails before any run

    out.mkdir(parents=True, exist_ok=True)
    write_json(out / SWEEP_JSON, sweep_description(args, base.name, axes, seed_base, cells, jobs))
    done = {c.name for c in cells if cell_done(out / c.name, expected[c.name], args.record_every)}
    todo = [c for c in cells if c.name not in done]
    for c in todo:  # a partial, failed or stale record is redone from scratch
        shutil.rmtree(out / c.name, ignore_errors=True)
    print(
        f"sweep {base.name}: {len(cells)} runs, {len(done)} already complete, "
        f"{len(todo)} to run, {min(jobs, max(len(todo), 1))} at once -> {out}",
        file=sys.stderr,
    )

    failed: list[str] = []

    def on_done(cell: Cell, rc: int) -> None:
        if rc == 0 and cell_done(out / cell.name, expected[cell.name], args.record_every):
            return
        failed.append(cell.name)
        why = f"exit status {rc}" if rc != 0 else "exit status 0 but no complete record"
        log = out / cell.name / CELL_OUTPUT
        with open(log, "ab") as f:
            f.write(note(why))
        tqdm.write(f"run {cell.name} failed ({why}): see {log}", file=sys.stderr)

    def argv(cell: Cell) -> list[str]:
        return cell_argv(scenario, cell, out / cell.name, args)

    bar = tqdm(total=len(cells), initial=len(done), unit="run", desc="sweep", smoothing=0.1)
    try:
        with stop_requests() as stopped, bar:
            run_cells(todo, out, jobs, argv, bar, on_done, stopped)
    except SweepInterrupted:
        finished = sum(cell_done(out / c.name, expected[c.name], args.record_every) for c in cells)
        print(
            f"fluidswarm sweep: interrupted; {finished} of {len(cells)} runs are complete and "
            f"kept. Run the same command again to resume ({shlex.quote(str(out))}).",
            file=sys.stderr,
        )
        return 130
    paths = report.build(out)
    print(
        f"sweep {base.name}: {len(cells) - len(failed)} of {len(cells)} runs complete, "
        f"{len(failed)} failed",
        file=sys.stderr,
    )
    print(report_note(paths))
    return 1 if failed else 0


def default_jobs(engine: str) -> int:
    if engine == "processes":
        return 1
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def sweep_description(
    args: argparse.Namespace,
    scenario_name: str,
    axes: list[Axis],
    seed_base: int,
    cells: list[Cell],
    jobs: int,
) -> dict[str, Any]:
    """DIR/sweep.json: what orchestrator.lab.report needs to read the cells back."""

    def axis(a: Axis) -> dict[str, Any]:
        return {
            "key": a.key,
            "values": [_jsonable(v, lbl) for v, lbl in zip(a.values, a.labels, strict=True)],
            "labels": list(a.labels),
            "raw": list(a.raw),
        }

    return {
        "command": shlex.join(["fluidswarm", *sys.argv[1:]]),
        "scenario": str(args.scenario),
        "scenario_name": scenario_name,
        "engine": args.engine,
        "jobs": jobs,
        "record_every": args.record_every,
        "seed_base": seed_base,
        "seeds": seed_list(seed_base, args.seeds),
        "axes": [axis(a) for a in axes if a.swept],
        "fixed": [axis(a) for a in axes if not a.swept],
        "cells": [
            {
                "name": c.name,
                "params": dict(c.params),
                "index": list(c.index),
                "seed": c.seed,
                "overrides": list(c.overrides),
            }
            for c in cells
        ],
    }


def _jsonable(value: Any, label: str) -> Any:
    """A value as JSON, or its label where JSON has no such type (TOML dates)."""
    try:
        json.dumps(value, allow_nan=False)
    except (TypeError, ValueError):
        return label
    return value


def report_note(paths: dict[str, Path]) -> str:
    return "\n".join(f"  {k:10s} {p}" for k, p in paths.items())
