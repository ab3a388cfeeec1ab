"""The layout of a sweep directory (docs/sweeps.md, "The directory"): what its files are
called, how a cell's directory is named, and when a cell counts as complete. The sweep
(orchestrator.lab.sweep_grid) writes this layout and the report (orchestrator.lab.report)
reads it; both take it from here, so they cannot disagree about it.

    DIR/
      sweep.json                the command, axes, fixed overrides, seeds, cell list
      <cell name>/              one run record per cell (orchestrator.lab.record), plus
          run_output.txt        the child's stdout and stderr, and the sweep's notes
          sweep_cell.json       {"exit_status", "seconds"}: written when the child exited
      summary.csv  timing.csv  report.md  figures/vs_<key>.png  figures/heatmap_<a>__<b>.png
"""

from __future__ import annotations

import hashlib
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from fluidswarm.orchestrator.lab.record import (
    METRICS_JSON,
    SCENARIO_TOML,
    read_json,
    read_status,
    write_json,
)

if TYPE_CHECKING:
    from fluidswarm.agent.controller import Controller

SWEEP_JSON = "sweep.json"
SUMMARY_CSV, TIMING_CSV, REPORT_MD = "summary.csv", "timing.csv", "report.md"
FIGURES_DIR = "figures"
CELL_JSON = "sweep_cell.json"  # written by the sweep when a cell's child has exited
CELL_OUTPUT = "run_output.txt"  # the child's stdout and stderr
NOTE = "fluidswarm sweep:"  # starts each line the sweep itself adds to a cell's output
MAX_LABEL = 40  # characters of a value kept in a cell name before it is shortened
MAX_NAME = 200  # bytes of a cell name (file systems allow 255)
_UNSAFE = re.compile(r"[^A-Za-z0-9._+-]+")


# ------------------------------------------------------------------------------ names


def safe_label(text: str) -> str:
    """`text` as a piece of a file name: runs of characters outside [A-Za-z0-9._+-]
    become "_"; a changed or long text is cut to MAX_LABEL characters and gets "~" and
    8 hex digits of its SHA-1, so distinct values keep distinct names."""
    s = _UNSAFE.sub("_", text).strip("_")
    if s != text or len(s) > MAX_LABEL:
        s = f"{s[:MAX_LABEL]}~{_digest(text)}"
    return s


def _digest(text: str) -> str:
    return hashlib.sha1(text.encode()).hexdigest()[:8]


def cell_name(params: tuple[tuple[str, str], ...], seed: int) -> str:
    """`network.loss=0.1,network.latency=2,seed=3` (keys and labels made safe). It
    depends on the cell's own values only, so a grown grid reuses the cells it has."""
    name = ",".join([*(f"{safe_label(k)}={safe_label(v)}" for k, v in params), f"seed={seed}"])
    if len(name.encode()) > MAX_NAME:
        name = f"{name[: MAX_NAME - 20]}~{_digest(name)},seed={seed}"
    return name


def metric_figure_name(key: str) -> str:
    """The file in FIGURES_DIR of the metrics against swept axis `key`."""
    return f"vs_{safe_label(key)}.png"


def heatmap_name(key_a: str, key_b: str) -> str:
    """The file in FIGURES_DIR of the heatmaps over swept axes `key_a` and `key_b`."""
    return f"heatmap_{safe_label(key_a)}__{safe_label(key_b)}.png"


def load_sweep(out: Path) -> dict[str, Any]:
    """DIR/sweep.json as orchestrator.lab.sweep_grid wrote it (an error if it is not there:
    without it the cells cannot be read back). Its "controllers" (controller_entry
    each, with the number of its "cells") is absent in a sweep.json written before
    controllers were recorded."""
    return json.loads((Path(out) / SWEEP_JSON).read_text())


def controller_entry(cls: type[Controller]) -> dict[str, Any]:
    """A controller as sweep.json's "controllers" list describes it: its name, its
    `headline` as [key, unit, meaning] triples (a bare key gets empty unit and meaning:
    what the report plots and tabulates) and the unit of each of its parameters (the
    x axis of a swept controller.params.NAME)."""
    entries = [[h, "", ""] if isinstance(h, str) else list(h) for h in cls.headline]
    return {
        "name": cls.name,
        "headline": entries,
        "param_units": {k: p.unit for k, p in cls.params.items()},
    }


# ------------------------------------------------------------------------------ cells


@dataclass(frozen=True)
class CellRecord:
    """What a cell directory holds, read once. `marker` is sweep_cell.json (None: the
    child never exited under the sweep, or the cell never ran), `metrics` its
    metrics.json and `state` the state in its status.json (None where unreadable)."""

    exists: bool
    marker: dict[str, Any] | None
    state: str | None
    record_every: int | None
    metrics: dict[str, Any] | None

    @property
    def exit_status(self) -> int | None:
        return None if self.marker is None else self.marker.get("exit_status")

    @property
    def seconds(self) -> float | None:
        """The child's wall time."""
        return None if self.marker is None else self.marker.get("seconds")

    @property
    def complete(self) -> bool:
        """THE rule: the child exited 0 and left a complete record with its metrics.
        The exit status matters because `fluidswarm run` marks its record complete
        before it draws the figures, so a child stopped while drawing has a complete
        record but did not finish."""
        return self.exit_status == 0 and self.state == "complete" and self.metrics is not None


def read_cell(cell_dir: Path) -> CellRecord:
    status = read_status(cell_dir)
    return CellRecord(
        exists=cell_dir.exists(),
        marker=read_json(cell_dir / CELL_JSON),
        state=status.get("state"),
        record_every=status.get("record_every"),
        metrics=read_json(cell_dir / METRICS_JSON),
    )


def cell_done(cell_dir: Path, expected_toml: str, record_every: int) -> bool:
    """Whether cell_dir holds a complete record of exactly the run this command asks
    for: recorded every `record_every` ticks, of the resolved scenario `expected_toml`
    (so an edited scenario file, a changed fixed override or new model defaults redo
    the cell instead of mixing old and new runs)."""
    cell = read_cell(cell_dir)
    if not cell.complete or cell.record_every != record_every:
        return False
    try:
        return (cell_dir / SCENARIO_TOML).read_text() == expected_toml
    except OSError:
        return False


def write_marker(cell_dir: Path, exit_status: int, seconds: float) -> None:
    """sweep_cell.json: the cell's child has exited, with this status after `seconds`."""
    write_json(cell_dir / CELL_JSON, {"exit_status": exit_status, "seconds": round(seconds, 3)})


def note(text: str) -> bytes:
    """A line the sweep appends to a cell's output (last_output_line passes over it)."""
    return f"\n{NOTE} {text}\n".encode()


def last_output_line(cell_dir: Path) -> str | None:
    """The last non-blank line of the child's output that is not one of the sweep's
    notes (or the last note if there is nothing else); None if there is no output."""
    try:
        text = (cell_dir / CELL_OUTPUT).read_text(errors="replace")
    except OSError:
        return None
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    lines = [ln for ln in lines if not ln.startswith(NOTE)] or lines
    return lines[-1] if lines else None
