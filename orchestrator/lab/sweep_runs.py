"""The cells of a sweep as found on disk (orchestrator.lab.layout), each with its
metrics.json when it completed: what the summary CSV, the statistics, the figures and
the report are computed from."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fluidswarm.orchestrator.lab.layout import read_cell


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
