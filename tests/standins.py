"""Stand-ins for the engine tests: a field that needs no solve and a small scenario."""

from __future__ import annotations

import numpy as np

SQUARE_16 = {
    "name": "t",
    "seed": 5,
    "domain": {"outer": [[0, 0], [30, 0], [30, 30], [0, 30]]},
    "pattern": {"kind": "circle", "center": [20, 15], "radius": 3.0},
    "swarm": {
        "count": 16,
        "start": {"kind": "grid", "origin": [4, 13], "rows": 4, "cols": 4, "spacing": 1.0},
    },
    # The stand-in fields below answer point queries only: no sampler grid to tile.
    "field": {"query": "point"},
}
"""16 robots (4 x 4, 1 m apart) west of a circle in an empty 30 m square; no [time]."""


class Toward:
    """A stand-in field: unit vectors toward a point (elementwise, like fieldsvc's)."""

    def __init__(self, target: tuple[float, float]) -> None:
        self.target = np.array(target)

    def direction(self, xy: np.ndarray) -> np.ndarray:
        d = self.target - xy
        n = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1])
        return d / np.maximum(n, 1e-12)[:, None]
