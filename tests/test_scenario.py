"""Scenario files: every shipped one loads, defaults resolve, and every validation rule
gives an error in the file's words: the key as written in TOML, the problem, the
allowed values, the line, "did you mean" for a near miss; a --set is blamed for its
own errors; a time step beyond the CFL limit is refused."""

from __future__ import annotations

import copy
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest

from fluidswarm import scenarios
from fluidswarm.agent.radio import Radio, RadioModel
from fluidswarm.common import errors, geometry, tomlkeys
from fluidswarm.common.scenario import (
    Network,
    ScenarioError,
    cfl_problem,
    find_scenario,
    load_scenario,
    parse_override,
    scenario_from_dict,
)
from fluidswarm.orchestrator import loading

SCENARIOS = sorted(Path(__file__).resolve().parent.parent.joinpath("scenarios").glob("*.toml"))

BASE = {
    "name": "t",
    "seed": 3,
    "domain": {
        "outer": [[0, 0], [40, 0], [40, 40], [0, 40]],
        "obstacles": [[[15.5, 16], [18.5, 16], [18.5, 24], [15.5, 24]]],
    },
    "pattern": {"kind": "circle", "center": [30, 20], "radius": 6.5, "band": 1.0},
    "swarm": {
        "count": 81,
        "start": {"kind": "grid", "origin": [2, 16], "rows": 9, "cols": 9, "spacing": 1.0},
    },
}


def with_change(path: str, value, base=BASE) -> dict:
    data = copy.deepcopy(base)
    node = data
    keys = path.split(".")
    for k in keys[:-1]:
        node = node[int(k)] if isinstance(node, list) else node.setdefault(k, {})
    node[keys[-1]] = value
    return data


def error_of(data: dict) -> str:
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(data, "test.toml")
    return str(info.value)


def file_error(tmp_path: Path, text: str, overrides: dict | None = None, **kw) -> str:
    """The error of loading `text` as a scenario file (its lines say where)."""
    path = tmp_path / "scen.toml"
    path.write_text(text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path, overrides, **kw)
    return str(info.value)


FIG3 = Path(__file__).resolve().parent.parent / "scenarios" / "fig3_circle_obstacle.toml"


def line_with(text: str, fragment: str) -> int:
    """The 1-based number of the first line of `text` that holds `fragment`."""
    return next(i for i, line in enumerate(text.splitlines(), 1) if fragment in line)


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.stem)
def test_shipped_scenarios_load(path: Path) -> None:
    scn = load_scenario(path)
    assert scn.name == path.stem
    assert len(geometry.start_positions(scn)) == scn.swarm.count


def test_defaults_are_resolved_from_equations_md() -> None:
    scn = scenario_from_dict(BASE)
    assert scn.sph.mass == 1.5 * scn.sph.rho0 * scn.sph.h**2  # d0 = 1.22 h, the calibration
    assert scn.sph.eta == pytest.approx(0.1 * scn.sph.h)
    assert scn.control.comm_range == pytest.approx(2 * scn.sph.h)
    v_max = scn.control.c1 / scn.control.c2
    assert scn.sound_speed0 == pytest.approx(10 * v_max)
    assert (scn.sph.density, scn.sph.sound_speed, scn.sph.clip_negative_pressure) == (
        "summation",
        "per_robot",
        True,
    )


def test_resolved_toml_round_trips() -> None:
    scn = scenario_from_dict(BASE)
    again = scenario_from_dict(tomllib.loads(scn.to_toml()))
    assert again == scn
    assert "mass" in tomllib.loads(scn.to_toml())["sph"]


def test_override_sets_nested_key_and_is_validated() -> None:
    src = Path(SCENARIOS[0])
    key, value = parse_override("network.loss=0.25")
    assert (key, value) == ("network.loss", 0.25)
    scn = load_scenario(src, {key: value})
    assert scn.network.loss == 0.25
    with pytest.raises(ScenarioError, match=r"network\.loss"):
        load_scenario(src, {"network.loss": 1.5})


