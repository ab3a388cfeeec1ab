"""A sweep's summary.csv and timing.csv (docs/sweeps.md): one row per complete run, in
grid order.

    summary.csv   the swept keys, seed, then every scalar metric of its metrics.json
                  (nested tables flattened to dotted columns, lists left out), the
                  wall-clock metrics excluded
    timing.csv    the same rows with the wall-clock numbers only (s, ticks/s)

summary.csv is a function of the runs' metrics.json files only: floats are written as
Python's shortest round-trip repr, None as an empty field, booleans as true/false, so
the same runs give the same bytes.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import Any

from fluidswarm.orchestrator.lab.metrics import METRICS
from fluidswarm.orchestrator.lab.sweep_runs import Run

TIMING_KEYS = tuple(m.key for m in METRICS if m.wall_clock)
"""The wall-clock metrics (they differ between equal runs): timing.csv, not summary.csv."""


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
    """(header, rows) of timing.csv: the swept keys, seed, TIMING_KEYS and the child's
    wall time (s), per complete run."""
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
    """The rows under the header, comma-separated, "\\n" line ends (the same on every
    platform, so equal runs give equal bytes)."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    writer.writerows(rows)
    path.write_text(buf.getvalue(), encoding="utf-8")
