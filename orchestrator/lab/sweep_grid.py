"""A grid of runs over scenario keys and seeds: `fluidswarm sweep` (docs/sweeps.md; its
command line in orchestrator/commands/sweep.py) runs `run`.

    fluidswarm sweep scenarios/fig3_circle_obstacle.toml \\
        --set network.loss=0,0.1,0.2,0.4 --set network.latency=0,2,5 --seeds 5 --out runs/sw
    fluidswarm sweep --report-only --out runs/sw

Each `--set KEY=V1,V2,...` is one axis (values are TOML, split on top-level commas
only, so `{a=1, b=2}` and `[1, 2]` are one value each; a key may be a controller's
parameter, controller.params.NAME); a `--set` with one value is a fixed override. The
grid is the Cartesian product of the axes (first axis slowest) times the seeds
(seed-base + 0 .. seeds-1, innermost). Every cell's scenario is loaded as its run will
load it (orchestrator.loading: the controller's parameters checked) before any run, and
sweep.json records the controllers the cells run, whose headline the report plots.
Every cell is a normal run
record `DIR/<cell name>/` written by a `fluidswarm run` subprocess, started here
(orchestrator.lab.executors, --jobs) or by the workers of a Dask cluster
(orchestrator.lab.cluster, --cluster); DIR/sweep.json describes the grid and
orchestrator.lab.report writes DIR/summary.csv and DIR/report.md. orchestrator.lab.layout
names the files and says when a cell is done (layout.cell_done); anything else found in
a cell directory is removed and the cell is run again.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import os
import re
import shlex
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tqdm import tqdm

from fluidswarm.common.scenario import (
    Scenario,
    ScenarioError,
    cfl_problem,
    find_scenario,
    parse_override,
)
from fluidswarm.orchestrator import loading
from fluidswarm.orchestrator.engine_factory import EngineSpec
from fluidswarm.orchestrator.lab.executors import (
    LOCAL_CLUSTER,
    Executor,
    Job,
    LocalProcesses,
    SweepInterrupted,
)
from fluidswarm.orchestrator.lab.layout import (
    CELL_OUTPUT,
    SWEEP_JSON,
    cell_done,
    cell_name,
    controller_entry,
    note,
)
from fluidswarm.orchestrator.lab.record import write_json
from fluidswarm.orchestrator.supervision import stop_requests

_BARE = re.compile(r"^[A-Za-z0-9_.+-]+$")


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


def resolved_scenario(scenario: Path, cell: Cell, check_cfl: bool = False) -> Scenario:
    """The cell's scenario as `fluidswarm run` will resolve it, its controller's
    parameters checked (ScenarioError naming the cell, the --set and the key if a value
    is not valid)."""
    overrides = dict(parse_override(o) for o in cell.overrides) | {"seed": cell.seed}
    blame = {parse_override(o)[0]: f"--set {o}" for o in cell.overrides}
    blame["seed"] = f"--seed {cell.seed}"  # as the cell's run gets it (cell_args)
    try:
        return loading.load(scenario, overrides, blame=blame, check_cfl=check_cfl)
    except ScenarioError as err:
        raise ScenarioError(f"cell {cell.name}: {err}") from None


def load_base(scenario: Path, axes: list[Axis], seed_base: int | None, check_cfl: bool) -> Scenario:
    """The scenario with the first value of each axis (its name and seed, as a sample).
    When those values are what is wrong with it (it loads without the swept ones), the
    error names the grid's first cell, as a cell's own check would."""
    try:
        return loading.load(
            scenario,
            {a.key: a.values[0] for a in axes},
            blame={a.key: f"--set {a.key}={','.join(a.raw)}" for a in axes},
            check_cfl=check_cfl,
        )
    except ScenarioError as err:
        if not any(a.swept for a in axes):
            raise
        try:
            seed = loading.load(scenario, {a.key: a.values[0] for a in axes if not a.swept}).seed
        except ScenarioError:
            raise err from None  # wrong without the swept values too: not a cell's fault
        first = expand(axes, [seed if seed_base is None else seed_base])[0]
        raise ScenarioError(f"cell {first.name}: {err}") from None


def controllers_run(
    cells: list[Cell], scenarios: dict[str, Scenario]
) -> tuple[list[dict[str, Any]], dict[str, str]]:
    """The controllers the cells run, in grid order of first appearance (sweep.json's
    "controllers": layout.controller_entry and the number of its cells), and the
    controller of each cell by name."""
    found: dict[str, dict[str, Any]] = {}
    of: dict[str, str] = {}
    for c in cells:
        cls = loading.controller_of(scenarios[c.name])
        entry = found.setdefault(cls.name, controller_entry(cls) | {"cells": 0})
        entry["cells"] += 1
        of[c.name] = cls.name
    return list(found.values()), of


def axis_units(axes: list[Axis], controllers: list[dict[str, Any]]) -> dict[str, str]:
    """The unit of each swept controller.params.NAME: the first of the controllers that
    declares NAME with one (scenario keys' units are the report's KEY_UNITS)."""
    units = {}
    for a in axes:
        head, _, name = a.key.rpartition(".")
        if head != ".".join(loading.PARAMS):
            continue
        unit = next((u for c in controllers if (u := c["param_units"].get(name))), None)
        if unit:
            units[a.key] = unit
    return units


# -------------------------------------------------------------------------- the runs


def cell_args(scenario: Path, cell: Cell, cell_dir: Path, args: argparse.Namespace) -> list[str]:
    """The `fluidswarm` arguments of the cell's run, `run ... --out cell_dir` (the
    executor puts the interpreter of the host that runs it in front)."""
    sets = [x for o in cell.overrides for x in ("--set", o)]
    return [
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
    ]


def open_executor(
    cluster: str | None, jobs: int, shared: list[Path]
) -> contextlib.AbstractContextManager[Executor]:
    """Where the runs run: `jobs` local children, or the Dask cluster `cluster` (its
    workers checked against the files in `shared`). Dask is loaded only for a cluster."""
    if cluster is None:
        return contextlib.nullcontext(LocalProcesses(jobs))
    from fluidswarm.orchestrator.lab import cluster as dask_cluster

    return dask_cluster.opened(cluster, jobs, shared)


# -------------------------------------------------------------------------- the sweep


def build_report(out: Path) -> dict[str, Path]:
    """summary.csv, timing.csv, the figures and report.md of the sweep in `out`."""
    # Lazily, and only this way round (report imports nothing of the sweep): matplotlib
    # and scipy.stats load only when there is something to report, not before the runs
    # (a --cluster that does not answer is said in seconds).
    from fluidswarm.orchestrator.lab import report

    return report.build(out)


def run(args: argparse.Namespace, jobs: int) -> int:
    """The sweep `args` describe (`fluidswarm sweep`, its options checked), `jobs` runs at
    once: the grid loaded and checked before any run, sweep.json, the cells not yet
    complete run, the report written; the exit status (1 if a run failed, 130 if
    interrupted)."""
    out: Path = args.out
    scenario = find_scenario(args.scenario).resolve()  # a shipped one by name, too
    axes = parse_axes(args.axes)
    check = not args.allow_unstable
    base = load_base(scenario, axes, args.seed_base, check)
    if (problem := cfl_problem(base)) is not None:
        print(f"fluidswarm sweep: warning: {problem} (--allow-unstable)", file=sys.stderr)
    seed_base = args.seed_base if args.seed_base is not None else base.seed
    cells = expand(axes, seed_list(seed_base, args.seeds))
    resolved = {c.name: resolved_scenario(scenario, c, check) for c in cells}  # before any run
    expected = {name: scn.to_toml() for name, scn in resolved.items()}
    controllers, controller_of_cell = controllers_run(cells, resolved)

    out.mkdir(parents=True, exist_ok=True)
    description = sweep_description(
        args, base.name, axes, seed_base, cells, jobs, controllers, controller_of_cell
    )
    write_json(out / SWEEP_JSON, description)
    done = {c.name for c in cells if cell_done(out / c.name, expected[c.name], args.record_every)}
    todo = [c for c in cells if c.name not in done]
    root = out.absolute()  # as a cluster's workers see it (a shared file system), not our cwd
    jobs_todo = [
        Job(root / c.name, tuple(cell_args(scenario, c, root / c.name, args))) for c in todo
    ]
    failed: list[str] = []

    def on_done(job: Job, rc: int | None, error: str) -> None:
        bar.update(1)
        if rc == 0 and cell_done(job.cell_dir, expected[job.name], args.record_every):
            return
        failed.append(job.name)
        why = error or (f"exit status {rc}" if rc != 0 else "exit status 0 but no complete record")
        job.cell_dir.mkdir(parents=True, exist_ok=True)  # a task may fail before it starts
        log = job.cell_dir / CELL_OUTPUT
        with open(log, "ab") as f:
            f.write(note(why))
        tqdm.write(f"run {job.name} failed ({why}): see {log}", file=sys.stderr)

    bar = tqdm(total=len(cells), initial=len(done), unit="run", desc="sweep", smoothing=0.1)
    try:
        with (
            stop_requests() as stopped,
            bar,
            open_executor(args.cluster, jobs, [root / SWEEP_JSON, scenario]) as executor,
        ):
            for c in todo:  # a partial, failed or stale record is redone from scratch
                shutil.rmtree(out / c.name, ignore_errors=True)
            where = {None: "", LOCAL_CLUSTER: " on a local Dask cluster"}.get(
                args.cluster, f" on the Dask cluster {args.cluster}"
            )
            tqdm.write(
                f"sweep {base.name}: {len(cells)} runs, {len(done)} already complete, "
                f"{len(todo)} to run, {min(executor.slots, max(len(todo), 1))} at once{where} "
                f"-> {out}",
                file=sys.stderr,
            )
            executor.run(jobs_todo, on_done, stopped)
    except SweepInterrupted:
        finished = sum(cell_done(out / c.name, expected[c.name], args.record_every) for c in cells)
        print(
            f"fluidswarm sweep: interrupted; {finished} of {len(cells)} runs are complete and "
            f"kept. Run the same command again to resume ({shlex.quote(str(out))}).",
            file=sys.stderr,
        )
        return 130
    paths = build_report(out)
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
    controllers: list[dict[str, Any]],
    controller_of_cell: dict[str, str],
) -> dict[str, Any]:
    """DIR/sweep.json: what orchestrator.lab.sweep_runs needs to read the cells back, and
    the controllers they run (controllers_run): what the report plots."""
    units = axis_units(axes, controllers)

    def axis(a: Axis) -> dict[str, Any]:
        return {
            "key": a.key,
            "values": [_jsonable(v, lbl) for v, lbl in zip(a.values, a.labels, strict=True)],
            "labels": list(a.labels),
            "raw": list(a.raw),
        } | ({"unit": units[a.key]} if a.key in units else {})

    given = getattr(args, "_argv", sys.argv[1:])  # as cli.main got them, else this process's
    return {
        "command": shlex.join(["fluidswarm", *given]),
        "scenario": str(args.scenario),
        "scenario_name": scenario_name,
        "engine": args.engine,
        "jobs": jobs if args.cluster in (None, LOCAL_CLUSTER) else None,
        "cluster": args.cluster,
        "record_every": args.record_every,
        "seed_base": seed_base,
        "seeds": seed_list(seed_base, args.seeds),
        "axes": [axis(a) for a in axes if a.swept],
        "fixed": [axis(a) for a in axes if not a.swept],
        "controllers": controllers,
        "cells": [
            {
                "name": c.name,
                "params": dict(c.params),
                "index": list(c.index),
                "seed": c.seed,
                "overrides": list(c.overrides),
                "controller": controller_of_cell[c.name],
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
