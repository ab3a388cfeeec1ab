"""`fluidswarm validate` and the scenario surface of every command: the resolved scenario
and its derived quantities, errors in the user's words with exit status 2, --set
blamed, the CFL limit and --allow-unstable, shipped scenarios by name, --version, and
an entry point light enough for every robot process."""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tomllib
from importlib.metadata import version
from pathlib import Path

import pytest

from fluidswarm import scenarios
from fluidswarm.common import geometry, tomlkeys
from fluidswarm.common.scenario import load_scenario
from fluidswarm.orchestrator import cli
from fluidswarm.orchestrator.commands import deploy as deploy_command
from fluidswarm.orchestrator.commands import validate
from fluidswarm.orchestrator.lab import sweep_grid

SHIPPED = ", ".join(scenarios.names())


def fluidswarm(cwd: Path, *argv: str) -> subprocess.CompletedProcess:
    """The command as a user runs it, from `cwd` (not the checkout)."""
    return subprocess.run(
        [sys.executable, "-m", "fluidswarm.orchestrator.cli", *argv],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=300,
    )


def main(monkeypatch: pytest.MonkeyPatch, *argv: str) -> int:
    """cli.main in this process (sys.argv as a console script would have it)."""
    monkeypatch.setattr(sys, "argv", ["fluidswarm"])
    return cli.main(list(argv))


def unstable_file(tmp_path: Path) -> Path:
    path = tmp_path / "unstable.toml"
    path.write_text(scenarios.path("fig3_circle_obstacle").read_text().replace("0.01", "0.5"))
    return path


# ----------------------------------------------------------------------- validate


@pytest.mark.processes
def test_validate_by_name_prints_the_resolved_scenario_and_derived_quantities(
    tmp_path: Path,
) -> None:
    done = fluidswarm(tmp_path, "validate", "fig3_circle_obstacle", "--resolved")
    assert done.returncode == 0, done.stderr
    assert done.stderr == ""  # no warning
    scn = load_scenario(scenarios.path("fig3_circle_obstacle"))
    assert tomllib.loads(done.stdout) == scn.to_dict()  # valid TOML, every default in it
    assert len(done.stdout.splitlines()) < 120  # compact: one point per line at most
    assert "outer = [\n    [0.0, 0.0],\n    [40.0, 0.0],\n" in done.stdout
    assert "mass = 1500.0" in done.stdout and "eta = 0.1" in done.stdout
    derived = [line for line in done.stdout.splitlines() if line.startswith("# ")]
    text = "\n".join(derived)
    assert "d0 = sqrt(mass / rho0) = 1.225 m = 1.225 h" in text
    capacity = geometry.band_capacity(scn)
    assert f"2 band L / d0^2 = {capacity:.1f} robots for swarm.count = 81" in text
    assert "0.25 h / c0 = 0.025 s (c0 = 10 m/s); time.dt = 0.01 s: margin 2.5" in text
    assert "comm_range     2 m = 2 h" in text
    assert "max_beacon_age 5 ticks, latency + jitter 0 ticks" in text
    assert "ticks          10000 " in text


def test_derived_quantities_follow_the_keys() -> None:
    scn = load_scenario(
        scenarios.path("fig4_star"),
        {"network.latency": 5, "control.comm_range": 3.0, "time.duration": 1.0},
    )
    lines = validate.derived(scn)
    cfl = next(line for line in lines if line.startswith("CFL"))
    assert "0.25 h / c0 = 0.0125 s (c0 = 20 m/s)" in cfl and "margin 1.25" in cfl
    assert "unstable" not in cfl
    assert any("comm_range     3 m = 3 h" in line for line in lines)
    beacons = next(line for line in lines if line.startswith("beacons"))
    assert "warning: " in beacons and "hear nothing" in beacons  # Network.warnings()
    assert any(line.startswith("ticks          100 ") for line in lines)
    band = next(line for line in lines if line.startswith("band capacity"))
    want = 2 * scn.pattern.band * geometry.curve_length(scn) / (scn.sph.mass / scn.sph.rho0)
    assert f"= {want:.1f} robots" in band
    assert math.isclose(scn.rest_spacing, math.sqrt(1.5))


