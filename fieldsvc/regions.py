"""Where a point is: free space, band, obstacle or outside, from the exact geometry.

Codes (int8), as answered by `Field.region` and the field service:
    REGION_FREE     0  in Omega (outer polygon shrunk by the margin, minus grown
                       obstacles), off the band; the interior electrode disc is free
    REGION_BAND     1  in the band (closed set: its edges count as band)
    REGION_OBSTACLE 2  in a grown obstacle or on its boundary, not in Omega
    REGION_OUTSIDE  3  anything else: beyond the walls (or on them), or in a pocket
                       of the domain that obstacles cut off from the pattern
The tests are shapely's (GEOS) prepared point-in-polygon predicates: exact for each
point and independent of what else is in the batch.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import shapely
from shapely.geometry import Polygon

from fluidswarm.common import geometry

if TYPE_CHECKING:
    from fluidswarm.common.scenario import Scenario

REGION_FREE = 0
REGION_BAND = 1
REGION_OBSTACLE = 2
REGION_OUTSIDE = 3
REGION_NAMES = ("free", "band", "obstacle", "outside")  # indexed by code
FAR_CLIP = 1000.0


@dataclass(frozen=True)
class Regions:
    """The scenario's free space, band and grown obstacles, prepared for point queries."""

    free: Polygon
    band: Polygon
    obstacles: shapely.Geometry

    @classmethod
    def from_scenario(cls, scn: Scenario) -> Regions:
        regions = cls(
            free=geometry.free_space(scn),
            band=geometry.band_polygon(scn),
            obstacles=geometry.grown_obstacles(scn),
        )
        for g in (regions.free, regions.band, regions.obstacles):
            shapely.prepare(g)
        return regions

    def classify(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Region code (n,) int8 of each point (x, y), world frame, metres."""
        in_free = shapely.contains_xy(self.free, x, y)
        code = np.where(in_free, REGION_FREE, REGION_OUTSIDE).astype(np.int8)
        rest = np.flatnonzero(~in_free)
        if rest.size and not self.obstacles.is_empty:
            hit = shapely.intersects_xy(self.obstacles, x[rest], y[rest])
            code[rest[hit]] = REGION_OBSTACLE
        code[shapely.intersects_xy(self.band, x, y)] = REGION_BAND
        return code

    def classify_one(self, x: float, y: float) -> int:
        """`classify` of one point: the same predicates on plain floats (a robot's query)."""
        if shapely.intersects_xy(self.band, x, y):
            return REGION_BAND
        if shapely.contains_xy(self.free, x, y):
            return REGION_FREE
        if not self.obstacles.is_empty and shapely.intersects_xy(self.obstacles, x, y):
            return REGION_OBSTACLE
        return REGION_OUTSIDE

    def toward_free(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Unit vector (n, 2) from each point to its nearest point of Omega, and the distance.

        Both NaN where there is no direction: for points in Omega or on its boundary,
        and where GEOS finds no nearest point. GEOS squares coordinate differences, so
        points beyond FAR_CLIP diameters from the domain are first moved to that
        distance (the direction then aims within 1/FAR_CLIP rad of the exact one).
        """
        xmin, ymin, xmax, ymax = self.free.bounds
        reach = FAR_CLIP * max(xmax - xmin, ymax - ymin)
        near_x = np.clip(x, xmin - reach, xmax + reach)
        near_y = np.clip(y, ymin - reach, ymax + reach)
        end = shapely.get_point(shapely.shortest_line(shapely.points(near_x, near_y), self.free), 1)
        dx = shapely.get_x(end) - x
        dy = shapely.get_y(end) - y
        # Scaled so that nothing overflows, whatever the (finite) input.
        scale = np.maximum(np.abs(dx), np.abs(dy))
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            ux, uy = dx / scale, dy / scale
            norm = np.sqrt(ux * ux + uy * uy)
            return np.column_stack([ux / norm, uy / norm]), scale * norm
