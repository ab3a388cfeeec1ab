"""`fluidswarm sweep` and its report: the grid, resuming, interruption, failed cells,
summary.csv against each run's metrics.json, determinism, report.md and its figures,
sweeps over a controller's parameters and what their report plots.

The runs are the fig3 scenario cut down to 9 robots for 2 s (about 2 s each, mostly
start-up; the field comes from the cache after the first run), and the consensus grid
(81 robots holding still) for 3 s."""

from __future__ import annotations

import csv
import json
import re
import shutil
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest
from PIL import Image
from procscan import processes_with

from fluidswarm.agent.controller import Controller
from fluidswarm.orchestrator import cli
from fluidswarm.orchestrator.lab import executors, layout, report_metrics
from fluidswarm.orchestrator.lab.seed_statistics import is_count, mean_ci
from fluidswarm.orchestrator.lab.summary_csv import TIMING_KEYS, flatten
from fluidswarm.orchestrator.lab.sweep_grid import expand, parse_axes, seed_list, split_top_level
from fluidswarm.orchestrator.lab.sweep_runs import Run, load_runs

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = ROOT / "scenarios" / "fig3_circle_obstacle.toml"
CONSENSUS = ROOT / "scenarios" / "consensus_grid.toml"
TINY = [
    *("--set", "swarm.count=9"),
    *("--set", "swarm.start.rows=3"),
    *("--set", "swarm.start.cols=3"),
]
GRID = ["--set", "network.loss=0,0.3", "--set", "network.latency=0,2"]  # seed 1 only
GRID_CELLS = [
    f"network.loss={loss},network.latency={lat},seed=1"
    for loss in ("0", "0.3")
    for lat in ("0", "2")
]
WAIT_S = 180.0  # upper bound on waiting for a child to get somewhere (not a speed check)


def sweep_args(out: Path, *extra: str, duration: str | None = "2") -> list[str]:
    """A sweep of the tiny runs (duration s, or pass duration=None and sweep it)."""
    fixed = [*TINY, "--set", f"time.duration={duration}"] if duration else TINY
    return ["sweep", str(SCENARIO), *fixed, *extra, "--engine", "inproc", "--out", str(out)]


def fluidswarm(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "fluidswarm.orchestrator.cli", *argv],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )


def mtimes(out: Path, names: list[str]) -> dict[str, int]:
    return {n: (out / n / "metrics.json").stat().st_mtime_ns for n in names}


def sweep_grid(out: Path) -> Path:
    """The GRID sweep of tiny runs into `out`."""
    done = fluidswarm(*sweep_args(out, *GRID, "--jobs", "2"))
    assert done.returncode == 0, done.stderr
    return out


