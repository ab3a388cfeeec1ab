"""Eq. (9) on the free-space mesh: Laplace with constant Dirichlet data, scikit-fem.

    laplacian V = 0 in Omega,   V = 0 on the band,   V = 1 on walls, obstacles, electrode

Every boundary of the mesh (outer wall, obstacle holes, the electrode disc) carries
V = 1; the band is a set of interior triangles whose dofs (vertices and, for P2, edge
midpoints) are all fixed at 0. The band edges are interior facets, so they are not in
`basis.get_dofs()`; the band dofs come from the band triangles instead. A direct
solve: an iterative solver at loose tolerance ruins E/|E| where |E| is tiny.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import skfem
from skfem.models.poisson import laplace

from fluidswarm.fieldsvc.mesh import FreeSpaceMesh

# Local node order of `Solution.local_values`: the triangle's vertices, then (P2) the
# midpoints of its edges (0, 1), (1, 2), (0, 2). skfem's ElementTriP2 uses this order;
# `_check_layout` verifies it on every solve, so a change in skfem fails loudly.
P2_EDGES = ((0, 1), (1, 2), (0, 2))


@dataclass(frozen=True)
class Solution:
    """The FEM potential, element by element, ready for point evaluation."""

    points: np.ndarray  # (P, 2) mesh vertices
    triangles: np.ndarray  # (T, 3) vertex indices (scikit-fem's element order)
    local_values: np.ndarray  # (T, 3) for P1, (T, 6) for P2: V at the local nodes
    order: int  # 1 or 2
    n_dofs: int


def solve_laplace(mesh: FreeSpaceMesh, order: int = 2) -> Solution:
    m = skfem.MeshTri(mesh.points.T.copy(), mesh.triangles.T.copy())
    element = skfem.ElementTriP2() if order == 2 else skfem.ElementTriP1()
    basis = skfem.Basis(m, element)
    stiffness = laplace.assemble(basis)

    wall = basis.get_dofs().all()
    band = np.unique(basis.element_dofs[:, mesh.in_band])
    if wall.size == 0 or band.size == 0:
        raise ValueError("field: the mesh has no V = 1 boundary or no band")
    v = np.zeros(basis.N)
    v[wall] = 1.0
    v[band] = 0.0  # a band touching a wall: the target wins
    v = skfem.solve(*skfem.condense(stiffness, x=v, D=np.union1d(wall, band)))

    _check_layout(basis, m, order)
    return Solution(
        points=np.ascontiguousarray(m.p.T),
        triangles=np.ascontiguousarray(m.t.T),
        local_values=np.ascontiguousarray(v[basis.element_dofs].T),
        order=order,
        n_dofs=int(basis.N),
    )


def _check_layout(basis: skfem.Basis, m: skfem.MeshTri, order: int) -> None:
    """The local dofs sit where `local_values` says: vertices, then edge midpoints."""
    where = basis.doflocs[:, basis.element_dofs]  # (2, nloc, T)
    expected = [m.p[:, m.t[i]] for i in range(3)]
    if order == 2:
        expected += [0.5 * (m.p[:, m.t[i]] + m.p[:, m.t[j]]) for i, j in P2_EDGES]
    scale = float(np.ptp(m.p))
    for k, want in enumerate(expected):
        if not np.allclose(where[:, k], want, rtol=0.0, atol=1e-9 * scale):
            raise RuntimeError(f"scikit-fem local dof {k} is not where the sampler expects it")
