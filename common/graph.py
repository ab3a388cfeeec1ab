"""The radio-range graph of a swarm at a frame: robots joined when at most a distance
apart (the radio's range, or the kernel's support); its components and its Laplacian.
What the metrics of every controller read (docs/metrics.md): fragments, relative
connectivity, the eigenvalues that predict consensus.

Units: metres.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree


def pairs_within(xy: np.ndarray, radius: float) -> np.ndarray:
    """(P, 2) index pairs i < j of the robots (N, 2) at most `radius` apart (robots with
    positions that are not finite have no pair)."""
    finite = np.flatnonzero(np.isfinite(xy).all(axis=1))
    return finite[cKDTree(xy[finite]).query_pairs(radius, output_type="ndarray")].reshape(-1, 2)


def components(xy: np.ndarray, radius: float) -> tuple[int, np.ndarray]:
    """Connected components of the graph joining robots at most `radius` (m) apart:
    their number and each robot's component label (N,). A robot whose position is not
    finite (a blown-up simulation) is a component of its own."""
    n = len(xy)
    pairs = pairs_within(xy, radius)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    count, labels = connected_components(graph, directed=False)
    return int(count), labels


def component_series(x: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Per frame of x (T, N, 2): number of components and robots outside the largest."""
    n_frames, n = x.shape[:2]
    count = np.empty(n_frames, dtype=np.intp)
    outside = np.empty(n_frames, dtype=np.intp)
    for f in range(n_frames):
        count[f], labels = components(x[f], radius)
        outside[f] = n - np.bincount(labels).max()
    return count, outside


def laplacian(xy: np.ndarray, radius: float) -> np.ndarray:
    """The graph Laplacian L = D - A (N, N) of the robots at most `radius` apart."""
    n = len(xy)
    a = np.zeros((n, n))
    p = pairs_within(xy, radius)
    a[p[:, 0], p[:, 1]] = a[p[:, 1], p[:, 0]] = 1.0
    return np.diag(a.sum(axis=1)) - a
