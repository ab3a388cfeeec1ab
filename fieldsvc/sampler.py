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

import math
from dataclasses import dataclass

import numpy as np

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


def interpolate(grid: Grid, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear (V, Ex, Ey) (n, 3) at points (x, y); beyond the grid, its edge values.

    Elementwise numpy only, written out so that every point's result is independent of
    the batch it is in.
    """
    ny, nx = grid.shape
    s = grid.spacing
    fx = (np.clip(x, grid.x0, grid.x0 + (nx - 1) * s) - grid.x0) / s
    fy = (np.clip(y, grid.y0, grid.y0 + (ny - 1) * s) - grid.y0) / s
    ix = np.minimum(np.floor(fx), nx - 2)
    iy = np.minimum(np.floor(fy), ny - 2)
    tx = (fx - ix)[:, None]
    ty = (fy - iy)[:, None]
    flat = grid.values.reshape(-1, 3)
    i00 = iy.astype(np.intp) * nx + ix.astype(np.intp)
    # (c00 (1 - tx) + c10 tx) (1 - ty) + (c01 (1 - tx) + c11 tx) ty, in place:
    # np.take and in-place products are several times faster than fresh temporaries.
    lower = np.take(flat, i00, axis=0)
    lower *= 1.0 - tx
    term = np.take(flat, i00 + 1, axis=0)
    term *= tx
    lower += term
    upper = np.take(flat, i00 + nx, axis=0)
    upper *= 1.0 - tx
    np.take(flat, i00 + (nx + 1), axis=0, out=term)
    term *= tx
    upper += term
    lower *= 1.0 - ty
    upper *= ty
    lower += upper
    return lower


def interpolate_one(grid: Grid, x: float, y: float) -> tuple[float, float, float]:
    """`interpolate` for one point in plain Python floats: ~20x less overhead.

    The same IEEE double operations in the same order as the array version (clip as
    min/max, two products then a sum per corner pair), so the bits are the same; the
    sampler tests compare the two on every region.
    """
    ny, nx = grid.shape
    s = grid.spacing
    fx = (min(max(x, grid.x0), grid.x0 + (nx - 1) * s) - grid.x0) / s
    fy = (min(max(y, grid.y0), grid.y0 + (ny - 1) * s) - grid.y0) / s
    ix = float(min(math.floor(fx), nx - 2))
    iy = float(min(math.floor(fy), ny - 2))
    tx, ty = fx - ix, fy - iy
    flat = grid.values.reshape(-1, 3)
    i00 = int(iy) * nx + int(ix)
    c00, c10 = flat[i00].tolist(), flat[i00 + 1].tolist()
    c01, c11 = flat[i00 + nx].tolist(), flat[i00 + nx + 1].tolist()
    out = []
    for k in range(3):
        lower = c00[k] * (1.0 - tx) + c10[k] * tx
        upper = c01[k] * (1.0 - tx) + c11[k] * tx
        out.append(lower * (1.0 - ty) + upper * ty)
    return out[0], out[1], out[2]
