"""The summary and report of a sweep directory (docs/sweeps.md), as laid out by
orchestrator.lab.layout; nothing here depends on how the sweep ran the cells.

    summary.csv   one row per complete run, in grid order: the swept keys, seed, then
                  every scalar metric of its metrics.json (nested tables flattened to
                  dotted columns, lists left out), wall-clock metrics excluded
    timing.csv    the same rows with the wall-clock numbers only
    report.md     the controller; figures (figures/*.png) and a table of means of the
                  controller's headline metrics and a few general ones (`plotted`), the
                  runs that did not converge (band metrics only), the cells that failed

summary.csv is a function of the runs' metrics.json files only: floats are written as
Python's shortest round-trip repr, None as an empty field, booleans as true/false, so
the same runs give the same bytes. Figures are drawn on bare matplotlib Figures (Agg,
no pyplot), like orchestrator.lab.figures.
"""

from __future__ import annotations

import csv
import io
import itertools
import math
import textwrap
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from matplotlib import colormaps
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator
from scipy import stats

from fluidswarm.common.band import CONVERGED_FRACTION
from fluidswarm.orchestrator.lab.layout import (
    CELL_OUTPUT,
    FIGURES_DIR,
    REPORT_MD,
    SUMMARY_CSV,
    TIMING_CSV,
    controller_entry,
    heatmap_name,
    last_output_line,
    load_sweep,
    metric_figure_name,
    read_cell,
)
from fluidswarm.orchestrator.lab.metrics import BY_KEY, METRICS
from fluidswarm.orchestrator.lab.record import SCENARIO_TOML

TIMING_KEYS = tuple(m.key for m in METRICS if m.wall_clock)
"""The wall-clock metrics (they differ between equal runs): timing.csv, not summary.csv."""


class Plotted(NamedTuple):
    """A plotted metric: its key in metrics.json, its unit, what it means (a
    controller's `headline` entry, or one of GENERAL) and whether it is a whole number
    (None: not declared, judged from the runs' values)."""

    key: str
    unit: str = ""
    meaning: str = ""
    count: bool | None = None


GENERAL = tuple(
    Plotted(m.key, m.unit, m.title, m.count)
    for m in sorted((m for m in METRICS if m.plotted is not None), key=lambda m: m.plotted)
)
"""The general metrics of every run (lab/metrics.py METRICS, `plotted`) plotted and
tabulated after the controller's headline; one that is null in every run (polarisation
where no robot moves) is left out."""
KEY_UNITS = {
    "network.loss": "probability",
    "network.latency": "ticks",
    "network.jitter": "ticks",
    "network.latency_ms": "ms",
    "network.jitter_ms": "ms",
    "network.max_beacon_age": "ticks",
    "failure.fraction": "fraction of robots",
    "failure.at": "s",
    "sensing.position_noise": "m",
    "sensing.velocity_noise": "m/s",
    "sensing.range": "m",
    "swarm.radius": "m",
    "swarm.count": "robots",
    "control.period": "s",
    "control.comm_range": "m",
    "time.dt": "s",
    "seed": "",
}
"""Units of the keys a study sweeps most (docs/scenarios.md); others are shown bare."""
TICK_KEYS = ("network.latency", "network.jitter", "network.max_beacon_age")
"""Swept in ticks: also shown in ms (x dt) on a second axis."""
CONFIDENCE = 0.95
MAX_LINES = 6  # more combinations of the other axes than this: pool them in one line
PANEL_INCHES = (3.7, 2.9)
DPI = 100


@dataclass(frozen=True)
class Run:
    """One cell of the grid as found on disk. `metrics` is None unless complete."""

    name: str
    params: dict[str, str]  # swept key -> value label
    index: tuple[int, ...]
    seed: int
    metrics: dict[str, Any] | None
    state: str  # "complete", or why not: "missing", "failed (exit 1)", ...
    seconds: float | None  # the child's wall time, from sweep_cell.json

    @property
    def complete(self) -> bool:
        return self.metrics is not None