@pytest.fixture(scope="module")
def grid_a(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return sweep_grid(tmp_path_factory.mktemp("sweep") / "a")


# ------------------------------------------------------------------------------ the grid


def test_values_split_on_top_level_commas_only() -> None:
    text = '0, 0.1,[1, 2],{a=1, b=[2, 3]},\'x,y\',"p\\",q"'
    assert split_top_level(text) == ["0", "0.1", "[1, 2]", "{a=1, b=[2, 3]}", "'x,y'", '"p\\",q"']
    with pytest.raises(ValueError, match="unclosed"):
        split_top_level("{a=1, b=2")


def test_grid_is_the_product_of_the_axes_times_the_seeds() -> None:
    burst = "{p_good_to_bad=0.05, p_bad_to_good=0.3, loss_bad=0.8}"
    axes = parse_axes(
        [
            "network.loss=0,0.1,0.2",
            "time.duration=2",  # one value: a fixed override
            f"network.burst={burst},{{p_good_to_bad=0.1, p_bad_to_good=0.3, loss_bad=0.8}}",
        ]
    )
    assert [len(a.values) for a in axes] == [3, 1, 2]
    assert axes[2].values[0] == {"p_good_to_bad": 0.05, "p_bad_to_good": 0.3, "loss_bad": 0.8}
    cells = expand(axes, seed_list(7, 2))
    assert len(cells) == 3 * 2 * 2
    # first axis slowest, seeds innermost; the fixed override is in no name
    assert [(c.index, c.seed) for c in cells[:5]] == [
        ((0, 0), 7),
        ((0, 0), 8),
        ((0, 1), 7),
        ((0, 1), 8),
        ((1, 0), 7),
    ]
    assert cells[0].name.startswith("network.loss=0,network.burst=p_good_to_bad_0.05")
    assert cells[0].name.endswith(",seed=7")
    assert all("duration" not in c.name for c in cells)
    assert len({c.name for c in cells}) == len(cells)
    assert all(re.fullmatch(r"[A-Za-z0-9._+=,~-]+", c.name) for c in cells)
    # every cell gets every override, the burst table as one value
    assert cells[-1].overrides == (
        "network.loss=0.2",
        "time.duration=2",
        "network.burst={p_good_to_bad=0.1, p_bad_to_good=0.3, loss_bad=0.8}",
    )
    assert dict(cells[-1].params) == {
        "network.loss": "0.2",
        "network.burst": "{p_good_to_bad = 0.1, p_bad_to_good = 0.3, loss_bad = 0.8}",
    }
    with pytest.raises(ValueError, match="repeated"):
        parse_axes(["network.loss=0.1,0.10"])
    with pytest.raises(ValueError, match="more than once"):
        parse_axes(["network.loss=0", "network.loss=0.1"])


def test_mean_and_student_t_band() -> None:
    mean, half, n = mean_ci([1.0, 2.0, 3.0, None])  # nulls are left out
    assert (mean, n) == (2.0, 3)
    assert half == pytest.approx(4.302652729911275 * 1.0 / 3**0.5)  # t(0.975, 2) s / sqrt(3)
    assert mean_ci([5.0])[:2] == (5.0, pytest.approx(float("nan"), nan_ok=True))
    assert mean_ci([])[2] == 0


@pytest.mark.processes
def test_a_bad_value_fails_before_any_run(tmp_path: Path) -> None:
    out = tmp_path / "bad"
    done = fluidswarm(*sweep_args(out, "--set", "network.loss=0,0.5,1.5"))
    assert done.returncode == 2
    assert "network.loss=1.5" in done.stderr  # the cell
    assert "network.loss must be less than or equal to 1, got 1.5" in done.stderr  # the key
    assert not out.exists()


# ------------------------------------------------------------------- a complete sweep


@pytest.mark.processes
def test_every_cell_is_a_run_record_of_its_values(grid_a: Path) -> None:
    desc = json.loads((grid_a / "sweep.json").read_text())
    assert [c["name"] for c in desc["cells"]] == GRID_CELLS
    assert [a["key"] for a in desc["axes"]] == ["network.loss", "network.latency"]
    assert [a["key"] for a in desc["fixed"]] == [
        "swarm.count",
        "swarm.start.rows",
        "swarm.start.cols",
        "time.duration",
    ]
    for c in desc["cells"]:
        scn = tomllib.loads((grid_a / c["name"] / "scenario.toml").read_text())
        assert scn["seed"] == c["seed"]
        assert scn["network"]["loss"] == float(c["params"]["network.loss"])
        assert scn["network"]["latency"] == int(c["params"]["network.latency"])
        assert scn["swarm"]["count"] == 9 and scn["time"]["duration"] == 2
        status = json.loads((grid_a / c["name"] / "status.json").read_text())
        assert status["state"] == "complete"


def expected_field(value: object) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return str(value).lower()
    return str(value)  # str(float) is its shortest round-trip repr


@pytest.mark.processes
def test_summary_rows_equal_each_runs_metrics(grid_a: Path) -> None:
    with open(grid_a / "summary.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(GRID_CELLS)
    for row, name in zip(rows, GRID_CELLS, strict=True):
        metrics = json.loads((grid_a / name / "metrics.json").read_text())
        scalars, lists = flatten(metrics)
        expected = {k: expected_field(v) for k, v in scalars.items() if k not in TIMING_KEYS}
        params = dict(p.split("=") for p in name.split(","))
        assert {k: row.pop(k) for k in ("network.loss", "network.latency", "seed")} == params
        assert row == expected
        assert float(row["in_band_fraction"]) == metrics["in_band_fraction"]
        assert row["pass_side_fractions.none"] == repr(metrics["pass_side_fractions"]["none"])
        assert not set(lists) & set(row)
    with open(grid_a / "timing.csv", newline="") as f:
        timing = list(csv.DictReader(f))
    assert [float(t["wall_seconds"]) > 0 for t in timing] == [True] * len(GRID_CELLS)


@pytest.mark.processes
def test_the_same_command_twice_gives_an_identical_summary(grid_a: Path, tmp_path: Path) -> None:
    again = sweep_grid(tmp_path / "b")
    assert (grid_a / "summary.csv").read_bytes() == (again / "summary.csv").read_bytes()
    # and the runs differ between cells, so the equality is not trivial
    with open(grid_a / "summary.csv", newline="") as f:
        distances = {r["mean_curve_distance"] for r in csv.DictReader(f)}
    assert len(distances) > 1


@pytest.mark.processes
def test_report_and_its_figures(grid_a: Path) -> None:
    text = (grid_a / "report.md").read_text()
    figures = re.findall(r"!\[[^]]*\]\(([^)]+)\)", text)
    assert sorted(figures) == [
        "figures/heatmap_network.loss__network.latency.png",
        "figures/vs_network.latency.png",
        "figures/vs_network.loss.png",
    ]
    for rel in figures:
        data = (grid_a / rel).read_bytes()
        assert data.startswith(b"\x89PNG\r\n\x1a\n")
        with Image.open(grid_a / rel) as img:
            img.verify()
        with Image.open(grid_a / rel) as img:
            assert img.size[0] > 300 and img.size[1] > 200
    # 2 s is too short to converge: every run is in the table of runs that did not
    section = text.split("## Runs that did not converge")[1].split("## Cells that failed")[0]
    assert all(f"`{n}`" in section for n in GRID_CELLS)
    assert text.rstrip().endswith("None.")  # no cell failed to run
    assert "| 0.3 | 2 | 1 |" in text  # the means table: a row per cell, 1 run each
    # the sph controller's headline (the band metrics), then the general metrics
    assert "- controller: `sph`" in text
    header = next(ln for ln in text.splitlines() if ln.startswith("| network.loss |"))
    assert header.split(" | ")[3:9] == [
        "in_band_fraction",
        "mean_curve_distance",
        "empty_arcs",
        "arc_count_cv",
        "t95",
        "min_pair_distance",
    ]


@pytest.mark.processes
def test_report_only_rewrites_summary_and_report(grid_a: Path, tmp_path: Path) -> None:
    out = tmp_path / "copy"
    shutil.copytree(grid_a, out)
    for name in ("summary.csv", "report.md"):
        (out / name).unlink()
    shutil.rmtree(out / "figures")
    # as a sweep.json written before controllers were recorded: the report finds the
    # controller (and its headline) in a cell's scenario.toml instead
    desc = json.loads((out / "sweep.json").read_text())
    del desc["controllers"]
    for c in desc["cells"]:
        del c["controller"]
    (out / "sweep.json").write_text(json.dumps(desc))
    done = fluidswarm("sweep", "--report-only", "--out", str(out))
    assert done.returncode == 0, done.stderr
    assert (out / "summary.csv").read_bytes() == (grid_a / "summary.csv").read_bytes()
    assert (out / "report.md").read_text() == (grid_a / "report.md").read_text()
    assert len(list((out / "figures").glob("*.png"))) == 3


# ------------------------------------------------------------------------- resuming


@pytest.mark.processes
def test_a_rerun_redoes_only_missing_and_partial_cells(grid_a: Path, tmp_path: Path) -> None:
    out = tmp_path / "resume"
    shutil.copytree(grid_a, out)
    deleted, partial = GRID_CELLS[1], GRID_CELLS[2]
    shutil.rmtree(out / deleted)
    (out / partial / "status.json").write_text('{"state": "running"}\n')
    kept = [n for n in GRID_CELLS if n not in (deleted, partial)]
    before = mtimes(out, kept)
    done = fluidswarm(*sweep_args(out, *GRID, "--jobs", "2"))
    assert done.returncode == 0, done.stderr
    assert "4 runs, 2 already complete, 2 to run" in done.stderr
    assert mtimes(out, kept) == before  # untouched
    for name in (deleted, partial):
        assert json.loads((out / name / "status.json").read_text())["state"] == "complete"
    assert (out / "summary.csv").read_bytes() == (grid_a / "summary.csv").read_bytes()


@pytest.mark.processes
def test_a_cell_is_done_only_if_its_record_is_this_cells(grid_a: Path, tmp_path: Path) -> None:
    cell = tmp_path / "cell"
    shutil.copytree(grid_a / GRID_CELLS[0], cell)
    toml = (cell / "scenario.toml").read_text()
    assert layout.cell_done(cell, toml, record_every=10)
    assert not layout.cell_done(cell, toml, record_every=5)  # another recording
    assert not layout.cell_done(cell, toml + "# edited\n", record_every=10)  # stale scenario
    (cell / layout.CELL_JSON).write_text('{"exit_status": 130}')  # stopped while drawing
    assert not layout.cell_done(cell, toml, record_every=10)
    (cell / layout.CELL_JSON).unlink()
    assert not layout.cell_done(cell, toml, record_every=10)


@pytest.mark.processes
def test_the_report_reads_cells_by_the_same_rule(grid_a: Path, tmp_path: Path) -> None:
    out = tmp_path / "states"
    shutil.copytree(grid_a, out)
    shutil.rmtree(out / GRID_CELLS[0])
    (out / GRID_CELLS[1] / layout.CELL_JSON).unlink()  # the child never exited
    (out / GRID_CELLS[2] / layout.CELL_JSON).write_text('{"exit_status": 130}')
    runs = load_runs(out, layout.load_sweep(out))
    assert [r.state for r in runs] == [
        "not run",
        "stopped (record complete)",
        "failed (exit 130, record complete)",
        "complete",
    ]
    assert (
        [r.complete for r in runs]
        == [layout.read_cell(out / n).complete for n in GRID_CELLS]
        == [False, False, False, True]
    )


@pytest.mark.processes
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "sigterm"])
def test_an_interrupted_sweep_keeps_finished_cells_and_resumes(
    tmp_path: Path, sig: signal.Signals
) -> None:
    out = tmp_path / "stop"
    # the second run is long enough (15 s simulated, a few s of wall time) to be caught
    argv = sweep_args(out, "--set", "time.duration=2,15", "--jobs", "1", duration=None)
    short, long = out / "time.duration=2,seed=1", out / "time.duration=15,seed=1"
    proc = subprocess.Popen(
        [sys.executable, "-m", "fluidswarm.orchestrator.cli", *argv],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + WAIT_S
        while (
            not (long / "status.json").exists()  # the second run is under way
            and proc.poll() is None
            and time.monotonic() < deadline
        ):
            time.sleep(0.02)
        assert (short / layout.CELL_JSON).exists()
        proc.send_signal(sig)
        _, stderr = proc.communicate(timeout=WAIT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130
    assert "interrupted; 1 of 2 runs are complete" in stderr
    assert processes_with(str(out)) == []  # the running child was stopped
    # ... by the sweep's SIGINT: its record says so and its output keeps the note
    assert json.loads((long / "status.json").read_text())["state"] == "interrupted"
    assert "fluidswarm sweep: stopped (exit status 130)" in (long / layout.CELL_OUTPUT).read_text()
    assert not (out / "summary.csv").exists()
    assert json.loads((short / "status.json").read_text())["state"] == "complete"
    before = mtimes(out, [short.name])
    if sig == signal.SIGTERM:
        return  # resuming is the same either way; once is enough
    done = fluidswarm(*argv)
    assert done.returncode == 0, done.stderr
    assert "2 runs, 1 already complete, 1 to run" in done.stderr
    assert mtimes(out, [short.name]) == before
    with open(out / "summary.csv", newline="") as f:
        assert [r["time.duration"] for r in csv.DictReader(f)] == ["2", "15"]


# ---------------------------------------------------------------------- failed cells


@pytest.mark.processes
def test_a_failed_cell_is_reported_and_the_others_run(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    real = executors.fluidswarm_command

    def command(*args: str) -> list[str]:  # seed 2 fails, like a crashing run would
        if args[args.index("--seed") + 1] == "2":
            return [sys.executable, "-c", "import sys; print('boom'); sys.exit(3)"]
        return real(*args)

    monkeypatch.setattr(executors, "fluidswarm_command", command)
    monkeypatch.setattr(sys, "argv", ["fluidswarm"])  # as a console script would have it
    out = tmp_path / "fail"
    assert cli.main(sweep_args(out, "--seeds", "2")) == 1
    assert "run seed=2 failed (exit status 3)" in capsys.readouterr().err
    assert "boom" in (out / "seed=2" / layout.CELL_OUTPUT).read_text()
    with open(out / "summary.csv", newline="") as f:
        assert [r["seed"] for r in csv.DictReader(f)] == ["1"]
    failed = (out / "report.md").read_text().split("## Cells that failed to run")[1]
    assert "`seed=2` | failed (exit 3, record absent) | `boom`" in failed
    assert "seed=1" not in failed


# ------------------------------------------------------- a controller's parameters


def test_an_unknown_controller_parameter_is_refused_before_any_run(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    out = tmp_path / "typo"
    argv = ["sweep", str(CONSENSUS), "--set", "time.duration=1", "--out", str(out)]
    assert cli.main([*argv, "--set", "controller.params.epsilo=0.05,0.1"]) == 2
    err = capsys.readouterr().err
    assert "cell controller.params.epsilo=0.05,seed=1: " in err  # the cell
    assert "--set controller.params.epsilo=0.05,0.1: " in err  # the --set
    assert (
        "unknown key controller.params.epsilo (did you mean controller.params.epsilon?)" in err
    )  # the key and its right name
    # a value the controller does not take, in the second cell
    assert cli.main([*argv, "--set", "controller.params.epsilon=0.05,-1"]) == 2
    err = capsys.readouterr().err
    assert "cell controller.params.epsilon=-1,seed=1: --set controller.params.epsilon=-1: " in err
    assert "controller.params.epsilon must be a number >= 0, got -1" in err
    assert not out.exists()


class Probe(Controller):
    """A controller with a headline of a (key, unit, meaning) entry and a bare key."""

    name = "probe"
    headline = (("x", "m", "the x"), "n")


def test_the_report_plots_the_controllers_headline_then_general_metrics() -> None:
    def run(**metrics: object) -> Run:
        return Run("cell", {}, (0,), 1, dict(metrics), "complete", 1.0)

    other = {"name": "b", "headline": [["y", "", ""], ["x", "s", "another x"]]}
    runs = [run(x=1.5, n=2, y=None, polarisation=None, final_components=1)]
    assert report_metrics.plotted(runs, [layout.controller_entry(Probe), other]) == [
        report_metrics.Plotted("x", "m", "the x"),  # the first controller's entry for x
        report_metrics.Plotted("n", "", ""),  # a bare key
        report_metrics.Plotted("y", "", ""),  # a headline metric null in every run stays
        # a general metric as the registry declares it (lab/metrics.py METRICS)
        report_metrics.Plotted("final_components", "", "radio-range components at the end", True),
    ]  # polarisation, null in every run, and the general metrics the runs lack are left out
    assert is_count(runs, "n") and not is_count(runs, "x")


@pytest.mark.processes
def test_a_sweep_over_a_controller_parameter(tmp_path: Path) -> None:
    out = tmp_path / "eps"
    done = fluidswarm(
        "sweep", str(CONSENSUS), "--set", "controller.params.epsilon=0.05,0.1",
        "--set", "time.duration=3", "--seeds", "2", "--record-every", "5",
        "--jobs", "2", "--out", str(out),
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    cells = [f"controller.params.epsilon={e},seed={s}" for e in ("0.05", "0.1") for s in (1, 2)]
    desc = json.loads((out / "sweep.json").read_text())
    assert [c["name"] for c in desc["cells"]] == cells
    assert [c["name"] for c in desc["controllers"]] == ["consensus"]
    with open(out / "summary.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    eps = "controller.params.epsilon"
    assert [f"{eps}={r[eps]},seed={r['seed']}" for r in rows] == cells
    for row, name in zip(rows, cells, strict=True):  # the controller's metrics, telemetry
        metrics = json.loads((out / name / "metrics.json").read_text())
        assert row["controller"] == "consensus"
        assert float(row["decay_measured"]) == metrics["decay_measured"]
        assert float(row["decay_predicted"]) == metrics["decay_predicted"]
        summary = metrics["telemetry"]["value"]
        assert float(row["telemetry.value.final_mean"]) == summary["final_mean"]
    # the prediction depends on epsilon only (the start graph is the same grid)
    assert len({(r[eps], r["decay_predicted"]) for r in rows}) == 2
    text = (out / "report.md").read_text()
    assert "- controller: `consensus`" in text
    assert re.findall(r"!\[[^]]*\]\(([^)]+)\)", text) == [
        "figures/vs_controller.params.epsilon.png"
    ]
    with Image.open(out / "figures" / "vs_controller.params.epsilon.png") as img:
        assert img.size[0] > 300 and img.size[1] > 200
    header = next(ln for ln in text.splitlines() if ln.startswith("| controller.params.epsilon |"))
    assert header.strip("| ").split(" | ")[2:] == [
        "disagreement_initial",
        "disagreement_final",
        "decay_measured",
        "decay_predicted",
        "average_drift",
        "min_pair_distance",
        "final_components",
        "beacons_heard_per_step",  # not polarisation: no robot moves
    ]
    assert "## Runs that did not converge" not in text  # the band metrics' table
    metrics = report_metrics.plotted(
        load_runs(out, desc), report_metrics.controllers(out, desc, [])
    )
    assert metrics[3] == report_metrics.Plotted(
        "decay_predicted", "/step", "max(|1 - eps l2|, |1 - eps ln|) of the start graph"
    )  # what titles its panel