def test_unknown_key() -> None:
    msg = error_of(with_change("sph.hh", 1.0))
    assert msg == "test.toml: unknown key sph.hh (did you mean sph.h?)"


def test_unknown_key_far_from_any_lists_the_allowed_ones() -> None:
    msg = error_of(with_change("sph.viscosity", 1.0))
    assert msg.startswith("test.toml: unknown key sph.viscosity: [sph] takes h, mass, rho0,")
    assert "did you mean" not in msg
    msg = error_of(with_change("pattern.points", 5))  # a star's key on a circle
    assert 'unknown key pattern.points: [pattern] with kind = "circle" takes kind,' in msg


def test_unknown_top_level_table() -> None:
    msg = error_of(with_change("physics", {"x": 1}))
    assert msg.startswith("test.toml: unknown key physics: the top level takes name, seed,")


def test_wrong_type() -> None:
    msg = error_of(with_change("sph.h", "one"))
    assert msg == "test.toml: sph.h must be a number, got 'one'"
    assert error_of(with_change("sph", 3)) == "test.toml: sph must be a table, got 3"
    assert "swarm.count must be an integer, got 1.5" in error_of(with_change("swarm.count", 1.5))


def test_wrong_range() -> None:
    msg = error_of(with_change("sph.h", -1.0))
    assert msg == "test.toml: sph.h must be greater than 0, got -1.0"
    msg = error_of(with_change("network.loss", 2.0))
    assert msg == "test.toml: network.loss must be less than or equal to 1, got 2.0"
    msg = error_of(with_change("sph.h", float("inf")))
    assert msg == "test.toml: sph.h must be a finite number, got inf"


def test_missing_required_key() -> None:
    data = copy.deepcopy(BASE)
    del data["pattern"]["radius"]
    msg = error_of(data)
    assert msg == "test.toml: required key pattern.radius is missing"


def test_bad_enum_names_choices() -> None:
    msg = error_of(with_change("sph.density", "magic"))
    assert msg == "test.toml: sph.density must be one of summation, continuity, got 'magic'"
    msg = error_of(with_change("field.order", 3))
    assert msg == "test.toml: field.order must be one of 1, 2, got 3"


def test_unknown_kind_says_the_kinds() -> None:
    msg = error_of(with_change("pattern.kind", "square"))
    assert msg == "test.toml: pattern.kind must be one of circle, star, polyline, got 'square'"
    msg = error_of(with_change("swarm.start.kind", "gird"))
    assert msg == (
        "test.toml: swarm.start.kind must be one of grid, points, random, got 'gird' "
        "(did you mean grid?)"
    )


def test_missing_kind_says_which_key_and_its_values() -> None:
    start = {"origin": [2, 16], "rows": 9, "cols": 9}
    msg = error_of(with_change("swarm.start", start))
    assert msg == "test.toml: required key swarm.start.kind is missing: one of grid, points, random"
    msg = error_of(with_change("swarm.start", 3))
    assert msg == "test.toml: swarm.start must be a table, got 3"


def test_errors_inside_one_element_are_one_message() -> None:
    # Pydantic reports each of the four vertices (domain.obstacles.0.0 .. 0.3).
    msg = error_of(with_change("domain.obstacles", [[1, 2, 3, 4]]))
    assert msg == (
        "test.toml: domain.obstacles[0] must be a list of at least 3 points [x, y], "
        "got [1, 2, 3, 4]"
    )
    msg = error_of(with_change("domain.obstacles", [[[1, 2], [3, 4]]]))
    assert msg.endswith(
        "domain.obstacles[0] must be a list of at least 3 points [x, y], got [[1, 2], [3, 4]]"
    )
    msg = error_of(with_change("pattern.center", [1, "a"]))
    assert msg == "test.toml: pattern.center must be a point [x, y] of finite numbers, got [1, 'a']"
    start = {"kind": "random", "region": [[1, 2]]}
    msg = error_of(with_change("swarm.start", start))
    assert (
        msg == "test.toml: swarm.start.region must be two points [[x0, y0], [x1, y1]], got [[1, 2]]"
    )


