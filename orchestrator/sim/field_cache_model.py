"""The robots' field caches, modelled: which robots get a field answer at a control step.

A robot asks the field service for the tile of the grid around its sensed position and
keeps it while its position's cell lies in the tile (common/fieldtile.py,
agent/fieldcache.py); it needs a point query only where its tile cannot answer (an
obstacle, outside, the grid's outermost ring). So during a field outage a robot
still steers by its tile, and it fails (keeps its last direction) only where it needs
the service. Which robot holds which tile is a pure function of its sensed positions:
this model replays it for the in-process robots and for the lock-step ledger, so field
outages stay bit-identical between the engines. With `[field] query = "point"` a robot
asks every control step and every one fails during an outage. With movers in the field
(common/fieldversions.py) a tile is of one version: when the version changes, every
robot needs a new tile.
"""

from __future__ import annotations

import numpy as np

from fluidswarm.common import wire
from fluidswarm.common.fieldtile import TILE_CELLS, TILE_MARGIN
from fluidswarm.fieldsvc.electrostatic import Field
from fluidswarm.fieldsvc.fieldset import FieldSet
from fluidswarm.fieldsvc.sampler import locate


class FieldCacheModel:
    """The tile each of n robots holds (-1: none), of which field version, and whether
    each gets an answer."""

    def __init__(self, fields: FieldSet | Field, n: int, query: str) -> None:
        self.fields = FieldSet.of(fields)
        self.query = query
        self.tile = np.full((n, 2), -1, np.int64)
        self.version = np.zeros(n, np.int64)

    def forget(self, slots: np.ndarray) -> None:
        """These robots start again with no tile (a restart)."""
        self.tile[slots] = -1

    def answered(self, x: np.ndarray, active: np.ndarray, outage: bool, tick: int) -> np.ndarray:
        """Which active robots at sensed positions x (n, 2) at `tick` get a field answer
        (n,) bool; the robots that need a new tile (or one of the tick's version) fetch
        it (it arrives unless the service is down)."""
        if self.query == "point":
            return active & (not outage)
        version = self.fields.version_at(tick)
        field = self.fields.at(version)
        frame = field.grid.geometry
        cell, _ = locate(field.grid, x)
        ix, iy = cell % frame.nx, cell // frame.nx
        held = self.tile
        lo = np.maximum(held * TILE_CELLS - TILE_MARGIN, 0)
        hi = np.minimum((held + 1) * TILE_CELLS + TILE_MARGIN, [frame.nx - 1, frame.ny - 1])
        covered = (held[:, 0] >= 0) & (lo[:, 0] <= ix) & (ix < hi[:, 0])
        covered &= (lo[:, 1] <= iy) & (iy < hi[:, 1]) & (self.version == version)
        fetch = active & ~covered
        if not outage and fetch.any():
            held[fetch, 0] = ix[fetch] // TILE_CELLS
            held[fetch, 1] = iy[fetch] // TILE_CELLS
            self.version[fetch] = version
            covered |= fetch
        code = field.local_region(x)
        local = covered & ((code == wire.REGION_FREE) | (code == wire.REGION_BAND))
        return active & (local | (not outage))
