"""A continuous, fast, batch-order-independent sampler of the FEM field.

The P2 solution (V and E = -grad V) is evaluated once at the nodes of a regular grid
of spacing `field.grid_spacing` covering the outer polygon's bounding box plus a
margin; queries are bilinear interpolation of the nodal (V, Ex, Ey). That makes E
continuous everywhere (the P2 gradient itself jumps at element edges, a P1 gradient
is constant per element: robots following it chatter along edges) and costs a few
gathers per point.

Grid nodes off the mesh carry an extension of the field (fieldsvc/resample.py) that
keeps the interpolation continuous across walls and pointing back into free space.

`interpolate` is elementwise numpy only (no reductions, no BLAS): a point's answer
has the same bits whether it is evaluated alone or in a batch of a million, which
the lock-step equality of agent processes and the in-process engine relies on.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from fluidswarm.common import fieldtile

GRID_MARGIN_CELLS = 2


@dataclass(frozen=True)
class Grid:
    """(V, Ex, Ey) at the nodes of a regular grid, node (i, j) at (x0 + i s, y0 + j s)."""

    x0: float
    y0: float
    spacing: float
    values: np.ndarray  # (ny, nx, 3) float64: V, Ex, Ey

    @property
    def shape(self) -> tuple[int, int]:
        return self.values.shape[0], self.values.shape[1]

    @functools.cached_property
    def frame(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """`locate`'s constants: lowest and highest node, last cell, flat-index weights."""
        ny, nx = self.shape
        lo = np.array([self.x0, self.y0])
        hi = np.array([self.x0 + (nx - 1) * self.spacing, self.y0 + (ny - 1) * self.spacing])
        return lo, hi, np.array([nx - 2.0, ny - 2.0]), np.array([1.0, nx])

    @functools.cached_property
    def geometry(self) -> fieldtile.GridFrame:
        """The grid's nodes as a common.fieldtile.GridFrame (what a robot is told)."""
        ny, nx = self.shape
        return fieldtile.GridFrame(self.x0, self.y0, self.spacing, nx, ny)

    def axes(self) -> tuple[np.ndarray, np.ndarray]:
        """Node x coordinates (nx,) and y coordinates (ny,)."""
        ny, nx = self.shape
        return self.x0 + self.spacing * np.arange(nx), self.y0 + self.spacing * np.arange(ny)


def grid_over(
    bounds: tuple[float, float, float, float], spacing: float
) -> tuple[float, float, int, int]:
    """Origin and node counts of a grid covering `bounds` plus GRID_MARGIN_CELLS cells."""
    xmin, ymin, xmax, ymax = bounds
    m = GRID_MARGIN_CELLS * spacing
    nx = math.ceil((xmax - xmin + 2 * m) / spacing) + 1
    ny = math.ceil((ymax - ymin + 2 * m) / spacing) + 1
    return xmin - m, ymin - m, nx, ny


def locate(grid: Grid, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The grid cell of each point (n, 2) and its position in it: (flat index (n,) of the
    cell's lower-left node, (tx, ty) (n, 2) in [0, 1]). Points beyond the grid are moved
    to its edge first, so they land in its outermost cells."""
    lo, hi, last_cell, to_flat = grid.frame
    f = np.maximum(xy, lo)
    np.minimum(f, hi, out=f)
    f -= lo
    f /= grid.spacing
    corner = np.floor(f)
    np.minimum(corner, last_cell, out=corner)
    f -= corner
    # Whole numbers far below 2^53: the product is exact, whatever BLAS does.
    return (corner @ to_flat).astype(np.intp), f


def interpolate(grid: Grid, cell: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Bilinear (V, Ex, Ey) (n, 3) at the points `locate` placed in `cell` at `t`.

    Elementwise numpy only, written out so that every point's result is independent of
    the batch it is in: (c00 (1 - tx) + c10 tx) (1 - ty) + (c01 (1 - tx) + c11 tx) ty,
    the products and sums in that order (as in `interpolate_one`).
    """
    nx = grid.shape[1]
    flat = grid.values.reshape(-1, 3)
    # One gather of the four corners (n, 4, 3), then both rows of the cell at once.
    corners = flat.take(cell[:, None] + np.array([0, nx, 1, nx + 1]), axis=0)
    tx = t[:, None, :1]
    rows = corners[:, :2] * (1.0 - tx)
    rows += corners[:, 2:] * tx
    ty = t[:, 1:]
    out = rows[:, 0] * (1.0 - ty)
    out += rows[:, 1] * ty
    return out


def interpolate_one(grid: Grid, x: float, y: float) -> tuple[float, float, float]:
    """`interpolate` for one point in plain Python floats: ~20x less overhead.

    The same IEEE double operations in the same order as the array version (clip as
    min/max, two products then a sum per corner pair), so the bits are the same; the
    sampler tests compare the two on every region. It is common.fieldtile's, the one a
    robot runs on its field tile.
    """
    flat = grid.values.reshape(-1, 3)
    nx = grid.shape[1]
    return fieldtile.interpolate_one(grid.geometry, lambda i, j: flat[j * nx + i].tolist(), x, y)