def load_runs(out: Path, sweep: dict[str, Any]) -> list[Run]:
    """Every cell of sweep.json, in grid order, with its metrics if it completed."""
    runs = []
    for c in sweep["cells"]:
        cell = read_cell(Path(out) / c["name"])
        record = cell.state or "absent"
        if cell.complete:
            what = "complete"
        elif not cell.exists:
            what = "not run"
        elif cell.marker is None:
            what = f"stopped (record {record})"
        else:
            what = f"failed (exit {cell.exit_status}, record {record})"
        metrics = cell.metrics if cell.complete else None
        runs.append(
            Run(
                c["name"],
                dict(c["params"]),
                tuple(c["index"]),
                c["seed"],
                metrics,
                what,
                cell.seconds,
            )
        )
    return runs


# ---------------------------------------------------------------------- summary.csv


def flatten(metrics: dict[str, Any]) -> tuple[dict[str, Any], list[str]]:
    """Scalar metrics with nested tables as dotted keys
    ({"pass_side_fractions": {"left": ..}} -> "pass_side_fractions.left"), and the keys
    of the lists left out (per-robot or per-edge lists have no fixed column set)."""
    scalars: dict[str, Any] = {}
    skipped: list[str] = []

    def walk(obj: dict[str, Any], prefix: str) -> None:
        for k, v in obj.items():
            key = f"{prefix}{k}"
            if isinstance(v, dict):
                walk(v, key + ".")
            elif isinstance(v, list):
                skipped.append(key)
            else:
                scalars[key] = v

    walk(metrics, "")
    return scalars, skipped


def csv_text(value: Any) -> str:
    """A field of summary.csv: deterministic for equal values."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def summary_table(
    sweep: dict[str, Any], runs: list[Run]
) -> tuple[list[str], list[list[str]], list[str]]:
    """(header, rows, skipped non-scalar metric keys) of summary.csv. Metric columns are
    the union over the runs, in the order they first appear (grid order)."""
    keys = [a["key"] for a in sweep["axes"]]
    flat = [flatten(r.metrics) for r in runs if r.metrics is not None]
    columns: dict[str, None] = {}
    skipped: dict[str, None] = {}
    for scalars, lists in flat:
        columns.update((k, None) for k in scalars if k not in TIMING_KEYS)
        skipped.update((k, None) for k in lists)
    metric_cols = [k for k in columns if k not in skipped]
    done = [r for r in runs if r.complete]
    rows = [
        [r.params[k] for k in keys]
        + [str(r.seed)]
        + [csv_text(scalars.get(k)) for k in metric_cols]
        for r, (scalars, _) in zip(done, flat, strict=True)
    ]
    return [*keys, "seed", *metric_cols], rows, list(skipped)


def timing_table(sweep: dict[str, Any], runs: list[Run]) -> tuple[list[str], list[list[str]]]:
    keys = [a["key"] for a in sweep["axes"]]
    rows = [
        [r.params[k] for k in keys]
        + [str(r.seed)]
        + [csv_text((r.metrics or {}).get(k)) for k in TIMING_KEYS]
        + [csv_text(r.seconds)]
        for r in runs
        if r.complete
    ]
    return [*keys, "seed", *TIMING_KEYS, "run_seconds"], rows


def write_csv(path: Path, header: list[str], rows: list[list[str]]) -> None:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    writer.writerows(rows)
    path.write_text(buf.getvalue(), encoding="utf-8")


# ----------------------------------------------------------------------- statistics


def mean_ci(values: list[float], confidence: float = CONFIDENCE) -> tuple[float, float, int]:
    """Mean, half-width of the Student-t confidence interval of the mean, and n, over
    the finite values; the half-width is NaN with fewer than two (no spread to use)."""
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    n = len(v)
    if n == 0:
        return math.nan, math.nan, 0
    mean = float(v.mean())
    if n < 2:
        return mean, math.nan, 1
    t = float(stats.t.ppf(0.5 + confidence / 2.0, n - 1))
    return mean, t * float(v.std(ddof=1)) / math.sqrt(n), n


def _number(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    return float(value)


def _metric(run: Run, key: str) -> float | None:
    """A run's metric as a number; true/false as 1/0 (its mean: the share of runs)."""
    value = None if run.metrics is None else run.metrics.get(key)
    return float(value) if isinstance(value, bool) else _number(value)