def test_fault_keys_are_written_as_in_toml() -> None:
    """faults[i] everywhere (pydantic says faults.0 and faults.0.kill)."""
    faults = [
        {"kind": "kill", "at": 1.0, "robots": [1]},
        {"kind": "kill", "at": 1.0, "robots": ["a", -1]},
        {"kind": "freeze", "at": 1.0, "robots": [2]},
    ]
    msg = error_of(copy.deepcopy(BASE) | {"faults": faults})
    assert msg.splitlines() == [
        "test.toml: faults[1].robots must be a list of integers >= 0, got ['a', -1]",
        "test.toml: required key faults[2].duration is missing",
    ]
    faults = [{"kind": "kill", "at": 1.0, "robots": [1], "fraction": 0.1}]
    msg = error_of(copy.deepcopy(BASE) | {"faults": faults})
    assert msg == "test.toml: faults[0]: give exactly one of robots = [slots] or fraction"
    msg = error_of(copy.deepcopy(BASE) | {"faults": [{"kind": "kill", "at": 1.0, "robots": [81]}]})
    assert msg.startswith("test.toml: faults[0].robots: slot 81 does not exist")


def test_a_validator_message_gets_its_full_key() -> None:
    star = {"kind": "star", "center": [30, 20], "outer_radius": 4, "inner_radius": 5}
    msg = error_of(with_change("pattern", star))
    assert msg == "test.toml: pattern.inner_radius must be smaller than outer_radius"
    line = {"kind": "polyline", "points": [[26, 20], [34, 20]], "closed": True}
    msg = error_of(with_change("pattern", line))
    assert (
        msg
        == "test.toml: pattern.points: a closed polyline (closed = true) needs at least 3 points"
    )


def test_every_problem_is_one_line_naming_the_source() -> None:
    data = with_change("sph.hh", 1, with_change("network.loss", 2.0))
    data["pattern"]["kind"] = "square"
    lines = error_of(data).splitlines()
    assert len(lines) == 3
    assert all(line.startswith("test.toml: ") for line in lines)


def test_the_error_type_is_light_and_one() -> None:
    assert ScenarioError is errors.ScenarioError
    assert issubclass(ScenarioError, ValueError)


# ------------------------------------------------------------ lines in the TOML file

TRICKY = """\
# a comment [not.a.table]
name = "x"
"quoted key" = 1
sph.h = 1.0

[domain]
outer = [[0, 0], [40, 0], [40, 40], [0, 40]]
obstacles = [
    [[15.5, 16], [18.5, 16], [18.5, 24], [15.5, 24]],  # one, [[faults]] not a header
    [[1, 2], [3, 4], [5, 6]],
]
note = \"\"\"
[fake]
x = 1
\"\"\"
tricky = "a # not a comment ["

[[faults]]
kind = "kill"

[[faults]]
kind = "freeze"
robots = [1,
  2]
"""


