"""What a view draws once: the domain, obstacles, band, curve, field arrows and movers'
shapes, and the names of the states and of the telemetry the frames carry, as the JSON
of docs/view.md ("Scene"). World frame, metres."""

from __future__ import annotations

from typing import Any

import numpy as np
import shapely

from fluidswarm.common.geometry import band_polygon, pattern_curve
from fluidswarm.common.movers import MoverPath
from fluidswarm.common.scenario import Scenario
from fluidswarm.orchestrator.lab.figures import DirectionField, describe, dot_radius
from fluidswarm.orchestrator.lab.figures import field_arrows as arrow_grid
from fluidswarm.orchestrator.lab.states import state_names


def _points(xy: Any) -> list[list[float]]:
    return np.asarray(xy, dtype=float).round(6).tolist()


def _rings(geom: shapely.Geometry) -> list[list[list[float]]]:
    """Every ring (exteriors and holes) of a polygon or multipolygon."""
    rings = []
    for g in getattr(geom, "geoms", [geom]):
        if g.is_empty:
            continue
        rings.append(_points(g.exterior.coords))
        rings += [_points(r.coords) for r in g.interiors]
    return rings


def build_scene(
    scn: Scenario,
    mode: str,
    field: DirectionField | None = None,
    frames: int | None = None,
    notes: list[str] | None = None,
    links: bool = False,
    telemetry: tuple[str, ...] = (),
) -> dict[str, Any]:
    """The scene of a run of `scn`; mode "live" or "replay" (then `frames`, how many
    frames the page will get); arrows where `field` is given; `links`: whether its
    frames carry the links each robot heard; `telemetry`: the names of the frames'
    telemetry columns, in order. Without a pattern: no band ([]) and no curve (None)."""
    outer = np.asarray(scn.domain.outer, dtype=float)
    band, curve = [], None
    if scn.pattern is not None:
        points, closed = pattern_curve(scn)
        band, curve = _rings(band_polygon(scn)), {"points": _points(points), "closed": closed}
    arrows: list[list[float]] = []
    if field is not None:
        p, d = arrow_grid(scn, field)
        arrows = _points(np.column_stack([p, d])) if len(p) else []
    return {
        "type": "scene",
        "mode": mode,
        "run": scn.name,
        "title": describe(scn, scn.swarm.count),
        "n": scn.swarm.count,
        "dt": scn.time.dt,
        "bounds": [*outer.min(axis=0).tolist(), *outer.max(axis=0).tolist()],
        "domain": _points(outer),
        "obstacles": [_points(o) for o in scn.domain.obstacles],
        "band": band,
        "curve": curve,
        "arrows": arrows,
        "movers": [_points(MoverPath(m).polygon) for m in scn.domain.movers],
        "radius": dot_radius(scn),
        "comm_range": scn.control.comm_range,
        "states": list(state_names(scn)),
        "frames": frames,
        "links": links,
        "telemetry": [str(name) for name in telemetry],
        "notes": list(notes or []),
    }


def mover_offsets(paths: list[MoverPath], t: float) -> np.ndarray:
    """(m, 2) reference points of the movers at t (s)."""
    return np.array([p.offset(t) for p in paths], dtype=float).reshape(len(paths), 2)