@pytest.mark.processes
def test_validate_refuses_a_bad_file_with_status_2_and_one_line_per_problem(
    tmp_path: Path,
) -> None:
    bad = tmp_path / "bad.toml"
    text = scenarios.path("fig3_circle_obstacle").read_text()
    bad.write_text(text.replace('"circle"', '"square"').replace("dt =", "dtt ="))
    done = fluidswarm(tmp_path, "validate", str(bad))
    assert done.returncode == 2
    assert done.stdout == ""
    lines = done.stderr.splitlines()
    assert len(lines) == 2
    assert lines[0].startswith(f"fluidswarm validate: {bad}:")
    assert lines[0].endswith(": pattern.kind must be one of circle, star, polyline, got 'square'")
    assert lines[1].endswith(": unknown key time.dtt (did you mean time.dt?)")


def test_a_set_typo_is_blamed_on_the_option(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    rc = main(monkeypatch, "validate", "fig3_circle_obstacle", "--set", "network.los=0.1")
    assert rc == 2
    assert capsys.readouterr().err == (
        "fluidswarm validate: --set network.los=0.1: unknown key network.los "
        "(did you mean network.loss?)\n"
    )
    rc = main(monkeypatch, "validate", "fig3_circle_obstacle", "--set", "network.loss=2")
    assert rc == 2
    assert capsys.readouterr().err == (
        "fluidswarm validate: --set network.loss=2: network.loss must be less than or equal "
        "to 1, got 2\n"
    )
    rc = main(monkeypatch, "validate", "fig3_circle_obstacle", "--seed", "-3")
    assert rc == 2
    assert "--seed -3: seed must be greater than or equal to 0" in capsys.readouterr().err


def test_a_time_step_beyond_the_cfl_limit_is_an_error_unless_allowed(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    path = unstable_file(tmp_path)
    assert main(monkeypatch, "validate", str(path)) == 2
    out = capsys.readouterr()
    assert out.out == ""
    assert f"fluidswarm validate: {path}:" in out.err
    assert "time.dt = 0.5 s exceeds the CFL limit 0.25 h / c0 = 0.025 s" in out.err
    assert out.err.rstrip().endswith("or pass --allow-unstable")

    assert main(monkeypatch, "validate", str(path), "--allow-unstable", "--resolved") == 0
    out = capsys.readouterr()
    line = tomlkeys.line_of(tomlkeys.key_lines(path.read_text()), ("time", "dt"))
    assert out.err.startswith(
        f"fluidswarm validate: warning: {path}:{line}: time.dt = 0.5 s exceeds the CFL"
    )
    assert tomllib.loads(out.out)["time"]["dt"] == 0.5
    assert "margin 0.05 (below 1: unstable, --allow-unstable)" in out.out
    # --strict: the warning is an error
    assert main(monkeypatch, "validate", str(path), "--allow-unstable", "--strict") == 2
    out = capsys.readouterr()
    assert out.out == "" and "(a warning; --strict makes it an error)" in out.err


def test_a_set_that_breaks_the_cfl_limit_is_blamed(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    rc = main(monkeypatch, "validate", "fig4_star", "--set", "time.dt=0.02")
    assert rc == 2
    assert capsys.readouterr().err.startswith(
        "fluidswarm validate: --set time.dt=0.02: time.dt = 0.02 s exceeds the CFL limit "
        "0.25 h / c0 = 0.0125 s"
    )


# -------------------------------------------------- every command that takes a scenario


@pytest.mark.parametrize("command", ["run", "sweep", "deploy", "validate"])
def test_allow_unstable_is_an_option_of(
    command: str, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as info:
        main(monkeypatch, command, "--help")
    assert info.value.code == 0
    assert "--allow-unstable" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv",
    [
        ["run", "fig3_circle", "--out", "o"],
        ["sweep", "fig3_circle", "--out", "o"],
        ["deploy", "fig3_circle", "--robots", "2"],
        ["validate", "fig3_circle"],
        ["field", "fig3_circle", "--sample", "in.csv", "--out", "o.csv"],
        ["fieldsvc", "fig3_circle"],
    ],
    ids=lambda a: a[0],
)
def test_an_unknown_scenario_name_lists_the_shipped_ones(
    argv: list[str],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(monkeypatch, *argv) == 2
    assert capsys.readouterr().err == (
        f"fluidswarm {argv[0]}: fig3_circle: no such scenario file, nor a shipped scenario "
        f"of that name (shipped: {SHIPPED})\n"
    )
    assert not (tmp_path / "o").exists()


@pytest.mark.processes
def test_run_takes_a_shipped_scenario_by_name(tmp_path: Path) -> None:
    tiny = ["--set", "swarm.count=4", "--set", "time.duration=0.05", "--quiet"]
    done = fluidswarm(tmp_path, "run", "fig3_circle_obstacle", "--out", "rec", *tiny)
    assert done.returncode == 0, done.stderr
    resolved = tomllib.loads((tmp_path / "rec" / "scenario.toml").read_text())
    assert (resolved["name"], resolved["swarm"]["count"]) == ("fig3_circle_obstacle", 4)


@pytest.mark.processes
def test_field_takes_a_shipped_scenario_by_name(tmp_path: Path) -> None:
    (tmp_path / "in.csv").write_text("x,y\n30,20\n5,20\n")
    done = fluidswarm(tmp_path, "field", "fig2_field", "--sample", "in.csv", "--out", "out.csv")
    assert done.returncode == 0, done.stderr
    assert len((tmp_path / "out.csv").read_text().splitlines()) == 3  # header and 2 points


@pytest.mark.processes
def test_sweep_refuses_an_unstable_cell_before_any_run(tmp_path: Path) -> None:
    out = tmp_path / "sw"
    argv = ["sweep", "fig3_circle_obstacle", "--set", "time.dt=0.01,0.5", "--out", str(out)]
    done = fluidswarm(tmp_path, *argv)
    assert done.returncode == 2
    assert "--set time.dt=0.5: time.dt = 0.5 s exceeds the CFL limit" in done.stderr
    assert not out.exists()


def test_sweep_and_deploy_pass_allow_unstable_on_to_their_runs(tmp_path: Path) -> None:
    cell = sweep_grid.expand(sweep_grid.parse_axes(["time.dt=0.5"]), [1])[0]
    args = argparse.Namespace(engine="inproc", record_every=10, allow_unstable=True)
    assert "--allow-unstable" in sweep_grid.cell_args(tmp_path / "s.toml", cell, tmp_path, args)
    args.allow_unstable = False
    assert "--allow-unstable" not in sweep_grid.cell_args(tmp_path / "s.toml", cell, tmp_path, args)
    args = argparse.Namespace(mode="lockstep", deadline=10.0, time_scale=None, allow_unstable=True)
    assert deploy_command.orchestrator_options(args)[-1] == "--allow-unstable"
    args.allow_unstable = False
    assert "--allow-unstable" not in deploy_command.orchestrator_options(args)


# ------------------------------------------------------------------ the entry point


@pytest.mark.processes
def test_version(tmp_path: Path) -> None:
    done = fluidswarm(tmp_path, "--version")
    assert done.returncode == 0
    assert done.stdout == f"fluidswarm {version('fluidswarm')}\n"


def test_the_command_line_is_parsed_from_its_argument_not_sys_argv(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """cli.main(argv) parses argv and leaves sys.argv as it was (build_parser takes the
    arguments; nothing is written into sys.argv for it to read back)."""
    monkeypatch.setattr(sys, "argv", ["fluidswarm", "render", "--not-an-option"])
    assert cli.main(["validate", "fig3_circle_obstacle"]) == 0
    assert sys.argv == ["fluidswarm", "render", "--not-an-option"]
    assert "fig3_circle_obstacle" in capsys.readouterr().out


HEAVY = ("pydantic", "shapely", "scipy")


@pytest.mark.processes
@pytest.mark.parametrize(
    "code",
    [
        "import fluidswarm.orchestrator.cli",
        "from fluidswarm.orchestrator import cli\ntry:\n    cli.main(['--version'])\n"
        "except SystemExit:\n    pass",
    ],
    ids=["import", "--version"],
)
def test_the_entry_point_loads_no_pydantic_shapely_or_scipy(code: str, tmp_path: Path) -> None:
    """Every robot process starts in orchestrator/cli.py: it must stay light."""
    done = subprocess.run(
        [sys.executable, "-c", f"{code}\nimport json, sys\nprint(json.dumps(sorted(sys.modules)))"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        check=True,
    )
    loaded = json.loads(done.stdout.strip().splitlines()[-1])
    assert "fluidswarm.orchestrator.cli" in loaded
    assert "fluidswarm.common.errors" in loaded  # ScenarioError, from its light module
    assert not [m for m in loaded if m.split(".")[0] in HEAVY]


# ------------------------------------------------------------ summary and warnings


def test_validate_prints_a_short_summary_by_default(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(monkeypatch, "validate", "fig3_circle_obstacle") == 0
    out = capsys.readouterr()
    lines = out.out.splitlines()
    assert lines[0] == "fig3_circle_obstacle: valid, 81 robots"
    assert len(lines) <= 12
    assert any(line.split()[:1] == ["CFL"] and "margin 2.5" in line for line in lines)
    assert lines[-2].split() == ["warnings", "none"] and "--resolved" in lines[-1]
    assert out.err == ""


def warned(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], *argv: str):
    """(exit status, stderr lines) of `fluidswarm validate ...`."""
    rc = main(monkeypatch, "validate", *argv)
    return rc, capsys.readouterr().err.splitlines()


def test_a_latency_that_outlives_every_beacon_is_a_warning_and_strict_an_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "late.toml"
    path.write_text(
        scenarios.path("fig3_circle_obstacle").read_text() + "\n[network]\nlatency = 5\n"
    )
    line = tomlkeys.line_of(tomlkeys.key_lines(path.read_text()), ("network", "latency"))
    rc, err = warned(monkeypatch, capsys, str(path))
    assert rc == 0
    assert err == [
        f"fluidswarm validate: warning: {path}:{line}: network.latency 5 (jitter 0) >= "
        "network.max_beacon_age 5: every beacon is forgotten as it is released, the robots "
        "hear nothing"
    ]
    rc, err = warned(monkeypatch, capsys, str(path), "--strict")
    assert rc == 2 and err[0].startswith(f"fluidswarm validate: {path}:{line}: network.latency 5")


def test_wall_clock_delays_are_ignored_outside_real_time_and_tick_delays_in_it(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    rc, err = warned(monkeypatch, capsys, "fig3_circle_obstacle", "--set", "network.latency_ms=20")
    assert rc == 0
    assert err == [
        "fluidswarm validate: warning: --set network.latency_ms=20: network.latency_ms = 20 is "
        "ignored by the in-process and lock-step engines: only --realtime reads it; these "
        "engines delay by network.latency (ticks)"
    ]
    rc, err = warned(
        monkeypatch, capsys, "fig3_circle_obstacle", "--set", "network.latency_ms=20", "--realtime"
    )
    assert rc == 0 and err == []
    rc, err = warned(
        monkeypatch, capsys, "fig3_circle_obstacle", "--set", "network.jitter=2", "--realtime"
    )
    assert rc == 0 and len(err) == 1
    assert "network.jitter = 2 is ignored by real time (--realtime)" in err[0]


def test_run_warns_about_an_ignored_key_naming_the_engine(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["consensus_grid", "--out", str(tmp_path / "r"), "--quiet", "--set",
            "network.jitter_ms=3", "--set", "time.duration=0.2"]  # fmt: skip
    monkeypatch.setattr(sys, "argv", ["fluidswarm"])
    assert cli.main(["run", *argv]) == 0
    err = capsys.readouterr().err.splitlines()
    assert err == [
        "fluidswarm run: warning: --set network.jitter_ms=3: network.jitter_ms = 3 is ignored "
        "by this engine (in process or lock-step): only --realtime reads it; these engines "
        "delay by network.jitter (ticks)"
    ]
    assert "warning: network.jitter_ms = 3 is ignored" in (tmp_path / "r" / "log.txt").read_text()
    monkeypatch.setattr(sys, "argv", ["fluidswarm"])
    assert cli.main(["run", *argv, "--strict"]) == 2


@pytest.mark.parametrize(("count", "word"), [(20, "cannot fill the curve"), (81, None)])
def test_a_band_the_swarm_cannot_fill_is_a_warning(
    count: int,
    word: str | None,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    rc, err = warned(monkeypatch, capsys, "fig3_circle_obstacle", "--set", f"swarm.count={count}")
    assert rc == 0
    if word is None:
        assert err == []
    else:
        assert (
            len(err) == 1
            and word in err[0]
            and "pattern.band: the band holds 56.5 robots" in err[0]
        )
        assert "2.83 times the swarm" in err[0]


def test_an_unexpected_exception_is_one_line_naming_it_and_the_file_with_its_traceback(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    def broken(args: argparse.Namespace) -> int:
        raise KeyError("boom")

    monkeypatch.setattr(validate, "main", broken)
    monkeypatch.setattr("tempfile.tempdir", str(tmp_path))
    monkeypatch.delenv("FLUIDSWARM_DEBUG", raising=False)
    rc, err = warned(monkeypatch, capsys, "fig3_circle_obstacle")
    assert rc == 3 and len(err) == 1
    assert err[0].startswith("fluidswarm validate: unexpected error: KeyError: 'boom' in ")
    (saved,) = tmp_path.glob("fluidswarm-validate-error-*.txt")
    assert str(saved) in err[0] and "Traceback" in saved.read_text()
    assert "raise KeyError" in saved.read_text()
    monkeypatch.setattr(sys, "argv", ["fluidswarm"])
    with pytest.raises(KeyError):
        cli.main(["--debug", "validate", "fig3_circle_obstacle"])


@pytest.mark.parametrize(
    ("start", "says"),
    [
        ({"kind": "grid", "origin": [1, 1], "rows": 2, "cols": 3},
         "swarm.count: 9 robots but swarm.start has only 6 start slots; a grid has "
         "swarm.start.rows x swarm.start.cols slots (2 x 3): raise them (e.g. rows = 3 for "
         "cols = 3) or lower swarm.count"),
        ({"kind": "points", "points": [[1, 1], [2, 2]]},
         "swarm.count: 9 robots but swarm.start has only 2 start slots; give 9 points in "
         "swarm.start.points (2 now) or lower swarm.count"),
        ({"kind": "random", "region": [[1, 1], [3, 3]], "min_separation": 1.5},
         "enlarge the region, lower min_separation or lower swarm.count"),
    ],
    ids=["grid", "points", "random"],
)  # fmt: skip
def test_more_robots_than_start_slots_says_which_keys_make_more(start: dict, says: str) -> None:
    from fluidswarm.common.errors import ScenarioError
    from fluidswarm.orchestrator.api import load_scenario as api_load

    data = {
        "name": "slots",
        "domain": {"outer": [[0, 0], [20, 0], [20, 20], [0, 20]]},
        "pattern": {"kind": "circle", "center": [12, 12], "radius": 4},
        "swarm": {"count": 9, "start": start},
    }
    with pytest.raises(ScenarioError) as info:
        api_load(data)
    assert says in str(info.value)
