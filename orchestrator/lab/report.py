"""The summary and report of a sweep directory (docs/sweeps.md), as laid out by
orchestrator.lab.layout; nothing here depends on how the sweep ran the cells.

    summary.csv   one row per complete run, in grid order (orchestrator.lab.summary_csv)
    timing.csv    the same rows with the wall-clock numbers only
    figures/*.png each shown metric against each swept axis, and on each pair of axes
                  (orchestrator.lab.sweep_figures)
    report.md     the controller; the figures and a table of means of what is shown
                  (orchestrator.lab.report_metrics), the runs that did not converge
                  (band metrics only), the cells that failed (orchestrator.lab.report_text)

The cells are read once (orchestrator.lab.sweep_runs) and every file is written from
them; the statistics over seeds are orchestrator.lab.seed_statistics'.
"""

from __future__ import annotations

import itertools
from pathlib import Path

from fluidswarm.orchestrator.lab.layout import (
    FIGURES_DIR,
    REPORT_MD,
    SUMMARY_CSV,
    TIMING_CSV,
    heatmap_name,
    load_sweep,
    metric_figure_name,
)
from fluidswarm.orchestrator.lab.report_metrics import controllers, plotted
from fluidswarm.orchestrator.lab.report_text import report_text
from fluidswarm.orchestrator.lab.summary_csv import summary_table, timing_table, write_csv
from fluidswarm.orchestrator.lab.sweep_figures import heatmap_figure, metric_figure
from fluidswarm.orchestrator.lab.sweep_runs import load_runs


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
