"""Which robots are near each other in the ground truth: a Verlet pair list.

The channel needs every pair within the communication range at every tick, and the
collision accounting every pair closer than that. A k-d tree (scipy cKDTree) finds the
pairs within reach + skin; the list stays valid, and is reused, until some robot has
moved more than skin / 2 since it was built (two robots then closed at most `skin`). Cost
linear in N per build, and a build every skin / (2 v dt) ticks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree


@dataclass(frozen=True)
class Pairs:
    """Candidate pairs i < j (P,) each, sorted by (i, j): a superset of the pairs within
    `reach`. `generation` changes whenever the list is rebuilt."""

    i: np.ndarray
    j: np.ndarray
    generation: int


class PairList:
    """Pairs within reach (metres) of true positions (N, 2), rebuilt lazily."""

    def __init__(self, reach: float, skin: float) -> None:
        self.reach = reach
        self.skin = skin
        self._ref: np.ndarray | None = None
        self._pairs = Pairs(np.zeros(0, np.int64), np.zeros(0, np.int64), -1)

    def update(self, x: np.ndarray) -> Pairs:
        if self._ref is None or self._moved_too_far(x):
            self._build(x)
        return self._pairs

    def _moved_too_far(self, x: np.ndarray) -> bool:
        d = x - self._ref
        half = 0.5 * self.skin
        return bool((d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]).max(initial=0.0) > half * half)

    def _build(self, x: np.ndarray) -> None:
        ij = cKDTree(x).query_pairs(self.reach + self.skin, output_type="ndarray")
        ij = ij[np.lexsort((ij[:, 1], ij[:, 0]))] if len(ij) else ij.reshape(0, 2)
        self._ref = x.copy()
        self._pairs = Pairs(
            ij[:, 0].astype(np.int64), ij[:, 1].astype(np.int64), self._pairs.generation + 1
        )
