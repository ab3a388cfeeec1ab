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

from fluidswarm.common.errors import RecordError
from fluidswarm.orchestrator.lab import figures
from fluidswarm.orchestrator.lab.metrics import compute_metrics
from fluidswarm.orchestrator.lab.record import (
    ANIMATION_GIF,
    LEDGER_JSON,
    METRICS_JSON,
    load_trajectory,
    record_scenario,
)
from fluidswarm.orchestrator.lab.states import NAMES, robot_states

CSV_COLUMNS = ("t", "robot", "x", "y", "vx", "vy", "rho", "state")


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
    metrics = _json(record / METRICS_JSON)
    if metrics is None or len(t) != len(traj["t"]):
        metrics = compute_metrics(scn, None, t, x, v, {})  # split and t95 of this range
    if args.csv is not None:
        write_csv(args.csv, traj, pick, states)
        print(f"fluidswarm render: {len(t)} frames x {x.shape[1]} robots -> {args.csv}")
    out = args.out or record
    out.mkdir(parents=True, exist_ok=True)
    field = None if args.no_arrows else _field(scn)
    paths = figures.render_figures(out, scn, field, t, x, metrics, False, states)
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
    from fluidswarm.fieldsvc.field import Field

    return Field.from_scenario(scn)


def write_csv(
    path: Path, traj: dict[str, np.ndarray], pick: np.ndarray, states: np.ndarray
) -> None:
    """One row per (frame, robot): t (s), robot (slot), x, y (m), vx, vy (m/s), rho
    (kg/m^2), state (in_band, off_band, dead, frozen)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(CSV_COLUMNS)
        for row, frame in enumerate(pick.tolist()):
            t = float(traj["t"][frame])
            x, v, rho = traj["x"][frame], traj["v"][frame], traj["rho"][frame]
            for i in range(x.shape[0]):
                w.writerow((repr(t), i, repr(float(x[i, 0])), repr(float(x[i, 1])),
                            repr(float(v[i, 0])), repr(float(v[i, 1])), repr(float(rho[i])),
                            NAMES[states[row, i]]))  # fmt: skip
