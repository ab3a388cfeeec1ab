"""A raster of the sampler grid's cells that answers `Regions.classify` without GEOS.

Most cells of the grid lie wholly in one region; only the cells that a boundary (of
free space, the band or an obstacle) passes near need the exact predicates. The map
holds, per grid cell, the region code of every point in it, or UNSURE:

- cells within 0.3 cell of a boundary are UNSURE: the boundaries are sampled at a
  quarter cell (shapely.segmentize), and every cell within 0.3 cell of a sample is
  marked, so no boundary point comes closer than ~0.17 cell to a sure cell (far beyond
  any rounding in the cell lookup);
- the other cells fall into 4-connected components (scipy.ndimage.label) that no
  boundary crosses, so each component is in one region: that of its first cell's
  centre, from the exact predicates;
- the grid's outermost ring is UNSURE, because `locate` moves every point beyond the
  grid into it.

A point's code from the map is therefore the code GEOS gives it, bit for bit, in any
batch; the map only makes the common case cheap (one gather instead of three
point-in-polygon tests).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from scipy import ndimage

from fluidswarm.common import fieldtile
from fluidswarm.fieldsvc.regions import Regions
from fluidswarm.fieldsvc.sampler import Grid

UNSURE = fieldtile.UNSURE
_SAMPLE = 0.25  # boundary sample spacing, in cells
_REACH = 0.3  # cells marked around each sample, in cells


@dataclass(frozen=True)
class RegionMap:
    """codes (ny * nx,) int8: the region of every point of cell (i, j) at index j nx + i,
    UNSURE where the exact predicates must decide."""

    codes: np.ndarray

    @classmethod
    def build(cls, regions: Regions, grid: Grid) -> RegionMap:
        ny, nx = grid.shape
        s = grid.spacing
        near = np.zeros((ny, nx), bool)
        near[[0, -2, -1], :] = True
        near[:, [0, -2, -1]] = True
        lines = [shapely.boundary(g) for g in (regions.free, regions.band, regions.obstacles)]
        lines = [g for g in lines if not g.is_empty]
        if lines:
            dense = shapely.segmentize(shapely.GeometryCollection(lines), _SAMPLE * s)
            q = shapely.get_coordinates(dense)
            for dx in (-_REACH, _REACH):
                for dy in (-_REACH, _REACH):
                    i = np.floor((q[:, 0] + dx * s - grid.x0) / s).astype(np.intp)
                    j = np.floor((q[:, 1] + dy * s - grid.y0) / s).astype(np.intp)
                    near[np.clip(j, 0, ny - 1), np.clip(i, 0, nx - 1)] = True
        labels, count = ndimage.label(~near)
        codes = np.full(ny * nx, UNSURE, np.int8)
        if count:
            flat = labels.ravel()
            first = np.unique(flat, return_index=True)[1][1:]  # label 0 is `near`
            i, j = first % nx, first // nx
            per_label = regions.classify(grid.x0 + (i + 0.5) * s, grid.y0 + (j + 0.5) * s)
            codes[flat > 0] = per_label[flat[flat > 0] - 1]
        return cls(codes)

    def classify(self, regions: Regions, cell: np.ndarray, xy: np.ndarray) -> np.ndarray:
        """Region codes (n,) int8 of points xy (n, 2) in grid cells `cell` (sampler.locate)."""
        code = self.codes.take(cell)
        unsure = np.flatnonzero(code < 0)
        if unsure.size:
            code[unsure] = regions.classify(xy[unsure, 0], xy[unsure, 1])
        return code
