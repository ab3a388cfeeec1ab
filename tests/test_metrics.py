"""Metrics on hand-made configurations whose answers the tests work out independently
(closed forms, shapely as an oracle, counting by hand)."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path

import numpy as np
import pytest
import shapely
from shapely.geometry import LineString, MultiPoint, Point, Polygon
from standins import metrics_of

from fluidswarm.agent.controllers import sph_metrics
from fluidswarm.common import band, graph
from fluidswarm.common.geometry import curve_geometry, pattern_curve, start_positions
from fluidswarm.common.scenario import load_scenario, scenario_from_dict
from fluidswarm.orchestrator.lab import metrics as M

SCENARIOS = Path(__file__).resolve().parent.parent / "scenarios"


@pytest.fixture(scope="module")
def circle():
    return load_scenario(SCENARIOS / "fig3_circle_obstacle.toml")


@pytest.fixture(scope="module")
def star():
    return load_scenario(SCENARIOS / "fig4_star.toml")


@pytest.fixture(scope="module")
def chevron():
    return load_scenario(SCENARIOS / "open_chevron.toml")


def on_polyline(pts: np.ndarray, closed: bool, s: np.ndarray) -> np.ndarray:
    """Points at arc lengths s along the polyline, by walking its segments."""
    ring = np.vstack([pts, pts[:1]]) if closed else pts
    seg = np.diff(ring, axis=0)
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(seg[:, 0], seg[:, 1]))])
    out = []
    for si in s:
        j = min(np.searchsorted(cum, si, side="right") - 1, len(seg) - 1)
        f = (si - cum[j]) / (cum[j + 1] - cum[j])
        out.append(ring[j] + f * seg[j])
    return np.array(out)


def frames(*xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A trajectory (t, x, v) of the given frames, 1 s apart, at rest."""
    x = np.stack(xy).astype(float)
    return np.arange(len(x), dtype=float), x, np.zeros_like(x)


# ---------------------------------------------------------------- distance to the curve


@pytest.mark.parametrize("name", ["fig3_circle_obstacle", "fig4_star", "open_chevron"])
def test_distance_and_arc_match_shapely(name: str) -> None:
    scn = load_scenario(SCENARIOS / f"{name}.toml")
    rng = np.random.default_rng(7)
    far = rng.uniform(-5, 65, (3000, 2))
    # Near the curve, the nearest segment often lies in a neighbouring block of the search.
    pts, closed = pattern_curve(scn)
    length = curve_geometry(scn).length
    on = on_polyline(pts, closed, rng.uniform(0, length, 3000))
    xy = np.vstack([far, on + rng.normal(0, 1.0, on.shape)])
    dist, arc = band.nearest_on_curve(band.scenario_curve(scn), xy)
    geom = curve_geometry(scn)
    pts = shapely.points(xy)
    np.testing.assert_allclose(dist, shapely.distance(pts, geom), atol=1e-9)
    # The arc length locates the nearest point: it must lie at that distance.
    near = shapely.line_interpolate_point(geom, arc)
    np.testing.assert_allclose(shapely.distance(near, pts), dist, atol=1e-7)


@pytest.mark.parametrize("closed", [False, True])
def test_distance_to_a_tangled_polyline_matches_shapely(closed: bool) -> None:
    # A random walk: its blocks of segments overlap everywhere, so the pruned search
    # must often look past the block with the smallest bound.
    rng = np.random.default_rng(11)
    pts = np.cumsum(rng.normal(0, 1.0, (300, 2)), axis=0)
    xy = rng.uniform(pts.min(0) - 2, pts.max(0) + 2, (4000, 2))
    dist, arc = band.nearest_on_curve(band.polyline_curve(pts, closed), xy)
    geom = LineString(np.vstack([pts, pts[:1]]) if closed else pts)
    np.testing.assert_allclose(dist, shapely.distance(shapely.points(xy), geom), atol=1e-9)
    near = shapely.line_interpolate_point(geom, arc)
    np.testing.assert_allclose(shapely.distance(near, shapely.points(xy)), dist, atol=1e-7)


