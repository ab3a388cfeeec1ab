"""A point's region from the boundary edges near it, exactly: the region map's unsure cells.

The region map (fieldsvc/regionmap.py) cannot give a region to a grid cell that a
boundary passes near (UNSURE). A robot's swarm settles exactly there, on the edge of
the band where the field stops pushing it, so without more than the map most robots
of a converged run would ask the field service for a point every control step. A
**probe** of such a cell holds:

- a reference point r in the cell, on no boundary, and whether r lies in each of the
  three geometries of a region (free space, an open set; the band and the grown
  obstacles, closed sets), from the field service's exact predicates;
- every boundary edge of each geometry that meets the cell (grown by PROBE_MARGIN).

A point p of the cell is in a geometry iff it is on one of its edges (closed sets), or
r is in it and the segment p r crosses its boundary an even number of times, or r is
not and the segment crosses it an odd number of times: the crossing-number argument on
a segment instead of a ray. The segment stays inside the (convex) cell, so only the
edges meeting the cell can cross it.

Every orientation sign is exact: a floating-point filter (Shewchuk's error bound for
orient2d) and exact rational arithmetic where the filter cannot decide. The answer is
therefore the exact one for the geometry's vertices as stored, whoever computes it: a
robot from its tile (common/fieldtile.py), the field service or the in-process engine
(fieldsvc/regionmap.py), whatever else their floating-point work does. A vertex that
lies exactly on the line p r counts as left of it (a symbolic perturbation of the
line), which keeps the parity right when the segment passes through a vertex.

Units: metres, world frame. Plain Python floats: what a robot process runs.
"""

from __future__ import annotations

from fractions import Fraction
from typing import NamedTuple

from fluidswarm.common import wire

FREE, BAND, OBSTACLES = 0, 1, 2
"""The geometries of a region, in the order of `Probe.edges` and the bits of `inside`."""
PROBE_MARGIN = 0.01
"""How far (in cells) beyond its cell a probe's edges reach: a point whose cell was
found by rounded arithmetic may lie a rounding error outside the cell's exact box."""

Edge = tuple[float, float, float, float]  # (ax, ay, bx, by)

_EPS = 2.0**-53
ERRBOUND = (3.0 + 16.0 * _EPS) * _EPS  # Shewchuk's ccwerrboundA
TINY = 1e-290  # below it the products may have lost bits to underflow: decide exactly


def orient(ax: float, ay: float, bx: float, by: float, cx: float, cy: float) -> int:
    """The exact sign of (b - a) x (c - a): 1 if c is left of the line a -> b, -1 if
    right, 0 if on it."""
    left = (bx - ax) * (cy - ay)
    right = (by - ay) * (cx - ax)
    det = left - right
    bound = ERRBOUND * (abs(left) + abs(right))
    if bound > TINY:
        if det > bound:
            return 1
        if -det > bound:
            return -1
    exact = (Fraction(bx) - Fraction(ax)) * (Fraction(cy) - Fraction(ay)) - (
        Fraction(by) - Fraction(ay)
    ) * (Fraction(cx) - Fraction(ax))
    return (exact > 0) - (exact < 0)


def crossings(edges: tuple[Edge, ...], px: float, py: float, rx: float, ry: float) -> int:
    """-1 if p lies on one of `edges`; else the parity (0 or 1) of the number of edges
    that the segment p r crosses (r on none of them)."""
    odd = 0
    for ax, ay, bx, by in edges:
        on_line = orient(ax, ay, bx, by, px, py)
        if on_line == 0 and min(ax, bx) <= px <= max(ax, bx) and min(ay, by) <= py <= max(ay, by):
            return -1
        # a and b on different sides of the line p -> r (on it counts as left) ...
        if (orient(px, py, rx, ry, ax, ay) >= 0) != (orient(px, py, rx, ry, bx, by) >= 0):
            # ... and p and r on strictly different sides of the line a -> b.
            if on_line * orient(ax, ay, bx, by, rx, ry) < 0:
                odd ^= 1
    return odd


class Probe(NamedTuple):
    """The exact region test of one unsure cell: reference point (rx, ry), `inside` bit
    g set if it lies in geometry g (FREE, BAND, OBSTACLES), and each geometry's edges
    that meet the cell."""

    rx: float
    ry: float
    inside: int
    edges: tuple[tuple[Edge, ...], tuple[Edge, ...], tuple[Edge, ...]]

    def _member(self, geometry: int, x: float, y: float, closed: bool) -> bool:
        parity = crossings(self.edges[geometry], x, y, self.rx, self.ry)
        if parity < 0:
            return closed
        return bool((self.inside >> geometry) & 1) != bool(parity)

    def region(self, x: float, y: float) -> int:
        """The region code of (x, y), a point of the probe's cell: the band wins (its
        edges included), then free space (its interior), then the grown obstacles (their
        boundary included); anything else is outside (fieldsvc/regions.py)."""
        if self._member(BAND, x, y, closed=True):
            return wire.REGION_BAND
        if self._member(FREE, x, y, closed=False):
            return wire.REGION_FREE
        if self._member(OBSTACLES, x, y, closed=True):
            return wire.REGION_OBSTACLE
        return wire.REGION_OUTSIDE
