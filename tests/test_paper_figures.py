"""The paper's claims, run end to end through `fluidswarm run` (in-process engine):
Fig. 3 (split around the obstacle, regroup, spread along the circle), the offset start
(the whole group goes round one side), Fig. 4 (324 robots, star), Fig. 3 over a
lossy, late radio, Fig. 3 with 10% of the robots killed on the way (sensing on), and a
mover crossing the formed circle.
Each run writes a full record; the criteria read its metrics.json. The runs are child
`fluidswarm run` processes, two at a time (the machine's two cores), started as soon as
the module's first test asks for one: only the runs of the selected tests.
"""

from __future__ import annotations

import json
import subprocess
import sys
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
import shapely

from fluidswarm.common.band import in_band
from fluidswarm.common.geometry import band_polygon
from fluidswarm.common.movers import MoverPath
from fluidswarm.common.scenario import load_scenario
from fluidswarm.orchestrator.lab.record import load_trajectory

pytestmark = pytest.mark.processes  # each run is a `fluidswarm run` child process

SCENARIOS = Path(__file__).resolve().parent.parent / "scenarios"
RUNS: dict[str, tuple[str, ...]] = {
    # fig3 with robots of radius 0.3 h (discs that must not overlap): no two of its
    # robots ever come within 0.6 h, so the run is the shipped scenario's, bit for bit
    # (docs/results.md, "Finite robots"), and it checks the contacts as well.
    "fig3": ("fig3_circle_obstacle", "swarm.radius=0.3"),
    "fig3_offset": ("fig3_offset",),
    "fig4": ("fig4_star",),
    "fig3_lossy": ("fig3_circle_obstacle", "network.loss=0.2", "network.latency=3", "seed=3"),
    # 60 of the scenario's 100 s: the criteria hold by then (docs/results.md, "Failures").
    "fig3_failure": ("fig3_failure", "time.duration=60"),
    # The mover leaves the band at ~31 s; 40 of the 65 s (docs/results.md, "A mover").
    "fig3_crossing": ("fig3_crossing", "time.duration=40"),
}
"""Each run: the shipped scenario and its --set options."""
LONGEST_FIRST = ("fig4", "fig3_failure", "fig3_lossy", "fig3", "fig3_crossing", "fig3_offset")


def needs(*keys: str) -> pytest.MarkDecorator:
    """The runs a test reads (the fixture starts only those of the selected tests)."""
    return pytest.mark.runs(*keys)


@pytest.fixture(scope="module")
def records(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory):
    """key -> a Future of the run record's directory (`.result()` waits for the run)."""
    wanted = {
        key
        for item in request.session.items
        if item.module is request.module
        for mark in item.iter_markers("runs")
        for key in mark.args
    }
    pool = ThreadPoolExecutor(max_workers=2)
    futures: dict[str, Future] = {}
    for key in (k for k in LONGEST_FIRST if k in wanted):
        scenario, *sets = RUNS[key]
        out = tmp_path_factory.mktemp(key)
        argv = [sys.executable, "-m", "fluidswarm.orchestrator.cli", "run"]
        argv += [str(SCENARIOS / f"{scenario}.toml"), "--out", str(out), "--quiet"]
        argv += [a for s in sets for a in ("--set", s)]
        futures[key] = pool.submit(_run, argv, out)
    yield futures
    for f in futures.values():
        f.cancel()
    pool.shutdown(wait=True)


def _run(argv: list[str], out: Path) -> Path:
    done = subprocess.run(argv, capture_output=True, text=True, timeout=1800)
    assert done.returncode == 0, f"{argv}:\n{done.stdout}\n{done.stderr}"
    return out


def metrics_of(out: Path) -> dict:
    return json.loads((out / "metrics.json").read_text())


def assert_formed_circle(m: dict, scn_name: str) -> None:
    scn = load_scenario(SCENARIOS / f"{scn_name}.toml")
    h, band = scn.sph.h, scn.pattern.band
    assert m["in_band_fraction"] >= 0.95
    assert m["mean_curve_distance"] <= 0.75 * band
    assert m["empty_arcs"] == 0
    assert m["arc_count_cv"] <= 0.5
    assert m["obstacle_penetrations"] == 0
    assert m["min_pair_distance"] >= 0.2 * h
    assert m["final_components"] == 1
    assert m["final_mean_speed"] <= 0.01 * scn.control.c1 / scn.control.c2


@needs("fig3")
def test_fig3_splits_regroups_and_forms_the_circle(records: dict) -> None:
    m = metrics_of(records["fig3"].result())
    assert_formed_circle(m, "fig3_circle_obstacle")
    assert set(m["contacts"].values()) == {0}  # robot-robot, robot-wall, robot-mover
    assert m["min_clearance"] >= 0.2  # surface to surface, m (h = 1 m)
    assert m["max_components"] >= 2  # the split at the saddle line
    sides = m["pass_side_fractions"]
    assert sides["left"] >= 0.25 and sides["right"] >= 0.25


