"""Run metrics: how well a recorded trajectory forms the pattern, and how it got there.

Each metric is defined in docs/metrics.md (definition, unit, how it is computed); this
module is the computation. Lengths are metres, times seconds, everything in the world
frame of the scenario. A trajectory is `t` (T,) and `x`, `v` (T, N, 2): frame 0 is the
start, frame T-1 the end ("final" metrics are taken there).

The pattern curve is the polyline of `common.geometry.pattern_curve` (the same polyline
the field's band is built from), and "distance to the curve" is the exact Euclidean
distance to that polyline.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import shapely
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree
from shapely.geometry import LineString, Polygon

from fluidswarm.common.geometry import curve_geometry, pattern_curve

if TYPE_CHECKING:
    from fluidswarm.common.scenario import Scenario

IN_BAND_SLACK_H = 0.25  # "in band": distance to the curve <= band + 0.25 h
CONVERGED_FRACTION = 0.95  # t95: first time this share of the robots is in band
COMPONENT_RADIUS_H = 2.0  # proximity graph edges: the kernel support 2h
ROBOTS_PER_ARC = 3  # K = floor(N / 3) equal arcs
COVERAGE_SPACINGS = 2.0  # an edge point is covered if a robot is within 2 spacings
_BLOCK = 16  # segments per block of the pruned distance search
_CHUNK = 8192  # points per vectorised batch (bounds the temporaries to a few MB)


@dataclass(frozen=True)
class Curve:
    """A polyline as segments. Segment j runs from a[j] to a[j] + d[j]; s0[j] is the
    arc length (m) at its start, measured from vertex 0 along the polyline."""

    vertices: np.ndarray  # (M, 2) without the closing repeat
    closed: bool
    a: np.ndarray  # (S, 2)
    d: np.ndarray  # (S, 2)
    seg_len: np.ndarray  # (S,)
    s0: np.ndarray  # (S,)
    length: float


def polyline_curve(vertices: np.ndarray, closed: bool) -> Curve:
    pts = np.asarray(vertices, dtype=float)
    ends = np.roll(pts, -1, axis=0) if closed else pts[1:]
    starts = pts if closed else pts[:-1]
    d = ends - starts
    seg_len = np.hypot(d[:, 0], d[:, 1])
    s0 = np.concatenate([[0.0], np.cumsum(seg_len)[:-1]])
    return Curve(pts, closed, starts, d, seg_len, s0, float(seg_len.sum()))


def scenario_curve(scn: Scenario) -> Curve:
    pts, closed = pattern_curve(scn)
    return polyline_curve(pts, closed)


def nearest_on_curve(curve: Curve, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact distance (m) from each point to the polyline and the arc length (m) of the
    nearest point on it. `xy` is (..., 2); both results have shape (...).

    Pruned brute force: segments are grouped in blocks of 16 with a bounding circle;
    blocks are visited in order of their lower bound |p - c| - r and skipped once the
    bound exceeds the best distance found, so far-away parts of a long curve (a
    256-vertex circle) cost one bound each. The result is the same as the full
    points x segments minimum.
    """
    xy = np.asarray(xy, dtype=float)
    shape = xy.shape[:-1]
    pts = xy.reshape(-1, 2)
    n_seg = len(curve.a)
    nb = -(-n_seg // _BLOCK)
    idx = np.minimum(np.arange(nb * _BLOCK), n_seg - 1).reshape(nb, _BLOCK)
    a, d = curve.a[idx], curve.d[idx]  # (nb, B, 2); padding repeats the last segment
    len2 = np.einsum("ijk,ijk->ij", d, d)
    safe_len2 = np.where(len2 > 0.0, len2, 1.0)
    ends = np.concatenate([a, a + d], axis=1)
    centre = 0.5 * (ends.min(axis=1) + ends.max(axis=1))
    radius = np.sqrt(((ends - centre[:, None, :]) ** 2).sum(-1)).max(axis=1)

    dist = np.empty(len(pts))
    arc = np.empty(len(pts))
    for i in range(0, len(pts), _CHUNK):
        p = pts[i : i + _CHUNK]
        n = len(p)
        lb = np.hypot(p[:, None, 0] - centre[:, 0], p[:, None, 1] - centre[:, 1]) - radius
        lb2 = np.maximum(lb, 0.0) ** 2
        order = np.argsort(lb2, axis=1)
        lb2 = np.take_along_axis(lb2, order, axis=1)
        best = np.full(n, np.inf)
        best_seg = np.zeros(n, dtype=np.intp)
        best_u = np.zeros(n)
        rows = np.arange(n)
        for r in range(nb):
            rows = rows[lb2[rows, r] < best[rows]]
            if len(rows) == 0:
                break
            blk = order[rows, r]
            ba, bd = a[blk], d[blk]  # (n_sel, B, 2)
            rx = p[rows, None, 0] - ba[..., 0]
            ry = p[rows, None, 1] - ba[..., 1]
            u = np.clip((rx * bd[..., 0] + ry * bd[..., 1]) / safe_len2[blk], 0.0, 1.0)
            ex, ey = rx - u * bd[..., 0], ry - u * bd[..., 1]
            d2 = ex * ex + ey * ey
            j = d2.argmin(axis=1)
            jj = np.arange(len(rows))
            cand = d2[jj, j]
            better = cand < best[rows]
            upd = rows[better]
            best[upd] = cand[better]
            best_seg[upd] = idx[blk[better], j[better]]
            best_u[upd] = u[jj, j][better]
        dist[i : i + n] = np.sqrt(best)
        arc[i : i + n] = curve.s0[best_seg] + best_u * curve.seg_len[best_seg]
    return dist.reshape(shape), arc.reshape(shape)


def in_band_distance(scn: Scenario) -> float:
    """The in-band threshold (m): band half-width + 0.25 h."""
    return scn.pattern.band + IN_BAND_SLACK_H * scn.sph.h


def curve_distance(scn: Scenario, xy: np.ndarray) -> np.ndarray:
    """Distance (m) from points (..., 2) to the pattern curve."""
    return nearest_on_curve(scenario_curve(scn), xy)[0]


def in_band(scn: Scenario, xy: np.ndarray) -> np.ndarray:
    """Whether each point (..., 2) is in band: distance to the curve <= band + 0.25 h."""
    return curve_distance(scn, xy) <= in_band_distance(scn)


def in_band_series(scn: Scenario, x: np.ndarray) -> np.ndarray:
    """Fraction of robots in band in every frame of x (T, N, 2): (T,)."""
    return in_band(scn, x).mean(axis=1)


def first_time_at_least(t: np.ndarray, series: np.ndarray, level: float) -> float | None:
    """First t where series >= level (s), None if never."""
    hit = np.flatnonzero(series >= level)
    return float(t[hit[0]]) if len(hit) else None


def arc_metrics(curve: Curve, arc: np.ndarray, n_robots: int) -> dict[str, Any]:
    """Spread of robots along the curve from their projections' arc lengths `arc` (m).

    K = floor(n_robots / 3) equal arcs starting at vertex 0. arc_count_cv is the
    population standard deviation of the counts over their mean (None if no robot);
    max_arc_gap is the largest gap between neighbouring projections (cyclic on a closed
    curve; on an open one the stretches before the first and after the last robot
    count too), in multiples of the ideal spacing L / n_robots.
    """
    k = n_robots // ROBOTS_PER_ARC
    if k < 1:
        return {"arc_count": 0, "arc_count_cv": None, "empty_arcs": None, "max_arc_gap": None}
    length = curve.length
    which = np.minimum((np.asarray(arc) * (k / length)).astype(np.intp), k - 1)
    counts = np.bincount(which, minlength=k)
    mean = counts.mean()
    s = np.sort(np.asarray(arc, dtype=float))
    if len(s) == 0:
        widest = length
    elif curve.closed:
        widest = max(np.diff(s).max(initial=0.0), length - s[-1] + s[0])
    else:
        widest = max(np.diff(s).max(initial=0.0), s[0], length - s[-1])
    return {
        "arc_count": k,
        "arc_count_cv": float(counts.std() / mean) if mean > 0 else None,
        "empty_arcs": int((counts == 0).sum()),
        "max_arc_gap": float(widest / (length / n_robots)),
    }


def components(xy: np.ndarray, radius: float) -> tuple[int, np.ndarray]:
    """Connected components of the graph joining robots at most `radius` (m) apart:
    their number and each robot's component label (N,). A robot whose position is not
    finite (a blown-up simulation) is a component of its own."""
    n = len(xy)
    finite = np.flatnonzero(np.isfinite(xy).all(axis=1))
    pairs = finite[cKDTree(xy[finite]).query_pairs(radius, output_type="ndarray")]
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    count, labels = connected_components(graph, directed=False)
    return int(count), labels


def component_series(x: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Per frame of x (T, N, 2): number of components and robots outside the largest."""
    n_frames, n = x.shape[:2]
    count = np.empty(n_frames, dtype=np.intp)
    outside = np.empty(n_frames, dtype=np.intp)
    for f in range(n_frames):
        count[f], labels = components(x[f], radius)
        outside[f] = n - np.bincount(labels).max()
    return count, outside


def split_frame(outside: np.ndarray) -> int | None:
    """The frame of the widest split: most robots outside the largest component; among
    tied frames the middle of the longest (then first) run. None if never split."""
    peak = outside.max(initial=0)
    if peak == 0:
        return None
    at_peak = np.concatenate([[0], (outside == peak).astype(np.int8), [0]])
    edges = np.flatnonzero(np.diff(at_peak))
    starts, stops = edges[::2], edges[1::2]
    longest = int(np.argmax(stops - starts))
    return int((starts[longest] + stops[longest] - 1) // 2)


def regroup_frame(count: np.ndarray) -> int | None:
    """First frame from which the proximity graph stays connected to the end, if the
    group was ever split and is connected at the end; else None."""
    split = np.flatnonzero(count > 1)
    if len(split) == 0 or count[-1] > 1:
        return None
    return int(split[-1] + 1)


def first_obstacle(scn: Scenario, start: np.ndarray) -> int | None:
    """Index of the obstacle the group meets first: the one nearest the straight path
    from the start centroid to the pattern centroid (0 if it crosses the path), ties
    broken by how far along the path its centroid lies. None without obstacles."""
    obstacles = scn.domain.obstacles
    if not obstacles:
        return None
    c0 = start.mean(axis=0)
    target = curve_geometry(scn).centroid
    path = LineString([tuple(c0), (target.x, target.y)])
    u = _travel_direction(scn, start)

    def key(i: int) -> tuple[float, float]:
        poly = Polygon(obstacles[i])
        c = poly.centroid
        return (path.distance(poly), float(np.dot([c.x - c0[0], c.y - c0[1]], u)))

    return min(range(len(obstacles)), key=key)


def _travel_direction(scn: Scenario, start: np.ndarray) -> np.ndarray:
    """Unit vector from the start centroid to the pattern centroid."""
    target = curve_geometry(scn).centroid
    u = np.array([target.x, target.y]) - start.mean(axis=0)
    norm = float(np.hypot(*u))
    return u / norm if norm > 0 else np.array([1.0, 0.0])


def pass_sides(scn: Scenario, x: np.ndarray) -> tuple[int, dict[str, float]] | None:
    """Which side of the first obstacle each robot passes, as shares of all robots.

    With u the travel direction (start centroid -> pattern centroid) and n = u turned
    +90 degrees, a robot passes when its along-track coordinate (x - c).u, c the
    obstacle's centroid, first becomes >= 0 having been < 0 at the start; its side is
    the sign of (x - c).n at that frame: "left" (> 0, e.g. above the obstacle when
    travelling in +x) or "right". Robots that never pass (or start past it) are
    "none". Returns (obstacle index, shares) or None without obstacles.
    """
    which = first_obstacle(scn, x[0])
    if which is None:
        return None
    u = _travel_direction(scn, x[0])
    nrm = np.array([-u[1], u[0]])
    c = Polygon(scn.domain.obstacles[which]).centroid
    rel = x - np.array([c.x, c.y])
    along = rel @ u  # (T, N)
    across = rel @ nrm
    ahead = along >= 0.0
    crossing = ahead.argmax(axis=0)
    passes = ahead.any(axis=0) & ~ahead[0]
    side = across[crossing, np.arange(x.shape[1])]
    n = x.shape[1]
    left = int((passes & (side > 0)).sum())
    right = int((passes & (side <= 0)).sum())
    return which, {"left": left / n, "right": right / n, "none": (n - left - right) / n}


def rest_spacing(scn: Scenario) -> float:
    """d0 = sqrt(m / rho0) (m): the lattice spacing at which summation density is rho0,
    i.e. the fluid's own spacing (h with the default mass rho0 h^2)."""
    return math.sqrt(scn.sph.mass / scn.sph.rho0)


def pattern_edges(scn: Scenario) -> list[tuple[np.ndarray, np.ndarray]] | None:
    """The sides of a polygonal pattern (star, polyline) as (start, end) pairs; None for
    a circle, whose polyline sides are only its discretisation."""
    if scn.pattern.kind == "circle":
        return None
    c = scenario_curve(scn)
    return [(c.a[j], c.a[j] + c.d[j]) for j in range(len(c.a))]


def edge_coverage(
    edges: list[tuple[np.ndarray, np.ndarray]], xy: np.ndarray, radius: float, step: float
) -> list[float]:
    """Per edge, the fraction of its length within `radius` (m) of some robot in xy.

    Each edge is cut in equal pieces no longer than `step` (m); a piece counts as
    covered if its midpoint is within `radius` of a robot.
    """
    tree = cKDTree(xy[np.isfinite(xy).all(axis=1)])
    out = []
    for p, q in edges:
        pieces = max(1, math.ceil(float(np.hypot(*(q - p))) / step))
        f = (np.arange(pieces) + 0.5) / pieces
        samples = p + f[:, None] * (q - p)
        dist, _ = tree.query(samples, distance_upper_bound=radius * (1.0 + 1e-12))
        out.append(float(np.mean(dist <= radius)))
    return out


def interior_depth(scn: Scenario, xy: np.ndarray, dist: np.ndarray) -> float | None:
    """Closed patterns: max over robots inside the curve of (distance to curve - band),
    at least 0 (m). None for an open pattern."""
    pts, closed = pattern_curve(scn)
    if not closed:
        return None
    inside = shapely.contains_xy(Polygon(pts), xy[:, 0], xy[:, 1])
    if not inside.any():
        return 0.0
    return float(max(0.0, (dist[inside] - scn.pattern.band).max()))


def obstacle_penetrations(scn: Scenario, x: np.ndarray) -> int:
    """Robot-frames strictly inside an obstacle polygon (as given, not grown)."""
    if not scn.domain.obstacles:
        return 0
    union = shapely.union_all([Polygon(o) for o in scn.domain.obstacles])
    shapely.prepare(union)
    flat = x.reshape(-1, 2)
    return int(shapely.contains_xy(union, flat[:, 0], flat[:, 1]).sum())


def domain_exits(scn: Scenario, x: np.ndarray) -> int:
    """Robot-frames outside the outer polygon (the walls); non-finite positions count."""
    outer = Polygon(scn.domain.outer)
    shapely.prepare(outer)
    flat = x.reshape(-1, 2)
    return int((~shapely.intersects_xy(outer, flat[:, 0], flat[:, 1])).sum())


def min_pair_distance(x: np.ndarray) -> float | None:
    """Smallest distance (m) between two robots (with finite positions) over all frames;
    None if no frame has two."""
    best = math.inf
    for frame in x:
        ok = frame[np.isfinite(frame).all(axis=1)]
        if len(ok) >= 2:
            best = min(best, float(cKDTree(ok).query(ok, k=2)[0][:, 1].min()))
    return best if math.isfinite(best) else None


def choices(scn: Scenario) -> dict[str, dict[str, Any]]:
    """The settings of the ambiguous points A1-A6 (docs/model.md) used by the run."""
    return {
        "A1": {"density": scn.sph.density},
        "A2": {"sound_speed": scn.sph.sound_speed},
        "A3": {"clip_negative_pressure": scn.sph.clip_negative_pressure},
        "A4": {"band": scn.pattern.band},
        "A5": {"v_pattern": 0.0, "v_walls": 1.0, "safety_margin": scn.domain.safety_margin},
        "A6": {"c1": scn.control.c1, "c2": scn.control.c2, "k": scn.control.k},
    }


def compute_metrics(
    scn: Scenario,
    field: object | None,
    t: np.ndarray,
    x: np.ndarray,
    v: np.ndarray,
    events: dict[str, Any],
) -> dict[str, Any]:
    """All metrics of docs/metrics.md for the trajectory t (T,), x, v (T, N, 2).

    `events` are counts the physics kept on every tick (obstacle_penetrations,
    min_pair_distance, ticks, wall_seconds, ticks_per_second, ...); they are merged in
    and take precedence over the values this function can only estimate from the
    recorded frames. events["alive_at_end"] (N,) bool, if given, restricts every metric
    computed here to the robots alive at the end. `field` is accepted for
    field-dependent metrics; none needs it yet.
    """
    del field
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    v = np.asarray(v, dtype=float)
    if x.ndim != 3 or x.shape[2] != 2 or len(t) != len(x) or v.shape != x.shape or not len(t):
        raise ValueError(f"need t (T,), x and v (T, N, 2) with T >= 1; got {t.shape}, {x.shape}")
    events = dict(events)
    alive = np.asarray(events.pop("alive_at_end", np.ones(x.shape[1], bool)), dtype=bool)
    if alive.shape != (x.shape[1],):
        raise ValueError(f"alive_at_end: need {x.shape[1]} flags, got {alive.shape}")
    n_robots = x.shape[1]
    # The pattern is what the survivors form: robots dead at the end are left out of
    # every metric computed here; collisions with them are in the physics' events.
    x, v = x[:, alive], v[:, alive]
    n = x.shape[1]
    if n == 0:
        raise ValueError("no robot is alive at the end: there is no pattern to measure")
    h = scn.sph.h
    curve = scenario_curve(scn)
    dist, arc = nearest_on_curve(curve, x)  # (T, N)
    series = (dist <= in_band_distance(scn)).mean(axis=1)
    final, d_final, arc_final = x[-1], dist[-1], arc[-1]
    in_final = d_final <= in_band_distance(scn)
    count, outside = component_series(x, COMPONENT_RADIUS_H * h)
    split, regroup = split_frame(outside), regroup_frame(count)
    sides = pass_sides(scn, x)
    speed = np.hypot(v[-1, :, 0], v[-1, :, 1])

    m: dict[str, Any] = {
        "n_robots": n_robots,
        "n_alive": n,
        "frames": len(t),
        "duration": float(t[-1]),
        "in_band_distance": in_band_distance(scn),
        "in_band_fraction": float(series[-1]),
        "mean_curve_distance": float(d_final.mean()),
        "max_curve_distance": float(d_final.max()),
        **arc_metrics(curve, arc_final[in_final], n),
    }
    spacing, arc_spacing = rest_spacing(scn), curve.length / n
    m |= {"rest_spacing": spacing, "arc_spacing": arc_spacing}
    edges, step = pattern_edges(scn), 0.1 * min(spacing, arc_spacing)
    for suffix, sp in (("", spacing), ("_arc", arc_spacing)):
        cover = edge_coverage(edges, final, COVERAGE_SPACINGS * sp, step) if edges else None
        m[f"edge_coverage{suffix}"] = cover
        m[f"min_edge_coverage{suffix}"] = min(cover) if cover else None
    m |= {
        "max_interior_depth": interior_depth(scn, final, d_final),
        "t95": first_time_at_least(t, series, CONVERGED_FRACTION),
        "final_mean_speed": float(speed.mean()),
        "final_max_speed": float(speed.max()),
        "max_components": int(count.max()),
        "final_components": int(count[-1]),
        "split_frame": split,
        "split_time": None if split is None else float(t[split]),
        "regroup_time": None if regroup is None else float(t[regroup]),
        "pass_side_obstacle": None if sides is None else sides[0],
        "pass_side_fractions": None if sides is None else sides[1],
        "obstacle_penetrations": obstacle_penetrations(scn, x),
        "domain_exits": domain_exits(scn, x),
        "nonfinite_positions": int((~np.isfinite(x).all(axis=2)).sum()),
        "ticks": round(float(t[-1] - t[0]) / scn.time.dt),
        "wall_seconds": None,
        "ticks_per_second": None,
        "choices": choices(scn),
    }
    if "min_pair_distance" not in events:
        m["min_pair_distance"] = min_pair_distance(x)
    return m | events