def _is_count(runs: list[Run], key: str) -> bool:
    """Whether the metric is a whole number in every run that has it (an integer axis)."""
    values = [r.metrics.get(key) for r in runs if r.metrics is not None]
    values = [v for v in values if v is not None]
    return bool(values) and all(type(v) is int for v in values)


# ----------------------------------------------------------------- what is plotted


def controllers(out: Path, sweep: dict[str, Any], runs: list[Run]) -> list[dict[str, Any]]:
    """The controllers the sweep's cells run (layout.controller_entry and "cells", the
    number of cells running it), as sweep.json lists them; for a sweep.json from before
    they were recorded, the controller of the first complete cell's scenario.toml (all
    its cells ran the same one then). Empty if it cannot be found."""
    if "controllers" in sweep:
        return list(sweep["controllers"])
    for r in runs:
        if r.complete:
            from fluidswarm.orchestrator import loading  # the controller classes

            try:
                cls = loading.controller_of(loading.load(out / r.name / SCENARIO_TOML))
            except (ValueError, OSError):  # ScenarioError, ControllerLoadError
                return []
            return [controller_entry(cls) | {"cells": len(runs)}]
    return []


def plotted(runs: list[Run], found: list[dict[str, Any]]) -> list[Plotted]:
    """What the figures and the table of means show: the headline metrics of the
    controllers `found` (several when the controller is swept: each key once, in order),
    then the GENERAL metrics that are not among them and not null in every complete run."""
    metrics: dict[str, Plotted] = {}
    for c in found:
        for key, unit, meaning in c["headline"]:
            declared = BY_KEY[key].count if key in BY_KEY else None
            metrics.setdefault(key, Plotted(key, unit, meaning, declared))
    done = [r for r in runs if r.complete]
    for m in GENERAL:
        if m.key not in metrics and any(_metric(r, m.key) is not None for r in done):
            metrics[m.key] = m
    return list(metrics.values())


def _title(metric: Plotted) -> str:
    """A panel's title: what the metric means, then its key and unit."""
    what = f"{metric.key}, {metric.unit}" if metric.unit else metric.key
    return f"{_wrapped(metric.meaning, 48)}\n({what})" if metric.meaning else what


def _numeric_axis(axis: dict[str, Any]) -> bool:
    return all(_number(v) is not None for v in axis["values"])


def _order(axis: dict[str, Any]) -> list[int]:
    """Value indices in plotting order: by value on a numeric axis, else as given."""
    idx = list(range(len(axis["values"])))
    return sorted(idx, key=lambda i: axis["values"][i]) if _numeric_axis(axis) else idx


def _wrapped(label: str, width: int = 24) -> str:
    """A value label as a tick label: whole (values may differ only at the end), wrapped."""
    return textwrap.fill(label, width, break_on_hyphens=False)


# -------------------------------------------------------------------------- figures


