"""`fluidswarm render`: the figures of an existing run record, drawn again; its frames as CSV.

    fluidswarm render runs/fig3                              # snapshots and convergence
    fluidswarm render runs/fig3 --gif --frames 200 --size 6  # and an animation
    fluidswarm render runs/fig3 --mp4 --from 20 --to 60      # a time range, as MP4
    fluidswarm render runs/fig3 --csv fig3.csv               # per-robot trajectories

Reads only the record (docs/metrics.md, "The run record"): its resolved scenario.toml,
its trajectory (complete, or the frames a stopped run flushed), metrics.json and
ledger.json where they exist (the split and t95 for the panels, the robots' deaths for
their colours). What is missing is said, and what can be drawn is drawn. The field's
arrows come from the field cache (solved again if absent; --no-arrows skips them).
"""

from __future__ import annotations

import argparse
import csv
import json
import shutil
import sys
from pathlib import Path
from typing import Any

import numpy as np

from fluidswarm.agent.controllers import ControllerLoadError
from fluidswarm.common.errors import RecordError
from fluidswarm.common.runresult import RunResult
from fluidswarm.orchestrator.lab import figures
from fluidswarm.orchestrator.lab.metrics import compute_metrics
from fluidswarm.orchestrator.lab.record import (
    ANIMATION_GIF,
    LEDGER_JSON,
    METRICS_JSON,
    load_trajectory,
    record_scenario,
)
from fluidswarm.orchestrator.lab.states import robot_states, state_names
from fluidswarm.orchestrator.loading import controller_of

CSV_COLUMNS = ("t", "robot", "x", "y", "vx", "vy")
"""The CSV's first columns; then one per telemetry name of the run's controller, then
the robot's state."""


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("record", type=Path, help="a run record directory (fluidswarm run --out)")
    parser.add_argument("--out", type=Path, help="where to write the figures (default: RECORD)")
    parser.add_argument("--gif", action="store_true", help="also write animation.gif")
    parser.add_argument("--mp4", action="store_true", help="also write animation.mp4 (ffmpeg)")
    parser.add_argument(
        "--frames", type=int, default=figures.GIF_FRAMES, metavar="N",
        help=f"animation frames, evenly spaced ({figures.GIF_FRAMES})",
    )  # fmt: skip
    parser.add_argument(
        "--size", type=float, default=figures.GIF_INCHES, metavar="INCHES",
        help=f"animation width in inches ({figures.GIF_INCHES:g})",
    )  # fmt: skip
    parser.add_argument("--from", dest="t0", type=float, metavar="S", help="first time (s)")
    parser.add_argument("--to", dest="t1", type=float, metavar="S", help="last time (s)")
    parser.add_argument("--csv", type=Path, metavar="FILE", help="write the frames as CSV")
    parser.add_argument("--no-arrows", action="store_true", help="no field arrows (no solve)")


def main(args: argparse.Namespace) -> int:
    record: Path = args.record
    if args.frames < 2 or args.size <= 0:
        raise RecordError("--frames must be >= 2 and --size > 0")
    if args.mp4 and shutil.which("ffmpeg") is None:
        raise RecordError("--mp4 needs ffmpeg on PATH (apt-get install ffmpeg); --gif needs none")
    scn = record_scenario(record)
    traj = load_trajectory(record)
    if not traj["complete"]:
        print(f"fluidswarm render: {record} is not complete: the run stopped; drawing the "
              f"{len(traj['t'])} frames it flushed", file=sys.stderr)  # fmt: skip
    if not len(traj["t"]):
        raise RecordError(f"{record}: no frames recorded (trajectory.npz and frames/ empty)")
    pick = _time_range(traj["t"], args.t0, args.t1)
    t, x, v = traj["t"][pick], traj["x"][pick], traj["v"][pick]
    ledger = _json(record / LEDGER_JSON)
    states = robot_states(scn, ledger, traj["tick"][pick], x)
    telemetry = {n: traj["telemetry"][pick, :, k] for k, n in enumerate(traj["telemetry_names"])}
    metrics = _json(record / METRICS_JSON)
    if metrics is None or len(t) != len(traj["t"]):
        # The split and t95 of this range, over every robot (the deaths are in the ledger).
        part = RunResult(scn, traj["tick"][pick], t, x, v, telemetry, np.ones(x.shape[1], bool))
        metrics = compute_metrics(part, {}, _controller(scn))
    if args.csv is not None:
        write_csv(args.csv, scn, traj, pick, states)
        print(f"fluidswarm render: {len(t)} frames x {x.shape[1]} robots -> {args.csv}")
    out = args.out or record
    out.mkdir(parents=True, exist_ok=True)
    field = None if args.no_arrows else _field(scn)
    paths = figures.render_figures(out, scn, field, t, x, metrics, False, states, telemetry)
    arrows = figures.field_arrows(scn, field) if field is not None else None
    for wanted, name in ((args.gif, ANIMATION_GIF), (args.mp4, "animation.mp4")):
        if wanted:
            paths.append(
                figures.animation(out / name, scn, arrows, t, x, states, args.frames, args.size)
            )
    for p in paths:
        print(f"fluidswarm render: wrote {p}")
    return 0


def _json(path: Path) -> dict[str, Any] | None:
    """A record's JSON file, or None (said) if it is missing or unreadable."""
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as err:
        print(f"fluidswarm render: {path.name} not used ({err.__class__.__name__}): "
              "drawing without it", file=sys.stderr)  # fmt: skip
        return None


def _time_range(t: np.ndarray, t0: float | None, t1: float | None) -> np.ndarray:
    lo = -np.inf if t0 is None else t0
    hi = np.inf if t1 is None else t1
    pick = np.flatnonzero((t >= lo) & (t <= hi))
    if not len(pick):
        raise RecordError(
            f"no recorded frame between --from {t0} and --to {t1} s (the record holds "
            f"{t[0]:g} to {t[-1]:g} s)"
        )
    return pick


def _field(scn: Any) -> Any:
    """The run's field (None when its controller uses none, or it cannot be loaded:
    said, and the figures are drawn without arrows)."""
    cls = _controller(scn)
    if cls is None or not cls.uses_field:
        return None
    from fluidswarm.fieldsvc.electrostatic import Field

    return Field.from_scenario(scn)


def _controller(scn: Any) -> Any:
    """The record's controller class, or None (said) if this host cannot load it: its
    metrics are then left out."""
    try:
        return controller_of(scn)
    except ControllerLoadError as err:
        print(f"fluidswarm render: {err}: drawing without it", file=sys.stderr)
        return None


def write_csv(
    path: Path, scn: Any, traj: dict[str, Any], pick: np.ndarray, states: np.ndarray
) -> None:
    """One row per (frame, robot): t (s), robot (slot), x, y (m), vx, vy (m/s), the
    controller's telemetry (one column per name; "nan" before a robot's first control
    step), state (in_band, off_band, dead, frozen; alive for a run without a pattern)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    names = state_names(scn)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow((*CSV_COLUMNS, *traj["telemetry_names"], "state"))
        for row, frame in enumerate(pick.tolist()):
            t = float(traj["t"][frame])
            x, v = traj["x"][frame].tolist(), traj["v"][frame].tolist()
            tele = traj["telemetry"][frame].tolist()
            for i in range(len(x)):
                w.writerow((repr(t), i, repr(x[i][0]), repr(x[i][1]), repr(v[i][0]),
                            repr(v[i][1]), *map(repr, tele[i]), names[states[row, i]]))  # fmt: skip