def test_distance_from_circle_centre_is_the_apothem(circle) -> None:
    m = circle.pattern.resolution
    d = band.curve_distance(circle, np.array([circle.pattern.center]))
    assert d[0] == pytest.approx(circle.pattern.radius * math.cos(math.pi / m), rel=1e-12)


def test_distance_keeps_the_leading_shape(circle) -> None:
    xy = np.random.default_rng(0).uniform(0, 40, (4, 5, 2))
    d = band.curve_distance(circle, xy)
    assert d.shape == (4, 5)
    np.testing.assert_allclose(d[2], band.curve_distance(circle, xy[2]))


def test_in_band_threshold_is_band_plus_quarter_h(chevron) -> None:
    # Chevron's first segment (24, 6) -> (30, 15); offset its midpoint along the normal.
    a, b = np.array([24.0, 6.0]), np.array([30.0, 15.0])
    n = np.array([-(b - a)[1], (b - a)[0]]) / np.hypot(*(b - a))
    limit = chevron.pattern.band + 0.25 * chevron.sph.h
    xy = np.array([(a + b) / 2 + (limit - 1e-6) * n, (a + b) / 2 + (limit + 1e-6) * n])
    assert band.in_band(chevron, xy).tolist() == [True, False]
    assert band.in_band_distance(chevron) == pytest.approx(limit)


# ---------------------------------------------------------------- arcs


def test_evenly_spread_on_the_circle(circle) -> None:
    pts, closed = pattern_curve(circle)
    n = 81
    length = band.scenario_curve(circle).length
    xy = on_polyline(pts, closed, (np.arange(n) + 0.5) * length / n)
    m = metrics_of(circle, *frames(xy), {})
    assert m["in_band_fraction"] == 1.0
    assert m["max_curve_distance"] < 1e-9
    assert m["arc_count"] == n // 3
    assert m["arc_count_cv"] == pytest.approx(0.0, abs=1e-12)
    assert m["empty_arcs"] == 0
    assert m["max_arc_gap"] == pytest.approx(1.0)
    assert m["final_components"] == 1  # spacing 0.50 < 2 h


def test_all_robots_at_one_point(circle) -> None:
    n = 81
    k = n // 3
    (cx, cy), r = circle.pattern.center, circle.pattern.radius
    xy = np.tile([cx + r, cy], (n, 1))
    m = metrics_of(circle, *frames(xy), {})
    assert m["empty_arcs"] == k - 1
    # counts (n, 0, ..., 0): mean n/k, population std (n/k) sqrt(k - 1)
    assert m["arc_count_cv"] == pytest.approx(math.sqrt(k - 1))
    assert m["max_arc_gap"] == pytest.approx(n)  # the whole loop, in units L/N
    assert m["min_pair_distance"] == 0.0


