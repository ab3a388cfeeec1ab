"""The figures of a sweep's report (figures/*.png, docs/sweeps.md): each plotted metric
against each swept axis (mean over seeds with its confidence interval), and its mean on
the grid of each pair of axes. Drawn on bare matplotlib Figures (Agg, no pyplot), like a
run record's figures (orchestrator.lab.figures), which draw one run, not a grid.
"""

from __future__ import annotations

import itertools
import math
import textwrap
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib import colormaps
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from fluidswarm.orchestrator.lab.report_metrics import Plotted
from fluidswarm.orchestrator.lab.seed_statistics import (
    CONFIDENCE,
    is_count,
    mean_ci,
    metric_value,
    number,
)
from fluidswarm.orchestrator.lab.sweep_runs import Run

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
MAX_LINES = 6  # more combinations of the other axes than this: pool them in one line
PANEL_INCHES = (3.7, 2.9)  # width, height of one panel (inches)
DPI = 100  # pixels per inch of the PNGs


def _title(metric: Plotted) -> str:
    """A panel's title: what the metric means, then its key and unit."""
    what = f"{metric.key}, {metric.unit}" if metric.unit else metric.key
    return f"{_wrapped(metric.meaning, 48)}\n({what})" if metric.meaning else what


def _numeric_axis(axis: dict[str, Any]) -> bool:
    """Whether every value of a swept axis is a number (it is then plotted to scale)."""
    return all(number(v) is not None for v in axis["values"])


def _order(axis: dict[str, Any]) -> list[int]:
    """Value indices in plotting order: by value on a numeric axis, else as given."""
    idx = list(range(len(axis["values"])))
    return sorted(idx, key=lambda i: axis["values"][i]) if _numeric_axis(axis) else idx


def _wrapped(label: str, width: int = 24) -> str:
    """A value label as a tick label: whole (values may differ only at the end), wrapped."""
    return textwrap.fill(label, width, break_on_hyphens=False)


def _panels(n: int) -> tuple[Figure, list[Any]]:
    """A figure of n panels, at most three across (PANEL_INCHES each), and its axes."""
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
        count = is_count(runs, key) if metric.count is None else metric.count
        if all(metric_value(r, key) is None for r in runs):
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
                m, h, _ = mean_ci([metric_value(r, key) for r in sel])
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
                grid[row, col] = mean_ci([metric_value(r, key) for r in sel])[0]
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
    """Say on a panel that the metric has no value to draw."""
    ax.text(0.5, 0.5, "null in every run", transform=ax.transAxes, ha="center", va="center")