def test_key_lines_of_a_tricky_file() -> None:
    lines = tomlkeys.key_lines(TRICKY)
    assert tomllib.loads(TRICKY)  # it is valid TOML
    assert lines[("name",)] == 2
    assert lines[("quoted key",)] == 3
    assert lines[("sph", "h")] == 4
    assert lines[("domain",)] == 6
    assert lines[("domain", "obstacles")] == 8
    assert lines[("domain", "obstacles", 0)] == 9
    assert lines[("domain", "obstacles", 1)] == 10
    assert lines[("domain", "note")] == 12
    assert lines[("domain", "tricky")] == 16
    assert ("fake",) not in lines and ("domain", "x") not in lines
    assert ("not", "a", "table") not in lines
    assert lines[("faults", 0)] == 18 and lines[("faults", 0, "kind")] == 19
    assert lines[("faults", 1)] == 21 and lines[("faults", 1, "robots")] == 23
    assert lines[("faults", 1, "robots", 1)] == 24
    assert not any(k[0] == "faults" and len(k) > 1 and k[1] == 2 for k in lines)


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.stem)
def test_every_line_the_scan_gives_holds_its_key(path: Path) -> None:
    """No guessed line: each recorded key is written on its line, and every table and
    key of the file is found."""
    text = path.read_text()
    lines = tomlkeys.key_lines(text)
    source = text.splitlines()
    for key, line in lines.items():
        if isinstance(key[-1], int) and lines.get(key[:-1]) != line:
            # An element on a line of its own in a multi-line array: after the array's key.
            assert line > lines[key[:-1]] and source[line - 1].strip(), (key, line)
            continue
        name = next(p for p in reversed(key) if isinstance(p, str))
        assert name in source[line - 1], (key, line)
    data = tomllib.loads(text)
    written = {(t, k) for t, v in data.items() if isinstance(v, dict) for k in v}
    written |= {(t,) for t, v in data.items() if not isinstance(v, dict)}
    assert written <= set(lines)


def test_line_of_falls_back_to_the_enclosing_key_or_none() -> None:
    lines = tomlkeys.key_lines(TRICKY)
    assert tomlkeys.line_of(lines, ("domain", "safety_margin")) == 6  # missing: its table
    assert tomlkeys.line_of(lines, ("faults", 1, "duration")) == 21
    assert tomlkeys.line_of(lines, ("time", "dt")) is None  # no [time]: no guess


def test_key_text() -> None:
    assert tomlkeys.key_text(("faults", 1, "robots")) == "faults[1].robots"
    assert tomlkeys.key_text(("domain", "obstacles", 0)) == "domain.obstacles[0]"
    assert tomlkeys.key_text(("a b", "c")) == '"a b".c'
    assert tomlkeys.split_key_text("faults[0].robots: slot 9") == (
        ("faults", 0, "robots"),
        ": slot 9",
    )
    assert tomlkeys.split_key_text("(x) y") is None


def test_file_errors_give_the_line(tmp_path: Path) -> None:
    text = FIG3.read_text()
    text = text.replace('kind = "circle"', 'kind = "square"').replace("dt = ", "dtt = ")
    file = tmp_path / "scen.toml"
    lines = file_error(tmp_path, text).splitlines()
    assert lines == [
        f"{file}:{line_with(text, 'square')}: pattern.kind must be one of circle, star, "
        "polyline, got 'square'",
        f"{file}:{line_with(text, 'dtt =')}: unknown key time.dtt (did you mean time.dt?)",
    ]
    # A missing key: the line of its table; inside an inline table: the table's line.
    text = FIG3.read_text().replace("radius = 4.5\n", "")
    msg = file_error(tmp_path, text)
    assert msg == f"{file}:{line_with(text, '[pattern]')}: required key pattern.radius is missing"
    text = FIG3.read_text().replace('kind = "grid", ', "")
    assert file_error(tmp_path, text) == (
        f"{file}:{line_with(text, 'start =')}: required key swarm.start.kind is missing: "
        "one of grid, points, random"
    )


def test_geometry_errors_give_the_line(tmp_path: Path) -> None:
    text = FIG3.read_text().replace("band = 1.5", "band = 9.0")
    msg = file_error(tmp_path, text)
    where = f"{tmp_path / 'scen.toml'}:{line_with(text, 'band = 9.0')}"
    assert msg.startswith(f"{where}: pattern.band: the pattern band")


def test_not_toml_gives_the_line(tmp_path: Path) -> None:
    msg = file_error(tmp_path, 'name = "x"\n[domain\n')
    assert msg.startswith(f"{tmp_path / 'scen.toml'}:2: not valid TOML: ")


# ------------------------------------------------------------- --set: blame the option


