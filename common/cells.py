"""Beacon cells: the spatial keys that make zenoh's pub/sub range-limited.

A robot publishes its beacon on the key of the cell of its true position and subscribes
to every cell that a point within its reach can lie in (docs/protocol.md, "Beacon
cells"). Reach = comm_range (1 + MOVE_MARGIN); cells are half the reach wide, so the
reach around a point meets at most 5 x 5 cells (~21: `cells_near` leaves out the
corners). Every beacon zenoh carries costs both ends CPU, and these cells carry ~1.7
beacons per one in range (3 x 3 cells of the full reach: ~2.9).

Subscriptions chosen at tick k are in place for the beacons of tick k+1 (declared before
control_k on the same FIFO link), and they cover comm_range around x_(k+1) as long as a
robot moves at most the margin between two control steps; the orchestrator checks that
(`fast_ticks` in the ledger). A robot chooses its cells again only after it has moved
SUBSCRIBE_SLACK of its reach from where it chose them, for a reach that much longer.

Units: metres, world frame. Pure Python floats: a robot process needs nothing else.
"""

from __future__ import annotations

import math

MOVE_MARGIN = 0.05
"""How far (in comm_range) a robot may move between two control steps with its beacon
cells still right."""
SUBSCRIBE_SLACK = 0.02
"""How far (in reach) a robot may move before its beacon cells are chosen again."""


def reach(comm_range: float) -> float:
    """The distance (m) a robot's beacon cells cover around it."""
    return comm_range * (1.0 + MOVE_MARGIN)


def cell_size(comm_range: float) -> float:
    """Edge (m) of a beacon cell: half the reach."""
    return 0.5 * reach(comm_range)


def cell_of(x: float, y: float, size: float) -> tuple[int, int]:
    """The cell holding the point (x, y)."""
    return math.floor(x / size), math.floor(y / size)


def cells_near(x: float, y: float, radius: float, size: float) -> set[tuple[int, int]]:
    """Every cell that a point within `radius` of (x, y) can lie in: the cells of the
    disc's bounding box whose square comes within `radius` (plus a rounding slack)."""
    x0, y0 = math.floor((x - radius) / size), math.floor((y - radius) / size)
    x1, y1 = math.floor((x + radius) / size), math.floor((y + radius) / size)
    limit = (radius * (1.0 + 1e-9)) ** 2
    cells = set()
    for cx in range(x0, x1 + 1):
        dx = max(cx * size - x, 0.0, x - (cx + 1) * size)
        for cy in range(y0, y1 + 1):
            dy = max(cy * size - y, 0.0, y - (cy + 1) * size)
            if dx * dx + dy * dy <= limit:
                cells.add((cx, cy))
    return cells


class CellChoice:
    """Which cells one robot subscribes to: chosen again only after it moved the slack.
    size: the cell edge, reach: the distance its cells cover (m; see above)."""

    def __init__(self, size: float, reach: float) -> None:
        self.size = size
        self.radius = reach * (1.0 + SUBSCRIBE_SLACK)
        self._slack2 = (SUBSCRIBE_SLACK * reach) ** 2
        self._around: tuple[float, float] | None = None

    def update(self, x: float, y: float) -> set[tuple[int, int]] | None:
        """The cells to subscribe to from the robot's true position (x, y), or None if
        the current ones still serve."""
        if self._around is not None:
            dx, dy = x - self._around[0], y - self._around[1]
            if dx * dx + dy * dy <= self._slack2:
                return None
        self._around = (x, y)
        return cells_near(x, y, self.radius, self.size)
