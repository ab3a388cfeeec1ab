"""The triangulation of the free space Omega on which eq. (9) is solved.

Omega is the outer polygon shrunk by the safety margin minus the grown obstacles
(`common.geometry.free_space`), minus a small disc around the interior electrode of a
closed pattern. The band's two edges (one for an open pattern) are constrained
segments inside the mesh, and every triangle knows whether it lies in the band, so
the V = 0 dofs are picked topologically, with no distance tolerance.

Mesher: Shewchuk's Triangle (PyPI `triangle`). Its conforming Delaunay mode ('D')
makes every triangle Delaunay, which makes the P1 stiffness matrix an M-matrix: the
discrete solution then has no spurious local minimum off the band. Licence caveat in
docs/field.md. All lengths in metres, world frame of the scenario.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import triangle
from shapely.geometry import Point, Polygon

from fluidswarm.common import geometry

if TYPE_CHECKING:
    from fluidswarm.common.scenario import Scenario

# p: PSLG; q30: no angle below 30 degrees; D: conforming Delaunay; A: regional attributes
# (marks band triangles); Q: quiet. The area bound is appended at run time.
TRIANGLE_SWITCHES = "pq30DAQ"
_ELECTRODE_MIN_SEGMENTS = 16
_BAND_ATTRIBUTE = 1.0


@dataclass(frozen=True)
class Electrode:
    """The V = 1 disc standing in for the paper's interior point of a closed pattern.

    A single V = 1 node has zero capacity in 2-D (its influence shrinks with the mesh
    size); a disc of fixed radius is a well-posed boundary whose solution converges.
    """

    center: tuple[float, float]
    radius: float
    polygon: Polygon


@dataclass(frozen=True)
class FreeSpaceMesh:
    points: np.ndarray  # (P, 2) vertex coordinates
    triangles: np.ndarray  # (T, 3) vertex indices, counter-clockwise
    in_band: np.ndarray  # (T,) bool: triangle lies in the band (V = 0)
    domain: Polygon  # the meshed region: Omega minus the electrode disc
    electrode: Electrode | None


def electrode(scn: Scenario) -> Electrode | None:
    """Disc of radius min(h/2, d/4) at `interior_max_point`, d its distance to the band.

    h is the SPH smoothing length (a physical length, so the radius does not change with
    the mesh size and the solution converges under refinement). None where an obstacle
    covers the point (a mover inside the pattern, common/fieldversions.py): that
    obstacle is a V = 1 boundary inside the pattern and takes the electrode's place.
    """
    c = geometry.interior_max_point(scn)
    if c is None:
        return None
    centre = Point(c)
    free = geometry.free_space(scn)
    if not free.contains(centre):
        return None
    clearance = min(geometry.band_polygon(scn).distance(centre), free.boundary.distance(centre))
    radius = min(0.5 * scn.sph.h, 0.25 * clearance)
    n = max(
        _ELECTRODE_MIN_SEGMENTS, math.ceil(2.0 * math.pi * radius / (0.5 * scn.field.mesh_size))
    )
    a = np.arange(n) * (2.0 * math.pi / n)
    ring = np.column_stack([c[0] + radius * np.cos(a), c[1] + radius * np.sin(a)])
    return Electrode(center=(float(c[0]), float(c[1])), radius=float(radius), polygon=Polygon(ring))


def mesh_free_space(scn: Scenario) -> FreeSpaceMesh:
    """Triangulate Omega with target edge length `field.mesh_size`."""
    size = scn.field.mesh_size
    free = geometry.free_space(scn)
    band = geometry.band_polygon(scn)
    disc = electrode(scn)

    rings = [free.exterior, *free.interiors, band.exterior, *band.interiors]
    holes = [Polygon(r).representative_point().coords[0] for r in free.interiors]
    if disc is not None:
        rings.append(disc.polygon.exterior)
        holes.append(disc.center)
    vertices, segments = _pslg([_resample(np.asarray(r.coords)[:-1], size) for r in rings])

    # One seed per piece of the band in free space: an obstacle over the band (a mover,
    # common/fieldversions.py) may cover a seed or cut the band in pieces.
    pieces = band.intersection(free)
    seeds = [p.representative_point() for p in getattr(pieces, "geoms", [pieces]) if p.area > 0]
    if not seeds:
        raise ValueError("field: no part of the band is free space (obstacles cover it all)")
    tri_in = {
        "vertices": vertices,
        "segments": segments,
        "regions": np.array([[q.x, q.y, _BAND_ATTRIBUTE, 0.0] for q in seeds]),
    }
    if holes:
        tri_in["holes"] = np.asarray(holes, dtype=float)
    # Area of an equilateral triangle of edge `size`.
    area = math.sqrt(3.0) / 4.0 * size * size
    out = triangle.triangulate(tri_in, f"{TRIANGLE_SWITCHES}a{area:.12f}")

    domain = free if disc is None else free.difference(disc.polygon)
    return FreeSpaceMesh(
        points=np.ascontiguousarray(out["vertices"], dtype=float),
        triangles=np.ascontiguousarray(out["triangles"], dtype=np.intp),
        in_band=out["triangle_attributes"][:, 0] == _BAND_ATTRIBUTE,
        domain=domain,
        electrode=disc,
    )


def _resample(ring: np.ndarray, size: float) -> np.ndarray:
    """Split every edge of a closed ring (M, 2) into pieces no longer than `size`.

    Triangle would split long boundary edges anyway; doing it here keeps the boundary
    triangles well shaped and the PSLG free of needle-thin slivers along long walls.
    """
    nxt = np.roll(ring, -1, axis=0)
    lengths = np.hypot(*(nxt - ring).T)
    pieces = np.maximum(1, np.ceil(lengths / size).astype(int))
    out = [
        p + (np.arange(n) / n)[:, None] * (q - p) for p, q, n in zip(ring, nxt, pieces, strict=True)
    ]
    return np.vstack(out)


def _pslg(rings: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and closed-ring segments of a planar straight-line graph."""
    vertices, segments, offset = [], [], 0
    for r in rings:
        n = len(r)
        idx = np.arange(n) + offset
        vertices.append(r)
        segments.append(np.column_stack([idx, np.roll(idx, -1)]))
        offset += n
    return np.vstack(vertices), np.vstack(segments)