def test_a_set_typo_blames_the_option() -> None:
    key, value = parse_override("network.los=0.1")
    with pytest.raises(ScenarioError) as info:
        load_scenario(FIG3, {key: value}, blame={key: "--set network.los=0.1"})
    assert str(info.value) == (
        "--set network.los=0.1: unknown key network.los (did you mean network.loss?)"
    )


def test_a_bad_set_value_blames_the_option() -> None:
    with pytest.raises(ScenarioError) as info:
        load_scenario(FIG3, {"network.loss": 1.5})  # no blame given: said as --set
    assert str(info.value) == (
        "--set network.loss=1.5: network.loss must be less than or equal to 1, got 1.5"
    )
    with pytest.raises(ScenarioError) as info:
        load_scenario(FIG3, {"seed": -1}, blame={"seed": "--seed -1"})
    assert str(info.value) == "--seed -1: seed must be greater than or equal to 0, got -1"
    with pytest.raises(ScenarioError) as info:  # a check across keys, on the --set key
        load_scenario(FIG3, {"swarm.count": 100})
    assert str(info.value).startswith("--set swarm.count=100: swarm.count: 100 robots but")


def test_an_error_a_set_only_contributed_to_names_both(tmp_path: Path) -> None:
    msg = file_error(tmp_path, FIG3.read_text(), {"pattern.radius": 15.0})
    band = line_with(FIG3.read_text(), "band =")
    assert msg.startswith(f"{tmp_path / 'scen.toml'}:{band} (with --set pattern.radius=15.0): ")
    assert "pattern.band: the pattern band leaves the domain" in msg


def test_set_syntax_errors_name_the_option() -> None:
    with pytest.raises(ScenarioError, match=r"^--set network\.loss: expected KEY=VALUE"):
        parse_override("network.loss")
    with pytest.raises(ScenarioError, match=r"^--set =3: no key before '='"):
        parse_override("=3")
    with pytest.raises(ScenarioError) as info:
        load_scenario(FIG3, {"swarm.count.x": 1})
    assert str(info.value) == (
        "--set swarm.count.x=1: swarm.count is not a table (it is 81), so it has no key x"
    )
    with pytest.raises(ScenarioError, match=r"^--set network\.\.loss=0\.1: 'network\.\.loss' is"):
        load_scenario(FIG3, {"network..loss": 0.1})


def test_a_value_that_is_no_toml_is_a_string() -> None:
    assert parse_override("sph.density=continuity") == ("sph.density", "continuity")
    assert parse_override("control.max_speed=2") == ("control.max_speed", 2)


# ------------------------------------------------------------------- the time step


def sph_scenarios() -> list[Path]:
    """The shipped scenarios of the paper's law: the CFL limit and the band are its."""
    paths = [p for p in SCENARIOS if load_scenario(p).controller.is_sph]
    assert {"fig3_circle_obstacle", "fig4_star"} <= {p.stem for p in paths}
    assert {"consensus_grid", "flocking_obstacles"}.isdisjoint(p.stem for p in paths)
    return paths


def test_shipped_scenarios_are_within_the_cfl_limit() -> None:
    for path in SCENARIOS:  # a controller without the SPH sound speed has no CFL limit
        assert cfl_problem(load_scenario(path, check_cfl=True)) is None, path.stem
    for path in sph_scenarios():
        scn = load_scenario(path, check_cfl=True)
        assert scn.time.dt <= scn.dt_limit, path.stem


def test_cfl_limit_is_a_quarter_h_over_c0() -> None:
    scn = scenario_from_dict(BASE)
    assert scn.sound_speed0 == pytest.approx(10.0)  # c0 = 10 v_max, v_max = 1
    assert scn.dt_limit == pytest.approx(0.025)
    slow = scenario_from_dict(with_change("control.c2", 0.5, with_change("sph.h", 0.8)))
    assert slow.dt_limit == pytest.approx(0.25 * 0.8 / 20.0)


