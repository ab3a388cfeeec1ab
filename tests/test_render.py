"""`fluidswarm render RECORD`: the figures of an existing record drawn again, a time
range, the animation's frames and size, per-robot CSV with the robots' states, and a
record that is missing, partial or damaged: said, and what can be drawn is drawn."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from fluidswarm.orchestrator import cli
from fluidswarm.orchestrator.lab.record import load_trajectory


@pytest.fixture
def record(killed_record: Path) -> Path:
    return killed_record


def render(*argv: str) -> int:
    return cli.main(["render", *argv])


def test_render_draws_the_figures_and_writes_the_frames_as_csv(record: Path, tmp_path) -> None:
    out = tmp_path / "figs"
    table = tmp_path / "frames.csv"
    assert render(str(record), "--out", str(out), "--gif", "--frames", "5", "--size", "2",
                  "--csv", str(table), "--no-arrows") == 0  # fmt: skip
    for name in ("snapshots.png", "convergence.png", "animation.gif"):
        assert (out / name).stat().st_size > 0, name
    rows = list(csv.DictReader(table.open()))
    traj = load_trajectory(record)
    assert len(rows) == len(traj["t"]) * 20
    assert list(rows[0]) == ["t", "robot", "x", "y", "vx", "vy", "rho", "state"]
    last = [r for r in rows if float(r["t"]) == traj["t"][-1]]
    assert {r["state"] for r in last if r["robot"] in ("3", "7")} == {"dead"}
    assert all(r["state"] in ("in_band", "off_band") for r in last if r["robot"] not in ("3", "7"))
    first = [r for r in rows if float(r["t"]) == 0.0]
    assert float(first[5]["x"]) == traj["x"][0, 5, 0]  # exact: repr of the float64
    from PIL import Image

    with Image.open(out / "animation.gif") as gif:
        assert gif.n_frames == 5 and gif.size[0] <= 2 * 80 + 1


def test_a_time_range_renders_only_its_frames(record: Path, tmp_path) -> None:
    table = tmp_path / "part.csv"
    assert render(str(record), "--out", str(tmp_path), "--from", "0.5", "--to", "1.0",
                  "--csv", str(table), "--no-arrows") == 0  # fmt: skip
    times = sorted({float(r["t"]) for r in csv.DictReader(table.open())})
    assert times[0] >= 0.5 and times[-1] <= 1.0 and len(times) == 11


@pytest.mark.processes  # with ffmpeg, matplotlib runs it as a child process
def test_mp4_with_ffmpeg_or_a_message_that_says_what_is_needed(record: Path, tmp_path, capsys):
    code = render(str(record), "--out", str(tmp_path), "--mp4", "--frames", "4", "--no-arrows")
    if shutil.which("ffmpeg"):
        assert code == 0 and (tmp_path / "animation.mp4").stat().st_size > 0
    else:
        assert code == 2 and "--mp4 needs ffmpeg on PATH" in capsys.readouterr().err


def test_bad_records_are_named(record: Path, tmp_path, capsys) -> None:
    assert render(str(tmp_path / "nothing")) == 2
    assert "no such run record" in capsys.readouterr().err
    empty = tmp_path / "empty"
    empty.mkdir()
    assert render(str(empty)) == 2
    assert "scenario.toml is missing: this is not a run record" in capsys.readouterr().err
    assert render(str(record), "--from", "50", "--no-arrows") == 2
    assert "no recorded frame between --from 50" in capsys.readouterr().err
    # A damaged metrics.json: said, then drawn without it (the split and t95 recomputed).
    damaged = tmp_path / "damaged"
    shutil.copytree(record, damaged)
    (damaged / "metrics.json").write_text("{not json")
    assert render(str(damaged), "--no-arrows") == 0
    assert "metrics.json not used" in capsys.readouterr().err
    # A run that stopped before any frame was flushed.
    (damaged / "trajectory.npz").unlink()
    status = json.loads((damaged / "status.json").read_text()) | {"state": "running"}
    (damaged / "status.json").write_text(json.dumps(status))
    assert render(str(damaged), "--no-arrows") == 2
    err = capsys.readouterr().err
    assert "is not complete" in err and "no frames recorded" in err


def test_the_run_colours_the_dead_grey(record: Path) -> None:
    from PIL import Image

    with Image.open(record / "snapshots.png") as im:
        pixels = np.asarray(im.convert("RGB")).reshape(-1, 3)
    grey = (np.abs(pixels.astype(int) - 158).max(axis=1) <= 2).sum()  # "0.62" = (158,)*3
    assert grey > 20