def _panels(n: int) -> tuple[Figure, list[Any]]:
    cols = min(3, n)
    rows = -(-n // cols)
    fig = Figure(figsize=(PANEL_INCHES[0] * cols, PANEL_INCHES[1] * rows), layout="constrained")
    axs = fig.subplots(rows, cols, squeeze=False).ravel().tolist()
    for ax in axs[n:]:
        ax.set_visible(False)
    return fig, axs[:n]


def metric_figure(
    path: Path, sweep: dict[str, Any], runs: list[Run], which: int, metrics: list[Plotted]
) -> tuple[Path, bool]:
    """`metrics` against swept axis `which`: mean over seeds and its 95 % interval, one
    series per combination of the other axes' values, or (more than MAX_LINES of them)
    one line pooling them all. Returns (path, pooled)."""
    axes = sweep["axes"]
    axis = axes[which]
    others = [j for j in range(len(axes)) if j != which]
    combos = list(itertools.product(*(range(len(axes[j]["values"])) for j in others)))
    pooled = len(combos) > MAX_LINES
    groups: list[tuple[str, Any]] = []
    if pooled:
        groups = [(f"mean over {', '.join(axes[j]['key'] for j in others)}", None)]
    else:
        for combo in combos:
            label = ", ".join(
                f"{axes[j]['key']}={axes[j]['labels'][i]}"
                for j, i in zip(others, combo, strict=True)
            )
            groups.append((label, combo))
    order = _order(axis)
    numeric = _numeric_axis(axis)
    xs = [float(axis["values"][i]) for i in order] if numeric else list(range(len(order)))
    dt = _dt(runs)
    fig, panels = _panels(len(metrics))
    for ax, metric in zip(panels, metrics, strict=True):
        key = metric.key
        count = _is_count(runs, key) if metric.count is None else metric.count
        if all(_metric(r, key) is None for r in runs):
            _no_values(ax)
        spread_seen: list[float] = []
        drawn: list[float] = []
        for label, combo in groups:
            mean, half = [], []
            for i in order:
                sel = [
                    r
                    for r in runs
                    if r.complete
                    and r.index[which] == i
                    and (combo is None or tuple(r.index[j] for j in others) == combo)
                ]
                m, h, _ = mean_ci([_metric(r, key) for r in sel])
                mean.append(m)
                half.append(h)
            mu, hw = np.asarray(mean), np.asarray(half)
            # Markers and their bands, no lines: a line would draw a trend across a jump
            # (the latency cliff) that no run has.
            ax.errorbar(xs, mu, yerr=np.nan_to_num(hw), fmt="o", ms=3.5, capsize=3, elinewidth=1,
                        label=label or None)  # fmt: skip
            spread_seen += [h for h in hw.tolist() if math.isfinite(h)]
            drawn += [m for m in mu.tolist() if math.isfinite(m)]
        ax.set_title(_title(metric), fontsize=8)
        ax.set_xlabel(_axis_label(axis), fontsize=8)
        ax.tick_params(labelsize=7)
        if not numeric:
            ax.set_xticks(xs, [_wrapped(axis["labels"][i]) for i in order], fontsize=6)
        elif axis["key"] in TICK_KEYS and dt is not None:
            ms = dt * 1000.0
            top = ax.secondary_xaxis(
                "top", functions=(lambda k, ms=ms: k * ms, lambda v, ms=ms: v / ms)
            )
            top.set_xlabel("ms", fontsize=7)
            top.tick_params(labelsize=6)
        if count:
            ax.yaxis.set_major_locator(MaxNLocator(integer=True))
        _constant_note(ax, drawn, spread_seen, count)
        ax.grid(alpha=0.3)
    if any(label for label, _ in groups):
        handles, labels = panels[0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="outside lower center", ncols=2, fontsize=7)
    fig.suptitle(
        f"against {_axis_label(axis)}: mean over {_seeds(runs)}, "
        f"{CONFIDENCE:.0%} Student-t interval",
        fontsize=10,
    )
    fig.savefig(path, dpi=DPI)
    return path, pooled


def _axis_label(axis: dict[str, Any]) -> str:
    """A swept key with its unit: a controller parameter's own (sweep.json), else
    KEY_UNITS'."""
    key = axis["key"]
    unit = axis.get("unit") or KEY_UNITS.get(key)
    return f"{key} ({unit})" if unit else key


def _dt(runs: list[Run]) -> float | None:
    """The tick (s) of the runs, from a complete run's duration and ticks."""
    for r in runs:
        if r.complete and r.metrics and r.metrics.get("ticks"):
            return float(r.metrics["duration"]) / float(r.metrics["ticks"])
    return None


def _seeds(runs: list[Run]) -> str:
    """How many seeds each point is over ("4 seeds", or "2-4 seeds" where runs failed)."""
    per: dict[tuple[int, ...], int] = {}
    for r in runs:
        if r.complete:
            per[r.index] = per.get(r.index, 0) + 1
    if not per:
        return "no seeds"
    lo, hi = min(per.values()), max(per.values())
    n = f"{lo}" if lo == hi else f"{lo}-{hi}"
    return f"{n} seed{'s' if hi > 1 else ''} per point"


def _constant_note(ax: Any, values: list[float], spread: list[float], count: bool) -> None:
    """A series that does not change is shown as one, not blown up to fill the panel,
    and a band of width 0 is said (it cannot be seen)."""
    notes = []
    if values and max(values) - min(values) <= 1e-12 * max(1.0, abs(values[0])):
        v = values[0]
        pad = 1.0 if count else max(0.1 * abs(v), 0.05)
        ax.set_ylim(v - pad, v + pad)
        notes.append("the same at every point")
    if spread and max(spread) == 0.0:
        notes.append("no spread over seeds")
    if notes:
        ax.text(0.5, 0.04, "; ".join(notes), transform=ax.transAxes, ha="center",
                va="bottom", fontsize=6, color="0.35")  # fmt: skip


def heatmap_figure(
    path: Path, sweep: dict[str, Any], runs: list[Run], a: int, b: int, metrics: list[Plotted]
) -> Path:
    """`metrics`' mean over seeds (and over any other axes) on the (a, b) grid."""
    axes = sweep["axes"]
    ax_a, ax_b = axes[a], axes[b]
    oa, ob = _order(ax_a), _order(ax_b)
    cmap = colormaps["viridis"].with_extremes(bad="0.85")  # a copy: grey for no run
    fig, panels = _panels(len(metrics))
    for ax, metric in zip(panels, metrics, strict=True):
        key = metric.key
        grid = np.full((len(ob), len(oa)), np.nan)
        for row, j in enumerate(ob):
            for col, i in enumerate(oa):
                sel = [r for r in runs if r.complete and r.index[a] == i and r.index[b] == j]
                grid[row, col] = mean_ci([_metric(r, key) for r in sel])[0]
        image = ax.imshow(np.ma.masked_invalid(grid), origin="lower", aspect="auto", cmap=cmap)
        fig.colorbar(image, ax=ax, shrink=0.85).ax.tick_params(labelsize=7)
        if not np.isfinite(grid).any():
            _no_values(ax)
        for row, col in itertools.product(range(len(ob)), range(len(oa))):
            value = grid[row, col]
            if math.isfinite(value):
                dark = float(image.norm(value)) < 0.5  # the lower half of viridis is dark
                colour = "white" if dark else "black"
                ax.text(col, row, f"{value:.3g}", ha="center", va="center", fontsize=6, c=colour)
        ax.set_xticks(range(len(oa)), [_wrapped(ax_a["labels"][i], 14) for i in oa], fontsize=6)
        ax.set_yticks(range(len(ob)), [_wrapped(ax_b["labels"][j], 14) for j in ob], fontsize=6)
        ax.set_xlabel(_axis_label(ax_a), fontsize=8)
        ax.set_ylabel(_axis_label(ax_b), fontsize=8)
        ax.tick_params(labelsize=7)
        ax.set_title(_title(metric), fontsize=8)
    fig.suptitle(
        f"mean over {_seeds(runs)}: {_axis_label(ax_b)} against {_axis_label(ax_a)}",
        fontsize=10,
    )
    fig.savefig(path, dpi=DPI)
    return path


def _no_values(ax: Any) -> None:
    ax.text(0.5, 0.5, "null in every run", transform=ax.transAxes, ha="center", va="center")


# ------------------------------------------------------------------------ report.md


def not_converged(run: Run) -> bool:
    """in_band_fraction < 0.95 at the end, or t95 null (never 95 % in band): the band
    metrics of the sph controller (docs/metrics.md)."""
    frac = _metric(run, "in_band_fraction")
    return frac is None or frac < CONVERGED_FRACTION or _metric(run, "t95") is None


def _fmt(value: float | None) -> str:
    if value is None or not math.isfinite(value):
        return "-"
    return f"{value:.4g}"


def _fmt_ci(mean: float, half: float) -> str:
    """`mean ± half`; a half-width that is rounding noise on equal values shows as 0."""
    if not math.isfinite(half):
        return _fmt(mean)
    if half <= 1e-12 * max(abs(mean), 1e-300):
        half = 0.0
    return f"{_fmt(mean)} ± {_fmt(half)}"


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    esc = [[c.replace("|", "\\|") for c in row] for row in [header, *rows]]
    out = ["| " + " | ".join(esc[0]) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(row) + " |" for row in esc[1:]]
    return out


def report_text(
    sweep: dict[str, Any],
    runs: list[Run],
    skipped: list[str],
    figures: list[tuple[str, Path, bool]],
    heatmaps: list[tuple[str, Path]],
    out: Path,
    found: list[dict[str, Any]],
    metrics: list[Plotted],
) -> str:
    axes = sweep["axes"]
    keys = [a["key"] for a in axes]
    shown = [m.key for m in metrics]
    done = [r for r in runs if r.complete]
    broken = [r for r in runs if not r.complete]
    lines = [
        f"# Sweep report: {sweep['scenario_name']}",
        "",
        f"Command: `{sweep['command']}`",
        "",
        f"- scenario: `{sweep['scenario']}`, engine `{sweep['engine']}`, "
        f"record every {sweep['record_every']} ticks",
        _controller_line(found),
    ]
    for a in axes:
        lines.append(f"- swept `{a['key']}`: {', '.join(f'`{v}`' for v in a['labels'])}")
    for a in sweep["fixed"]:
        lines.append(f"- fixed `{a['key']}` = `{a['labels'][0]}`")
    seeds = sweep["seeds"]
    head = [entry[0] for c in found for entry in c["headline"]]
    general = [k for k in shown if k not in head]
    whose = "controller's" if len(found) <= 1 else "controllers'"
    lines += [
        f"- seeds: {seeds[0]} .. {seeds[-1]} ({len(seeds)} per grid point)",
        f"- runs: {len(runs)}; {len(done)} complete, {len(broken)} failed or not run",
        "",
        f"The figures and the table of means show the {whose} headline metrics ("
        + (", ".join(f"`{k}`" for k in shown if k in head) or "none declared")
        + ")"
        + (f" and the general {', '.join(f'`{k}`' for k in general)}" if general else "")
        + " (docs/metrics.md).",
        "",
        f"`{SUMMARY_CSV}` has one row per complete run in grid order: the swept keys, "
        "`seed`, then every scalar metric of the run's metrics.json (docs/metrics.md), nested "
        f"tables as dotted columns; `{TIMING_CSV}` has the wall-clock numbers "
        f"({', '.join(TIMING_KEYS)}, run_seconds), left out of the summary so that the same "
        "runs give the same file.",
    ]
    if skipped:
        lines.append(f"Lists not in the summary: {', '.join(f'`{k}`' for k in skipped)}.")
    lines += ["", "## Metrics against each swept parameter", ""]
    if figures:
        t95 = (
            ": `t95` is averaged over the runs that reached 95 % in band only (see the table "
            "of runs that did not converge)"
            if "t95" in shown
            else ""
        )
        lines.append(
            f"Each point is the mean over the seeds of a cell, its error bar the "
            f"{CONFIDENCE:.0%} confidence interval (mean ± t(0.975, n-1) s/√n, Student t, "
            "s the sample standard deviation; no bar where n < 2). Runs whose metric is "
            f"null are left out of that metric's mean{t95}. With "
            "other swept axes, each combination of their values is its own series, unless "
            f"there are more than {MAX_LINES} combinations: then one series pools them (its "
            "bars then also span the other axes)."
        )
        lines.append("")
        for key, path, pooled in figures:
            how = " (other axes pooled)" if pooled else ""
            lines += [f"![{key}{how}]({path.relative_to(out)})", ""]
    else:
        lines += ["No swept parameter: see the table of means.", ""]
    if heatmaps:
        lines += [
            "## Heatmaps",
            "",
            "Mean over seeds"
            + (", and over the other swept axes," if len(axes) > 2 else "")
            + " of each metric on the grid of two swept parameters (grey: no complete run).",
            "",
        ]
        for title, path in heatmaps:
            lines += [f"![{title}]({path.relative_to(out)})", ""]
    lines += ["## Means over seeds", ""]
    mean_rows = []
    for combo in itertools.product(*(range(len(a["values"])) for a in axes)):
        sel = [r for r in done if r.index == combo]
        row = [a["labels"][i] for a, i in zip(axes, combo, strict=True)] + [str(len(sel))]
        for key in shown:
            m, h, _ = mean_ci([_metric(r, key) for r in sel])
            row.append(_fmt_ci(m, h))
        mean_rows.append(row)
    lines += _table([*keys, "runs", *shown], mean_rows)
    banded = [r for r in done if r.metrics is not None and "in_band_fraction" in r.metrics]
    if banded:  # the sph controller's band metrics
        lines += [
            "",
            "## Runs that did not converge",
            "",
            f"Complete runs with in_band_fraction < {CONVERGED_FRACTION} at the end or t95 "
            "null (never that share in band).",
            "",
        ]
        bad = [r for r in banded if not_converged(r)]
        if bad:
            lines += _table(
                ["run", "in_band_fraction", "t95", "final_components"],
                [
                    [
                        f"`{r.name}`",
                        _fmt(_metric(r, "in_band_fraction")),
                        _fmt(_metric(r, "t95")),
                        _fmt(_metric(r, "final_components")),
                    ]
                    for r in bad
                ],
            )
        else:
            lines.append("None.")
    lines += ["", "## Cells that failed to run", ""]
    if broken:
        lines += _table(
            ["run", "state", "last output line"],
            [[f"`{r.name}`", r.state, _last_line(out / r.name)] for r in broken],
        )
        lines += ["", f"Each cell's output is in its `{CELL_OUTPUT}`."]
    else:
        lines.append("None.")
    return "\n".join(lines) + "\n"


def _controller_line(found: list[dict[str, Any]]) -> str:
    """The report's line naming the controller (several: each with its cells)."""
    if not found:
        return "- controller: not found (no complete cell to read it from)"
    if len(found) == 1:
        return f"- controller: `{found[0]['name']}`"
    each = ", ".join(f"`{c['name']}` ({c['cells']} cell{'s' * (c['cells'] != 1)})" for c in found)
    return f"- controllers: {each}"


def _last_line(cell_dir: Path) -> str:
    """The last line of a cell's output (the sweep's own notes passed over), cut short."""
    line = last_output_line(cell_dir)
    return "-" if line is None else f"`{line[:120]}`"


def build(out: Path) -> dict[str, Path]:
    """Write summary.csv, timing.csv, figures/*.png and report.md from the cells of the
    sweep directory `out`; returns their paths (figures as the directory)."""
    out = Path(out)
    sweep = load_sweep(out)
    runs = load_runs(out, sweep)
    header, rows, skipped = summary_table(sweep, runs)
    write_csv(out / SUMMARY_CSV, header, rows)
    write_csv(out / TIMING_CSV, *timing_table(sweep, runs))
    fig_dir = out / FIGURES_DIR
    fig_dir.mkdir(exist_ok=True)
    for old in fig_dir.glob("*.png"):  # figures of a previous grid shape
        old.unlink()
    axes = sweep["axes"]
    found = controllers(out, sweep, runs)
    metrics = plotted(runs, found)
    figures, heatmaps = [], []
    if any(r.complete for r in runs) and metrics:
        for k, a in enumerate(axes):
            name = metric_figure_name(a["key"])
            path, pooled = metric_figure(fig_dir / name, sweep, runs, k, metrics)
            figures.append((a["key"], path, pooled))
        for i, j in itertools.combinations(range(len(axes)), 2):
            name = heatmap_name(axes[i]["key"], axes[j]["key"])
            title = f"{axes[j]['key']} against {axes[i]['key']}"
            heatmaps.append((title, heatmap_figure(fig_dir / name, sweep, runs, i, j, metrics)))
    text = report_text(sweep, runs, skipped, figures, heatmaps, out, found, metrics)
    (out / REPORT_MD).write_text(text, encoding="utf-8")
    return {
        "summary": out / SUMMARY_CSV,
        "timing": out / TIMING_CSV,
        "report": out / REPORT_MD,
        "figures": fig_dir,
    }