def test_a_time_step_beyond_the_cfl_limit_is_an_error(tmp_path: Path) -> None:
    text = FIG3.read_text().replace("dt = 0.01", "dt = 0.5")
    msg = file_error(tmp_path, text, check_cfl=True)
    assert msg.startswith(
        f"{tmp_path / 'scen.toml'}:{line_with(text, 'dt = 0.5')}: time.dt = 0.5 s exceeds "
        "the CFL limit 0.25 h / c0 = 0.025 s (h = 1 m, c0 = sqrt(200 g max_depth) = 10 m/s)"
    )
    assert msg.endswith("use time.dt <= 0.025 or pass --allow-unstable")
    (tmp_path / "ok.toml").write_text(text)
    assert load_scenario(tmp_path / "ok.toml").time.dt == 0.5  # unchecked when not asked
    assert "exceeds the CFL limit" in str(cfl_problem(load_scenario(tmp_path / "ok.toml")))


def test_the_cfl_error_blames_the_set_that_caused_it() -> None:
    with pytest.raises(ScenarioError, match=r"^--set time\.dt=0\.03: time\.dt = 0\.03 s exceeds"):
        load_scenario(FIG3, {"time.dt": 0.03}, check_cfl=True)
    # c0 doubles with c1 / c2: the limit halves below dt = 0.01 for c2 = 0.2.
    with pytest.raises(ScenarioError, match=r"^--set control\.c2=0\.2: time\.dt = 0\.01 s"):
        load_scenario(FIG3, {"control.c2": 0.2}, check_cfl=True)


def test_the_documented_limit_itself_is_allowed() -> None:
    scn = load_scenario(FIG3, {"time.dt": 0.025}, check_cfl=True)
    assert cfl_problem(scn) is None
    assert cfl_problem(load_scenario(FIG3, {"time.dt": 0.0251})) is not None


# ------------------------------------------------------------ shipped scenarios by name


