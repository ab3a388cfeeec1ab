"""A robot's field answers: from its field tile where it can, from a point query where
only the exact geometry can say (common/fieldtile.py).

With `field_query = "tile"` the robot keeps the tile of its sensed position's cell and
asks for a new one only when its position leaves it; inside the tile it interpolates
itself, with the bits of the service's own answer. With "point" it asks every control
step (a field outage then hits every robot at once). orchestrator/sim/field_cache_model.py
models exactly this, so the in-process engine knows which robots get no answer during
an outage. With movers in the field every state names the field version of its tick
(common/fieldversions.py): a tile is of one version, and a new version needs a new one.
"""

from __future__ import annotations

from collections.abc import Callable

from fluidswarm.common import fieldtile

Point = Callable[[float, float, int], "tuple[float, float] | None"]
TileFetch = Callable[[float, float, int], "fieldtile.Tile | None"]


class FieldCache:
    """direction(x, y): E/|E| at the sensed position, or None if no answer came."""

    def __init__(self, query: str, point: Point, fetch_tile: TileFetch) -> None:
        self.query = query
        self._point = point
        self._fetch = fetch_tile
        self.tile: fieldtile.Tile | None = None
        self.version = 0  # the field version of `tile`
        self.tiles = 0  # tiles fetched
        self.points = 0  # point queries asked

    def direction(self, x: float, y: float, version: int = 0) -> tuple[float, float] | None:
        """E/|E| of field `version` at (x, y), or None if no answer came."""
        if self.query == "tile":
            tile = self.tile
            if (
                tile is None
                or version != self.version
                or not tile.covers(*tile.frame.cell_of(x, y))
            ):
                fetched = self._fetch(x, y, version)
                if fetched is None:
                    return None  # the service is down: the old tile does not hold x
                self.tile, tile, self.version = fetched, fetched, version
                self.tiles += 1
            answer = tile.direction(x, y)
            if answer is not None:
                return answer
        self.points += 1
        return self._point(x, y, version)
