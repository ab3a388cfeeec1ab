"""The `sph` controller's metrics: how well the swarm forms the paper's pattern, and how it
got there (docs/metrics.md, "The sph controller's metrics").

Loaded only by the orchestrator (numpy, scipy, shapely): a robot process never computes
metrics. The band's measures are common/band.py's, the radio graph's common/graph.py's.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np
import shapely
from shapely.geometry import LineString, Polygon

from fluidswarm.common import band
from fluidswarm.common.band import CONVERGED_FRACTION, COVERAGE_SPACINGS
from fluidswarm.common.geometry import band_capacity, curve_geometry, free_space
from fluidswarm.common.movers import MoverPath

if TYPE_CHECKING:
    from fluidswarm.common.runresult import RunResult
    from fluidswarm.common.scenario import Scenario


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


TRAPPED_H = 1.0
"""A robot off the band is trapped when a mover, a wall or an obstacle is within this
many h of it (or 2 robot radii, if larger). One h, not half: the boundary force (13)
holds a robot pressed against a body at about 0.66-0.7 h from it (fig3_crossing's
min_clearance), so at 0.5 h no held robot would count."""
FULL_FILL = 0.6
"""The band is full when it holds capacity / FULL_FILL robots, capacity 2 band L / d0^2:
the shipped scenarios have capacity 0.6-0.85 N (docs/model.md, "Band capacity"), so a
formed band holds up to capacity / 0.6 robots (the fluid packs below rest spacing)."""


def trapped(scn: Scenario, final: np.ndarray, in_final: np.ndarray, t: float) -> int:
    """Robots off the band at the end that something solid holds there: within
    max(2 r, h) of a mover (where it is at `t`, s), a wall or an obstacle, while the
    band has room for them (it holds fewer robots than its capacity 2 band L / d0^2,
    common.geometry.band_capacity, over FULL_FILL). 0 when the band is full: then the
    robots off it are the ones it cannot hold."""
    off = ~in_final & np.isfinite(final).all(axis=1)  # a blown-up robot is held by nothing
    if not off.any() or int(in_final.sum()) >= band_capacity(scn) / FULL_FILL:
        return 0
    solid = [free_space(scn).boundary]  # walls and obstacles (grown by the safety margin)
    solid += [Polygon(MoverPath(m).vertices(t)) for m in scn.domain.movers]
    reach = max(2.0 * scn.swarm.radius, TRAPPED_H * scn.sph.h)
    where = shapely.points(final[off])
    near = np.zeros(int(off.sum()), bool)
    for body in solid:
        near |= shapely.distance(where, body) <= reach
    return int(near.sum())


def band_metrics(run: RunResult) -> dict[str, Any]:
    """The band metrics of a run, over the robots alive at the end (the pattern is what
    the survivors form)."""
    run = run.survivors()
    scn, t, x = run.scenario, run.t, run.x
    n = x.shape[1]
    if n == 0:
        return {}
    curve = band.scenario_curve(scn)
    dist, arc = band.nearest_on_curve(curve, x)  # (T, N)
    limit = band.in_band_distance(scn)
    series = (dist <= limit).mean(axis=1)
    final, d_final, arc_final = x[-1], dist[-1], arc[-1]
    in_final = d_final <= limit
    sides = pass_sides(scn, x)
    m: dict[str, Any] = {
        "in_band_distance": limit,
        "in_band_fraction": float(series[-1]),
        "mean_curve_distance": float(d_final.mean()),
        "max_curve_distance": float(d_final.max()),
        **band.arc_metrics(curve, arc_final[in_final], n),
    }
    spacing, arc_spacing = rest_spacing(scn), curve.length / n
    m |= {"rest_spacing": spacing, "arc_spacing": arc_spacing}
    edges, step = band.pattern_edges(scn), 0.1 * min(spacing, arc_spacing)
    for suffix, sp in (("", spacing), ("_arc", arc_spacing)):
        cover = band.edge_coverage(edges, final, COVERAGE_SPACINGS * sp, step) if edges else None
        m[f"edge_coverage{suffix}"] = cover
        m[f"min_edge_coverage{suffix}"] = min(cover) if cover else None
    m |= {
        "trapped": trapped(scn, final, in_final, float(t[-1])),
        "max_interior_depth": band.interior_depth(scn, final, d_final),
        "t95": band.first_time_at_least(t, series, CONVERGED_FRACTION),
        "pass_side_obstacle": None if sides is None else sides[0],
        "pass_side_fractions": None if sides is None else sides[1],
        "choices": choices(scn),
    }
    return m