def test_a_shipped_scenario_is_found_by_name(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert find_scenario("fig3_circle_obstacle") == scenarios.path("fig3_circle_obstacle")
    assert find_scenario("fig4_star.toml") == scenarios.path("fig4_star")
    assert load_scenario("fig3_offset").name == "fig3_offset"
    assert scenarios.names() == [p.stem for p in SCENARIOS]


def test_an_existing_path_wins_over_a_shipped_name(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    mine = FIG3.read_text().replace('name = "fig3_circle_obstacle"', 'name = "mine"')
    (tmp_path / "fig3_circle_obstacle").write_text(mine)
    assert load_scenario("fig3_circle_obstacle").name == "mine"


def test_an_unknown_name_lists_the_shipped_scenarios(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ScenarioError) as info:
        load_scenario("fig3_circle")
    assert str(info.value) == (
        "fig3_circle: no such scenario file, nor a shipped scenario of that name (shipped: "
        + ", ".join(p.stem for p in SCENARIOS)
        + ")"
    )
    with pytest.raises(ScenarioError, match=r"^sub/fig3_circle_obstacle: no such scenario"):
        load_scenario("sub/fig3_circle_obstacle")  # a path is never taken for a name


def test_self_intersecting_outer_polygon() -> None:
    msg = error_of(with_change("domain.outer", [[0, 0], [40, 40], [40, 0], [0, 40]]))
    assert "domain.outer" in msg and "self-intersecting" in msg


def test_self_intersecting_obstacle() -> None:
    bowtie = [[15, 16], [18, 24], [18, 16], [15, 24]]
    msg = error_of(with_change("domain.obstacles", [bowtie]))
    assert "domain.obstacles[0]" in msg and "self-intersecting" in msg


@pytest.mark.parametrize(
    ("key", "value", "said"),
    [
        (
            "domain.obstacles",
            [[[15.5, 16], [18.5, 16], [18.5, 24], [18.5, 24], [15.5, 24]]],
            "domain.obstacles[0]: vertices 2 and 3 are the same point (18.5, 24)",
        ),
        (
            "domain.outer",
            [[0, 0], [40, 0], [40, 40], [0, 40], [0, 0]],
            "domain.outer: vertices 4 and 0 are the same point (0, 0) "
            "(the polygon closes itself: give its first vertex once)",
        ),
        (
            "domain.movers",
            [{"polygon": [[0, 0], [1, 0], [1, 0], [1, 1]], "waypoints": [[30, 30], [30, 32]],
              "speed": 1.0}],
            "domain.movers[0].polygon: vertices 1 and 2 are the same point (1, 0)",
        ),
    ],
    ids=["obstacle", "outer closed twice", "mover"],
)  # fmt: skip
def test_a_zero_length_edge_is_refused(key: str, value: list, said: str) -> None:
    """Shapely takes a repeated vertex for a valid ring; the walls' contact model would
    divide by the edge's zero length (NaN distances)."""
    assert error_of(with_change(key, value)) == f"test.toml: {said}"


def test_a_zero_length_edge_is_said_at_its_line(tmp_path: Path) -> None:
    text = FIG3.read_text()
    obstacle = "[[15.5, 16], [18.5, 16], [18.5, 24], [15.5, 24]]"
    assert obstacle in text
    text = text.replace(obstacle, "[[15.5, 16], [18.5, 16], [18.5, 16], [18.5, 24], [15.5, 24]]")
    assert file_error(tmp_path, text) == (
        f"{tmp_path / 'scen.toml'}:{line_with(text, 'obstacles =')}: domain.obstacles[0]: "
        "vertices 1 and 2 are the same point (18.5, 16)"
    )


def test_obstacle_outside_domain() -> None:
    msg = error_of(with_change("domain.obstacles", [[[38, 16], [45, 16], [45, 24], [38, 24]]]))
    assert "domain.obstacles[0]" in msg and "outside the domain" in msg


def test_band_crossing_obstacle() -> None:
    msg = error_of(with_change("domain.obstacles", [[[22, 18], [24, 18], [24, 22], [22, 22]]]))
    assert "pattern.band" in msg and "crosses" in msg and "obstacles[0]" in msg


def test_band_leaving_domain() -> None:
    msg = error_of(with_change("pattern.radius", 15.0))
    assert "pattern.band" in msg and "leaves the domain" in msg


def test_band_filling_interior() -> None:
    data = with_change("pattern.band", 3.0, with_change("pattern.radius", 2.5))
    msg = error_of(data)
    assert "pattern.band" in msg and "interior" in msg


def test_robot_starting_inside_obstacle() -> None:
    msg = error_of(with_change("swarm.start.origin", [12, 16]))
    assert "swarm.start" in msg and "inside an obstacle" in msg


def test_robot_starting_outside_domain() -> None:
    msg = error_of(with_change("swarm.start.origin", [-3, 16]))
    assert "swarm.start" in msg and "outside the domain" in msg


def test_more_robots_than_start_slots() -> None:
    msg = error_of(with_change("swarm.count", 82))
    assert "swarm.count" in msg and "82" in msg and "81 start slots" in msg


def test_star_radii_order() -> None:
    data = with_change(
        "pattern",
        {"kind": "star", "center": [30, 20], "outer_radius": 4, "inner_radius": 5, "band": 0.5},
    )
    assert "inner_radius" in error_of(data)


def test_interior_max_must_be_inside_pattern() -> None:
    msg = error_of(with_change("pattern.interior_max", [10.0, 10.0]))
    assert "pattern.interior_max" in msg


def test_comm_range_shorter_than_kernel_support() -> None:
    """The sph controller's own check, asked when a run loads the scenario (the model
    alone accepts it: another controller may well hear less than 2 h)."""
    data = with_change("control.comm_range", 1.5)
    assert scenario_from_dict(data).control.comm_range == 1.5
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(data, "test.toml", resolve=loading.resolver())
    msg = str(info.value)
    assert msg.startswith("test.toml: control.comm_range (1.5) must be >= 2 h") and "2 h" in msg


def test_random_start_is_seeded_and_avoids_obstacles() -> None:
    start = {"kind": "random", "region": [[10, 10], [22, 30]]}
    a = scenario_from_dict(with_change("swarm.start", start))
    b = scenario_from_dict(with_change("swarm.start", start))
    c = scenario_from_dict(with_change("seed", 4, with_change("swarm.start", start)))
    pa, pb, pc = (geometry.start_positions(s) for s in (a, b, c))
    assert np.array_equal(pa, pb)
    assert not np.array_equal(pa, pc)
    inside = (pa[:, 0] > 15.5) & (pa[:, 0] < 18.5) & (pa[:, 1] > 16) & (pa[:, 1] < 24)
    assert not inside.any()
    assert pa[:, 0].min() >= 10 and pa[:, 0].max() <= 22


def test_safety_margin_grows_obstacles() -> None:
    scn = scenario_from_dict(with_change("domain.safety_margin", 0.5))
    grown = geometry.grown_obstacles(scn)
    assert grown.area == pytest.approx(4 * 9)  # 3 x 8 grown by 0.5 with mitred corners
    assert geometry.free_space(scn).area == pytest.approx(39 * 39 - 36)


def test_band_capacity_of_shipped_scenarios() -> None:
    # docs/scenarios.md, "Band capacity": the band holds the swarm at 2 band L between
    # 0.6 and 0.85 N d0^2, d0 = sqrt(m / rho0) the rest spacing the robots start at.
    for path in sph_scenarios():
        scn = load_scenario(path)
        if path.stem.startswith("fig2"):
            continue
        d0_sq = scn.sph.mass / scn.sph.rho0
        if scn.swarm.start.kind == "grid":
            assert scn.swarm.start.spacing**2 == pytest.approx(d0_sq, rel=0.01), path.stem
        assert scn.rest_spacing**2 == pytest.approx(d0_sq)
        capacity = geometry.band_capacity(scn)
        assert capacity == pytest.approx(2 * scn.pattern.band * geometry.curve_length(scn) / d0_sq)
        cap = capacity / scn.swarm.count
        assert 0.6 <= cap <= 0.85, (path.stem, cap)


@pytest.mark.parametrize(("latency", "jitter", "deaf"), [(4, 0, False), (5, 0, True), (6, 1, True)])
def test_a_latency_the_beacon_age_cannot_hold_is_warned_and_really_deafens(
    latency: int, jitter: int, deaf: bool
) -> None:
    """The warning says what the radio does: at latency - jitter >= max_beacon_age (5) a
    robot never holds a beacon."""
    net = Network(latency=latency, jitter=jitter)
    assert bool(net.warnings()) == deaf
    if deaf:
        assert "hear nothing" in net.warnings()[0]
    scn = scenario_from_dict(
        copy.deepcopy(BASE) | {"network": {"latency": latency, "jitter": jitter}}
    )
    radio = Radio(RadioModel.from_scenario(scn), np.array([0]), 2, 6)
    held = 0
    for k in range(40):
        radio.hear(k, np.array([0]), np.array([1]), np.ones((1, 6)))
        held += int(radio.inbox(k + 1).valid.sum())
    assert (held == 0) == deaf


def test_latency_plus_jitter_at_the_beacon_age_is_warned() -> None:
    assert "later beacons" in Network(latency=3, jitter=2).warnings()[0]
    assert Network(latency=3, jitter=1).warnings() == []


@pytest.mark.parametrize("name", scenarios.names())
def test_every_shipped_scenario_s_resolved_toml_reads_back_the_same_and_stays_short(
    name: str,
) -> None:
    """common/tomlwrite.py: what tomllib reads back is what was dumped (floats by repr),
    with at most one point per line."""
    from fluidswarm.orchestrator import loading

    scn = loading.load(name)
    text = scn.to_toml()
    assert tomllib.loads(text) == scn.to_dict()
    assert max(len(line) for line in text.splitlines()) <= 100
    alone = re.compile(r"^\s*-?[0-9.e+-]+,?$")  # a number on a line of its own
    assert not any(alone.match(line) for line in text.splitlines())