@needs("fig3")
def test_fig3_record_is_complete(records: dict) -> None:
    fig3 = records["fig3"].result()
    for name in (
        "scenario.toml",
        "trajectory.npz",
        "metrics.json",
        "ledger.json",
        "snapshots.png",
        "convergence.png",
    ):
        assert (fig3 / name).stat().st_size > 0, name
    traj = load_trajectory(fig3)
    assert traj["complete"]
    n = load_scenario(fig3 / "scenario.toml").swarm.count
    assert traj["x"].shape[1:] == (n, 2) and traj["telemetry"].shape[1:] == (n, 1)
    assert np.all(np.diff(traj["t"]) > 0)
    ledger = json.loads((fig3 / "ledger.json").read_text())
    totals = ledger["totals"]
    assert totals["sent"] > 0 and totals["lost"] == 0  # a perfect radio loses nothing
    assert totals["delivered"] <= totals["sent"] * (n - 1)


@needs("fig3_offset")
def test_fig3_offset_goes_round_one_side(records: dict) -> None:
    m = metrics_of(records["fig3_offset"].result())
    assert_formed_circle(m, "fig3_offset")
    sides = m["pass_side_fractions"]
    assert max(sides["left"], sides["right"]) >= 0.9


@needs("fig4")
def test_fig4_star(records: dict) -> None:
    scn = load_scenario(SCENARIOS / "fig4_star.toml")
    m = metrics_of(records["fig4"].result())
    assert m["in_band_fraction"] >= 0.90
    assert m["min_edge_coverage"] >= 0.8  # every edge has robots within 2 d0 along 80%
    assert m["max_interior_depth"] <= scn.sph.h  # none deeper than band + h inside
    assert m["obstacle_penetrations"] == 0


@needs("fig3_lossy")
def test_fig3_survives_loss_and_latency(records: dict) -> None:
    """One seed here; seeds 1-4 in docs/results.md ("Fig. 3 over an imperfect radio")."""
    out = records["fig3_lossy"].result()
    m = metrics_of(out)
    assert m["in_band_fraction"] >= 0.9
    resolved = load_scenario(out / "scenario.toml")
    assert (resolved.network.loss, resolved.network.latency, resolved.seed) == (0.2, 3, 3)
    totals = json.loads((out / "ledger.json").read_text())["totals"]
    lost_share = totals["lost"] / (totals["lost"] + totals["delivered"])
    assert 0.15 < lost_share < 0.25  # loss = 0.2 per in-range beacon


@needs("fig3_failure")
def test_fig3_failure_survivors_keep_off_the_dead_and_form_the_circle(records: dict) -> None:
    """8 of 81 die at 20 s; the survivors sense them (and the walls) and keep 0.5 h off."""
    m = metrics_of(records["fig3_failure"].result())
    h = load_scenario(SCENARIOS / "fig3_failure.toml").sph.h
    assert m["n_alive"] == 73
    assert m["min_dead_distance"] >= 0.5 * h
    assert m["min_pair_distance"] >= 0.5 * h
    assert m["in_band_fraction"] >= 0.9  # of the survivors
    assert m["obstacle_penetrations"] == 0 and m["domain_exits"] == 0


@needs("fig3_crossing")
def test_fig3_crossing_robots_keep_off_the_mover_and_close_the_circle(records: dict) -> None:
    """The mover crosses the formed circle and leaves the band at ~31 s; by 40 s the
    robots are back in the band."""
    out = records["fig3_crossing"].result()
    m = metrics_of(out)
    assert m["contacts"]["robot_mover"] == 0 and m["contacts"]["robot_robot"] == 0
    assert m["min_clearance"] > 0.0
    scn = load_scenario(SCENARIOS / "fig3_crossing.toml")
    path = MoverPath(scn.domain.movers[0])
    band = band_polygon(scn)
    t = np.arange(0.0, 40.0, scn.time.dt)
    touching = [band.intersects(shapely.Polygon(path.vertices(s))) for s in t]
    assert any(touching) and not touching[-1]  # it crossed the band, and left it
    left = t[len(t) - 1 - touching[::-1].index(True)]
    assert left + 30.0 > 40.0 and m["in_band_fraction"] >= 0.9
    traj = load_trajectory(out)
    k = int(np.searchsorted(traj["t"], 20.0))
    assert in_band(scn, traj["x"][k]).mean() < 1.0  # the mover pushed robots off on its way
