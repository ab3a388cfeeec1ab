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

from common import geometry

if TYPE_CHECKING:
    from common.scenario import Scenario

REGION_FREE = 0
REGION_BAND = 1
REGION_OBSTACLE = 2
REGION_OUTSIDE = 3
REGION_NAMES = ("free", "band", "obstacle", "outside")  # indexed by code


@dataclass(frozen=True)
class Regions:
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

    def toward_free(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Vector (n, 2) from each point to its nearest point of Omega, and its length (n,).

        Zero for points in Omega (or on its boundary).
        """
        lines = shapely.shortest_line(shapely.points(x, y), self.free)
        end = shapely.get_coordinates(lines).reshape(-1, 2, 2)[:, 1]
        dx = end[:, 0] - x
        dy = end[:, 1] - y
        return np.column_stack([dx, dy]), np.sqrt(dx * dx + dy * dy)