def test_arcs_count_only_robots_in_band(circle) -> None:
    curve = band.scenario_curve(circle)
    n = 9
    # Three in band (one per arc), six far outside: the far ones must not fill arcs.
    arc = np.array([0.5, 1.5, 2.5]) * curve.length / 3
    pts, closed = pattern_curve(circle)
    xy = np.vstack([on_polyline(pts, closed, arc), np.tile([5.0, 5.0], (6, 1))])
    m = metrics_of(circle, *frames(xy), {})
    assert m["in_band_fraction"] == pytest.approx(3 / 9)
    assert (m["arc_count"], m["empty_arcs"], m["arc_count_cv"]) == (n // 3, 0, 0.0)
    assert m["max_arc_gap"] == pytest.approx(3.0)  # gaps of L/3 = 3 (L/N)


def test_open_curve_gaps_include_the_ends() -> None:
    curve = band.polyline_curve(np.array([[0.0, 0.0], [10.0, 0.0]]), closed=False)
    out = band.arc_metrics(curve, np.array([1.0, 2.0, 6.0]), n_robots=5)
    # gaps: 1 (start), 1, 4, 4 (end); ideal spacing 10 / 5 = 2
    assert out["max_arc_gap"] == pytest.approx(2.0)
    assert out["arc_count"] == 1 and out["empty_arcs"] == 0


def test_fewer_than_three_robots_have_no_arcs() -> None:
    curve = band.polyline_curve(np.array([[0.0, 0.0], [10.0, 0.0]]), closed=False)
    out = band.arc_metrics(curve, np.array([1.0]), n_robots=2)
    assert out == {"arc_count": 0, "arc_count_cv": None, "empty_arcs": None, "max_arc_gap": None}


# ---------------------------------------------------------------- components, split


def test_two_separated_clusters_are_two_components() -> None:
    a = np.random.default_rng(1).uniform(0, 1, (10, 2))
    xy = np.vstack([a, a + np.array([4.5, 0.0])])
    n, labels = graph.components(xy, 2.0)
    assert n == 2
    assert len(set(labels[:10])) == 1 and len(set(labels[10:])) == 1
    assert labels[0] != labels[10]


def test_chain_at_exactly_the_radius_is_connected() -> None:
    xy = np.column_stack([np.arange(6) * 2.0, np.zeros(6)])
    assert graph.components(xy, 2.0)[0] == 1
    assert graph.components(xy, 1.999)[0] == 6


def test_split_and_regroup_frames(circle) -> None:
    block = np.column_stack([np.repeat(np.arange(3.0), 3), np.tile(np.arange(3.0), 3)])
    offset = np.array([3.0, 5.0])
    together = np.vstack([block, block + np.array([0.0, 3.0])]) + offset
    apart = np.vstack([block, block + np.array([0.0, 9.0])]) + offset
    lone = together.copy()
    lone[0] = [3.0, 1.0]  # one robot 4 m below the rest: a small split
    seq = [together, lone, apart, apart, apart, together, together]
    m = metrics_of(circle, *frames(*seq), {})
    assert m["max_components"] == 2 and m["final_components"] == 1
    assert m["split_frame"] == 3  # middle of the run of 9-outside frames 2..4
    assert m["split_time"] == 3.0
    assert m["regroup_time"] == 5.0


def test_no_split_means_no_split_frame() -> None:
    outside = np.zeros(5, dtype=int)
    assert M.split_frame(outside) is None
    assert M.regroup_frame(np.ones(5, dtype=int)) is None
    assert M.regroup_frame(np.array([1, 2, 2])) is None  # still split at the end


# ---------------------------------------------------------------- obstacle sides


def straight_past(x0: np.ndarray, lane_y: np.ndarray, steps: int = 60) -> np.ndarray:
    """Each robot moves to its lane y, then along +x to x = 26 (past the obstacle)."""
    s = np.linspace(0, 1, steps)[:, None]
    first = x0 + np.clip(2 * s, 0, 1)[..., None] * (np.column_stack([x0[:, 0], lane_y]) - x0)
    second = np.clip(2 * s - 1, 0, 1) * (26.0 - x0[:, 0])
    first[..., 0] += second
    return first


def test_pass_sides_of_the_split(circle) -> None:
    x0 = start_positions(circle)
    above = x0[:, 1] >= 20.0  # rows y = 20..24 of the 16..24 grid
    x = straight_past(x0, np.where(above, 26.0, 14.0))
    t = np.arange(len(x), dtype=float)
    m = metrics_of(circle, t, x, np.zeros_like(x), {})
    assert m["pass_side_obstacle"] == 0
    # Travel is +x (start centroid (6, 20) -> circle centre (30, 20)): left is above.
    expect = {"left": above.mean(), "right": 1 - above.mean(), "none": 0.0}
    assert m["pass_side_fractions"] == pytest.approx(expect)
    assert above.sum() == 45
    assert m["obstacle_penetrations"] == 0


def test_pass_sides_of_the_offset_start_and_stragglers() -> None:
    scn = load_scenario(SCENARIOS / "fig3_offset.toml")
    x0 = start_positions(scn)
    x = straight_past(x0, np.full(len(x0), 26.0))
    x[:, :3] = x0[:3]  # three robots never move
    sides = sph_metrics.pass_sides(scn, x)
    assert sides is not None
    _, shares = sides
    n = len(x0)
    assert shares == pytest.approx({"left": (n - 3) / n, "right": 0.0, "none": 3 / n})


def test_first_obstacle_is_the_one_on_the_way(circle) -> None:
    data = copy.deepcopy(circle.to_dict())
    behind = [[0.5, 30], [1.5, 30], [1.5, 31], [0.5, 31]]  # nearer the start, off the path
    data["domain"]["obstacles"] = [behind, *data["domain"]["obstacles"]]
    scn = scenario_from_dict(data)
    assert sph_metrics.first_obstacle(scn, start_positions(scn)) == 1
    assert (
        sph_metrics.pass_sides(load_scenario(SCENARIOS / "fig4_star.toml"), np.zeros((2, 3, 2)))
        is None
    )


# ---------------------------------------------------------------- star: edges, interior


def test_edge_coverage_matches_disc_union(star) -> None:
    rng = np.random.default_rng(3)
    xy = rng.uniform([30, 8], [58, 36], (60, 2))
    edges = band.pattern_edges(star)
    assert edges is not None and len(edges) == 2 * star.pattern.points
    radius, step = 2.0, 0.01
    got = band.edge_coverage(edges, xy, radius, step)
    discs = MultiPoint([tuple(p) for p in xy]).buffer(radius, quad_segs=256)
    for (p, q), g in zip(edges, got, strict=True):
        line = LineString([tuple(p), tuple(q)])
        assert g == pytest.approx(line.intersection(discs).length / line.length, abs=0.01)


def test_star_with_one_bare_edge(star) -> None:
    pts, closed = pattern_curve(star)
    curve = band.scenario_curve(star)
    n = 324
    s = (np.arange(n) + 0.5) * curve.length / n
    xy = on_polyline(pts, closed, s)
    start, edge_len = curve.s0[3], curve.seg_len[3]
    bare = (start + 2.5 < s) & (s < start + edge_len - 2.5)
    xy[bare] = [10.0, 22.0]  # moved far away (outside the star)
    s_lo = s[(s >= start) & ~bare & (s < start + edge_len / 2)].max()
    s_hi = s[(s < start + edge_len) & ~bare & (s > start + edge_len / 2)].min()
    m = metrics_of(star, *frames(xy), {})
    assert m["rest_spacing"] == pytest.approx(np.sqrt(star.sph.mass / star.sph.rho0))
    assert m["arc_spacing"] == pytest.approx(curve.length / n)
    # Edge 3 is covered from each end to the last robot there, plus the radius.
    for key, radius in (
        ("edge_coverage", 2 * m["rest_spacing"]),
        ("edge_coverage_arc", 2 * curve.length / n),
    ):
        cover = m[key]
        expect = (s_lo - start + start + edge_len - s_hi + 2 * radius) / edge_len
        assert cover[3] == pytest.approx(expect, abs=0.003)
        assert min(np.delete(cover, 3)) == 1.0
        assert m[f"min_{key}"] == cover[3]
    assert m["max_interior_depth"] == 0.0


def test_interior_depth(star) -> None:
    centre = np.array(star.pattern.center)
    xy = np.array([centre, [10.0, 22.0], [1.0, 1.0]])
    m = metrics_of(star, *frames(xy), {})
    pts, _ = pattern_curve(star)
    depth = Polygon(pts).exterior.distance(Point(*centre)) - star.pattern.band
    assert m["max_interior_depth"] == pytest.approx(depth)
    assert depth > 2.0
    assert metrics_of(star, *frames(xy[1:]), {})["max_interior_depth"] == 0.0


def test_open_patterns_have_no_interior_and_circles_no_edges(chevron, circle) -> None:
    assert band.interior_depth(chevron, np.zeros((1, 2)), np.zeros(1)) is None
    assert band.pattern_edges(circle) is None
    assert len(band.pattern_edges(chevron)) == 2


# ---------------------------------------------------------------- safety, time, merge


def test_penetrations_exits_and_pair_distance(circle) -> None:
    pair = [[5.0, 5.0], [5.0, 6.0]]
    inside = np.array([[17.0, 20.0], *pair])
    edge = np.array([[15.5, 20.0], *pair])  # on the obstacle boundary: not inside
    out = np.array([[41.0, 20.0], [5.0, 5.0], [5.0, 5.3]])
    t, x, v = frames(inside, inside, edge, out)
    m = metrics_of(circle, t, x, v, {})
    assert m["obstacle_penetrations"] == 2
    assert m["domain_exits"] == 1
    assert m["min_pair_distance"] == pytest.approx(0.3)


def test_t95_and_speed(circle) -> None:
    pts, closed = pattern_curve(circle)
    length = band.scenario_curve(circle).length
    good = on_polyline(pts, closed, np.linspace(0, length, 20, endpoint=False))
    far = good.copy()
    far[:2] = [3.0, 3.0]  # 18 of 20 = 0.90 in band
    one_off = good.copy()
    one_off[0] = [3.0, 3.0]  # 19 of 20 = 0.95
    t = np.array([0.0, 0.5, 1.25, 2.0])
    x = np.stack([far, far, one_off, good])
    v = np.zeros_like(x)
    v[-1, :, 0] = 0.003
    v[-1, 0, :] = [0.03, 0.04]
    m = metrics_of(circle, t, x, v, {})
    assert m["t95"] == 1.25
    assert m["final_max_speed"] == pytest.approx(0.05)
    assert m["final_mean_speed"] == pytest.approx((0.05 + 19 * 0.003) / 20)
    never = metrics_of(circle, t[:2], x[:2], v[:2], {})
    assert never["t95"] is None


def test_events_override_and_the_result_is_strict_json() -> None:
    scn = load_scenario(
        SCENARIOS / "fig3_circle_obstacle.toml",
        {"sph.density": "continuity", "sph.clip_negative_pressure": True, "control.c1": 2.0},
    )
    x0 = start_positions(scn)
    t, x, v = frames(x0, x0 + 0.1)
    events = {"obstacle_penetrations": 7, "min_pair_distance": 0.42, "wall_seconds": 1.5}
    m = metrics_of(scn, t, x, v, events)
    assert m["obstacle_penetrations"] == 7 and m["min_pair_distance"] == 0.42
    assert m["wall_seconds"] == 1.5 and m["ticks"] == round(1.0 / scn.time.dt)
    assert m["choices"]["A1"] == {"density": "continuity"}
    assert m["choices"]["A3"] == {"clip_negative_pressure": True}
    assert m["choices"]["A6"] == {"c1": 2.0, "c2": 1.0, "k": 1.0}
    json.dumps(m, allow_nan=False)
    assert m["max_components"] == 1 and m["pass_side_fractions"]["none"] == 1.0


def test_bad_shapes_are_refused(circle) -> None:
    with pytest.raises(ValueError, match="need t"):
        metrics_of(circle, np.zeros(2), np.zeros((3, 4, 2)), np.zeros((3, 4, 2)), {})


def test_a_blown_up_robot_is_reported_not_fatal(star) -> None:
    x0 = start_positions(star)
    x = np.stack([x0, x0 + 0.1])
    x[1, 5] = np.nan
    x[1, 6] = [np.inf, 3.0]
    v = np.zeros_like(x)
    m = metrics_of(star, np.arange(2.0), x, v, {})
    assert m["nonfinite_positions"] == 2 and m["domain_exits"] == 2
    assert m["final_components"] == 3  # the grid, and each lost robot alone
    assert m["min_pair_distance"] == pytest.approx(star.swarm.start.spacing)
    assert m["in_band_fraction"] == 0.0
    assert not math.isfinite(m["max_curve_distance"])  # written as null in metrics.json


def test_trapped_counts_the_robots_something_solid_holds_off_a_band_with_room() -> None:
    """fig3_crossing's box stopped below the circle at (30, 12): a robot 0.68 h below
    the band's edge and above the box (as the static field leaves three there) is
    trapped, one 3 m clear of everything is not, and none is when the band is full."""
    scn = load_scenario(SCENARIOS / "fig3_crossing.toml")
    end = scn.time.duration
    x = np.array(scn.swarm.start.points, dtype=float)
    curve = band.scenario_curve(scn)
    inside = band.nearest_on_curve(curve, x[None])[0][0] <= band.in_band_distance(scn)
    assert inside.all()  # the start is the formed circle
    held, free = [30.0, 12.5 + 0.68], [8.0, 30.0]  # above the box's top (y 12.5); far away
    for point, expected in ((held, 1), (free, 0)):
        final = np.vstack([x[:40], [point]])  # 40 in band: room for more
        in_final = np.r_[np.ones(40, bool), False]
        assert sph_metrics.trapped(scn, final, in_final, end) == expected
    crowd = np.vstack([x, x[:14], [held]])  # 95 in band: full (capacity 56.5 / 0.6 = 94.2)
    assert sph_metrics.trapped(scn, crowd, np.r_[np.ones(95, bool), False], end) == 0


# ------------------------------------------------------------------ the metric registry


def test_metrics_json_follows_the_registry_then_the_engines_events(circle) -> None:
    """The run metrics and the block over the robots in METRICS order, the controller's
    own after that block; events the registry computes keep their place, the engine's
    own come last."""
    t, x, v = frames(start_positions(circle), start_positions(circle) + 0.1)
    m = metrics_of(circle, t, x, v, {"min_clearance": 0.5, "min_pair_distance": 0.4})
    general = [k for k in m if k in M.BY_KEY]
    computed = [d.key for d in M.METRICS if d.over != M.ENGINE and d.key != "min_pair_distance"]
    assert general == [*computed, "min_clearance", "min_pair_distance"]  # the engine's: last
    own = list(m)[list(m).index("telemetry") + 1 : list(m).index("beacons_heard_per_step")]
    assert own and all(k not in M.BY_KEY for k in own)  # the sph controller's, in the block


def test_a_metric_is_one_declaration(circle, monkeypatch: pytest.MonkeyPatch) -> None:
    """A new entry in METRICS is computed, in its place, and printed."""
    from fluidswarm.orchestrator.commands.run import summary_text

    extra = M.Metric("spread", lambda f: float(np.ptp(f.alive.x[-1, :, 0])), "m", "how wide",
                     over=M.ROBOTS, summary=99)  # fmt: skip
    monkeypatch.setattr(M, "METRICS", (*M.METRICS, extra))
    x0 = start_positions(circle)
    t, x, v = frames(x0, x0)
    m = metrics_of(circle, t, x, v, {})
    assert m["spread"] == pytest.approx(np.ptp(x0[:, 0]))
    assert list(m).index("spread") < list(m).index("in_band_fraction")  # in the block
    assert M.summary_rows()[-1] == ("spread", "m", "how wide")
    assert "  spread" in summary_text(circle, (), m, Path("out")).splitlines()[-2]


def test_each_place_in_a_listing_is_declared_once() -> None:
    for where in ("summary", "plotted"):
        places = [getattr(m, where) for m in M.METRICS if getattr(m, where) is not None]
        assert len(places) == len(set(places)), f"two metrics at one {where} place"
    assert all((m.value is None) == (m.over == M.ENGINE) for m in M.METRICS)
