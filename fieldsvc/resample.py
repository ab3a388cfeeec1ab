"""Resampling the FEM solution onto the sampler's grid (done once per field).

Grid nodes on the mesh get the P1/P2 solution evaluated exactly in their triangle.
Grid nodes off the mesh (in obstacles, beyond the walls, in the electrode disc) get
V = 1 and an E of the magnitude found at the nearest mesh node, pointing to the
nearest point of the meshed region. Near a wall that is the inward normal, the
direction the field itself has there, so the interpolated E stays continuous across
walls and still points back into free space.
"""

from __future__ import annotations

import numpy as np
import shapely
from matplotlib.tri import TrapezoidMapTriFinder, Triangulation
from scipy import ndimage

from fluidswarm.fieldsvc.mesh import FreeSpaceMesh
from fluidswarm.fieldsvc.sampler import Grid, grid_over
from fluidswarm.fieldsvc.solve import P2_EDGES, Solution


def build_grid(
    solution: Solution,
    mesh: FreeSpaceMesh,
    bounds: tuple[float, float, float, float],
    spacing: float,
) -> Grid:
    x0, y0, nx, ny = grid_over(bounds, spacing)
    gx, gy = np.meshgrid(x0 + spacing * np.arange(nx), y0 + spacing * np.arange(ny))
    finder = TrapezoidMapTriFinder(
        Triangulation(solution.points[:, 0], solution.points[:, 1], solution.triangles)
    )
    # Trapezoid-map point location: ~1e6 grid nodes in under a second.
    tri = finder(gx.ravel(), gy.ravel()).reshape(ny, nx)

    values = np.empty((ny, nx, 3))
    on_mesh = tri >= 0
    values[on_mesh] = evaluate(solution, tri[on_mesh], gx[on_mesh], gy[on_mesh])
    _fill_off_mesh(values, ~on_mesh, gx, gy, mesh)
    return Grid(x0=x0, y0=y0, spacing=spacing, values=values)


def evaluate(solution: Solution, tri: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(V, Ex, Ey) (n, 3) of the FEM solution at points (x, y) lying in triangles `tri`.

    Barycentric coordinates l0, l1, l2. P1 shape functions l_i; P2 shape functions
    l_i (2 l_i - 1) at the vertices and 4 l_i l_j at the edge midpoints.
    """
    p = solution.points[solution.triangles[tri]]  # (n, 3, 2)
    u = solution.local_values[tri]
    ax, ay = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    det = ax[:, 0] * ay[:, 1] - ax[:, 1] * ay[:, 0]
    rx, ry = x - p[:, 0, 0], y - p[:, 0, 1]
    lam = np.empty((len(x), 3))
    lam[:, 1] = (ay[:, 1] * rx - ay[:, 0] * ry) / det
    lam[:, 2] = (ax[:, 0] * ry - ax[:, 1] * rx) / det
    lam[:, 0] = 1.0 - lam[:, 1] - lam[:, 2]
    grad = np.empty((len(x), 3, 2))  # grad l_i, constant on a triangle
    grad[:, 1] = np.column_stack([ay[:, 1], -ay[:, 0]]) / det[:, None]
    grad[:, 2] = np.column_stack([-ax[:, 1], ax[:, 0]]) / det[:, None]
    grad[:, 0] = -grad[:, 1] - grad[:, 2]

    if solution.order == 1:
        v = np.einsum("nk,nk->n", u, lam)
        dv = np.einsum("nk,nkd->nd", u, grad)
    else:
        v = np.einsum("nk,nk->n", u[:, :3], lam * (2.0 * lam - 1.0))
        dv = np.einsum("nk,nkd->nd", u[:, :3], (4.0 * lam - 1.0)[:, :, None] * grad)
        for k, (i, j) in enumerate(P2_EDGES):
            uk = u[:, 3 + k]
            v += 4.0 * uk * lam[:, i] * lam[:, j]
            dv += (4.0 * uk)[:, None] * (
                lam[:, j, None] * grad[:, i] + lam[:, i, None] * grad[:, j]
            )
    return np.column_stack([v, -dv[:, 0], -dv[:, 1]])


def _fill_off_mesh(
    values: np.ndarray, off: np.ndarray, gx: np.ndarray, gy: np.ndarray, mesh: FreeSpaceMesh
) -> None:
    """V = 1; E = |E| of the nearest on-mesh grid node along the unit vector to the
    nearest point of the meshed region."""
    if not off.any():
        return
    iy, ix = ndimage.distance_transform_edt(off, return_distances=False, return_indices=True)
    near = values[iy[off], ix[off], 1:]
    magnitude = np.hypot(near[:, 0], near[:, 1])

    px, py = gx[off], gy[off]
    lines = shapely.shortest_line(shapely.points(px, py), mesh.domain)
    to = shapely.get_coordinates(lines).reshape(-1, 2, 2)[:, 1] - np.column_stack([px, py])
    length = np.hypot(to[:, 0], to[:, 1])
    # A node on the boundary itself (length ~ 0) has no direction to its nearest point:
    # it takes the E of its nearest mesh node, which there is the wall's inward normal.
    far = length > 1e-12 * mesh.domain.length
    e = near.copy()
    e[far] = to[far] * (magnitude[far] / length[far])[:, None]
    values[off, 0] = 1.0
    values[off, 1:] = e
