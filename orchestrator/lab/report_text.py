"""The text of a sweep's report.md (docs/sweeps.md), one function per section: what ran
and what is shown, the figures against each swept parameter, the heatmaps, the means
over seeds, the runs that did not converge (the sph controller's band metrics) and the
cells that failed. Numbers are shown to 4 significant digits, a mean with its
confidence interval's half-width.
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path
from typing import Any

from fluidswarm.common.band import CONVERGED_FRACTION
from fluidswarm.orchestrator.lab.layout import (
    CELL_OUTPUT,
    SUMMARY_CSV,
    TIMING_CSV,
    last_output_line,
)
from fluidswarm.orchestrator.lab.report_metrics import Plotted
from fluidswarm.orchestrator.lab.seed_statistics import CONFIDENCE, mean_ci, metric_value
from fluidswarm.orchestrator.lab.summary_csv import TIMING_KEYS
from fluidswarm.orchestrator.lab.sweep_figures import MAX_LINES
from fluidswarm.orchestrator.lab.sweep_runs import Run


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
    """report.md: the sections in order. `skipped`: the list metrics summary.csv left
    out; `figures`: (swept key, path, pooled) per axis; `heatmaps`: (title, path) per
    pair of axes; `found`: the controllers the cells run; `metrics`: what is shown."""
    shown = [m.key for m in metrics]
    done = [r for r in runs if r.complete]
    broken = [r for r in runs if not r.complete]
    lines = what_ran(sweep, runs, skipped, found, shown)
    lines += against_each_parameter(figures, out, shown)
    lines += heatmaps_section(heatmaps, len(sweep["axes"]), out)
    lines += means_over_seeds(sweep["axes"], done, shown)
    lines += runs_not_converged(done)
    lines += cells_that_failed(broken, out)
    return "\n".join(lines) + "\n"


def what_ran(
    sweep: dict[str, Any],
    runs: list[Run],
    skipped: list[str],
    found: list[dict[str, Any]],
    shown: list[str],
) -> list[str]:
    """The title, the command, the scenario, controller, axes and seeds, which metrics
    are shown and what the CSV files hold."""
    done = [r for r in runs if r.complete]
    lines = [
        f"# Sweep report: {sweep['scenario_name']}",
        "",
        f"Command: `{sweep['command']}`",
        "",
        f"- scenario: `{sweep['scenario']}`, engine `{sweep['engine']}`, "
        f"record every {sweep['record_every']} ticks",
        _controller_line(found),
    ]
    for a in sweep["axes"]:
        lines.append(f"- swept `{a['key']}`: {', '.join(f'`{v}`' for v in a['labels'])}")
    for a in sweep["fixed"]:
        lines.append(f"- fixed `{a['key']}` = `{a['labels'][0]}`")
    seeds = sweep["seeds"]
    head = [entry[0] for c in found for entry in c["headline"]]
    general = [k for k in shown if k not in head]
    whose = "controller's" if len(found) <= 1 else "controllers'"
    lines += [
        f"- seeds: {seeds[0]} .. {seeds[-1]} ({len(seeds)} per grid point)",
        f"- runs: {len(runs)}; {len(done)} complete, {len(runs) - len(done)} failed or not run",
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
    return lines


def against_each_parameter(
    figures: list[tuple[str, Path, bool]], out: Path, shown: list[str]
) -> list[str]:
    """The figures of the metrics against each swept parameter, and how to read them."""
    lines = ["", "## Metrics against each swept parameter", ""]
    if not figures:
        return [*lines, "No swept parameter: see the table of means.", ""]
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
    return lines


def heatmaps_section(heatmaps: list[tuple[str, Path]], n_axes: int, out: Path) -> list[str]:
    """The heatmaps of each pair of swept parameters; nothing with fewer than two."""
    if not heatmaps:
        return []
    lines = [
        "## Heatmaps",
        "",
        "Mean over seeds"
        + (", and over the other swept axes," if n_axes > 2 else "")
        + " of each metric on the grid of two swept parameters (grey: no complete run).",
        "",
    ]
    for title, path in heatmaps:
        lines += [f"![{title}]({path.relative_to(out)})", ""]
    return lines


def means_over_seeds(axes: list[dict[str, Any]], done: list[Run], shown: list[str]) -> list[str]:
    """The table of means: one row per grid point, its complete runs and each shown
    metric's mean ± half-width over them."""
    rows = []
    for combo in itertools.product(*(range(len(a["values"])) for a in axes)):
        sel = [r for r in done if r.index == combo]
        row = [a["labels"][i] for a, i in zip(axes, combo, strict=True)] + [str(len(sel))]
        for key in shown:
            m, h, _ = mean_ci([metric_value(r, key) for r in sel])
            row.append(_fmt_ci(m, h))
        rows.append(row)
    return ["## Means over seeds", "", *_table([*(a["key"] for a in axes), "runs", *shown], rows)]


def runs_not_converged(done: list[Run]) -> list[str]:
    """The complete runs that did not converge; nothing unless the runs have the sph
    controller's band metrics."""
    banded = [r for r in done if r.metrics is not None and "in_band_fraction" in r.metrics]
    if not banded:
        return []
    lines = [
        "",
        "## Runs that did not converge",
        "",
        f"Complete runs with in_band_fraction < {CONVERGED_FRACTION} at the end or t95 "
        "null (never that share in band).",
        "",
    ]
    bad = [r for r in banded if not_converged(r)]
    if not bad:
        return [*lines, "None."]
    return lines + _table(
        ["run", "in_band_fraction", "t95", "final_components"],
        [
            [
                f"`{r.name}`",
                _fmt(metric_value(r, "in_band_fraction")),
                _fmt(metric_value(r, "t95")),
                _fmt(metric_value(r, "final_components")),
            ]
            for r in bad
        ],
    )


def cells_that_failed(broken: list[Run], out: Path) -> list[str]:
    """The cells that did not complete, with their state and last line of output."""
    lines = ["", "## Cells that failed to run", ""]
    if not broken:
        return [*lines, "None."]
    lines += _table(
        ["run", "state", "last output line"],
        [[f"`{r.name}`", r.state, _last_line(out / r.name)] for r in broken],
    )
    return [*lines, "", f"Each cell's output is in its `{CELL_OUTPUT}`."]


def not_converged(run: Run) -> bool:
    """in_band_fraction < 0.95 at the end, or t95 null (never 95 % in band): the band
    metrics of the sph controller (docs/metrics.md)."""
    frac = metric_value(run, "in_band_fraction")
    return frac is None or frac < CONVERGED_FRACTION or metric_value(run, "t95") is None


def _fmt(value: float | None) -> str:
    """A number to 4 significant digits; "-" for none (null, NaN, infinite)."""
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
    """A markdown table; a "|" in a cell escaped."""
    esc = [[c.replace("|", "\\|") for c in row] for row in [header, *rows]]
    out = ["| " + " | ".join(esc[0]) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(row) + " |" for row in esc[1:]]
    return out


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
