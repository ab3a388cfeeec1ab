"""`Field`: a scenario's electrostatic field (eq. 9), built or loaded, and sampled in batch.

    field = Field.from_scenario("scenarios/fig2_field.toml")
    V, E, region = field.sample(xy)       # xy (n, 2) metres, world frame

- V (n,): the potential, 0 on the band, 1 on walls, obstacles and the electrode;
  exactly 0 in the band and exactly 1 in obstacles and outside.
- E (n, 2): the unit vector E/|E|, E = -grad V (what eq. 12 uses). Zero in the band and
  where |E| < DIRECTION_THRESHOLD / D (D the diagonal of the outer polygon's bounding
  box): there the field has no usable direction (A6). In an obstacle or outside the
  domain: the unit vector to the nearest point of free space.
- region (n,) int8: fieldsvc.regions codes.

Every answer is defined (finite) for any finite input; a NaN or infinite input raises
ValueError naming the first bad row. The computation is elementwise per point (the
bilinear sampler and per-point shapely predicates), so a point's answer has the same
bits alone and in any batch.
"""

from __future__ import annotations

import json
import math
import time
import warnings
from array import array
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
from shapely.geometry import Polygon

from fluidswarm.common import fieldtile
from fluidswarm.common.scenario import Scenario, load_scenario
from fluidswarm.fieldsvc import cache
from fluidswarm.fieldsvc.regionmap import RegionMap
from fluidswarm.fieldsvc.regions import REGION_BAND, REGION_FREE, REGION_OBSTACLE, Regions
from fluidswarm.fieldsvc.sampler import Grid, grid_over, interpolate, interpolate_one, locate

# Relative to 1/D, the order of |E| over the domain (V spans 1 over a length ~ D).
# 1e-9 only cancels true zeros (saddle points, cancellation in the electrode's centre):
# the direct solve leaves E/|E| accurate far below usual field strengths.
DIRECTION_THRESHOLD = 1e-9
# A point closer than this (times D) to free space has no direction to it: it uses
# the field's own direction there (the inward normal of a wall).
_ON_BOUNDARY = 1e-12
_BLOCK = 16384


@dataclass(frozen=True)
class FieldInfo:
    """How a field was obtained; sizes and wall-clock seconds of each build stage."""

    key: str
    vertices: int
    triangles: int
    dofs: int
    order: int
    electrode_radius: float  # metres; 0 for an open pattern
    mesh_seconds: float
    solve_seconds: float
    grid_seconds: float
    source: str  # "solved" or "cache"
    cache_path: Path | None = None


class Field:
    def __init__(self, scenario: Scenario, grid: Grid, info: FieldInfo) -> None:
        self.scenario = scenario
        self.grid = grid
        self.info = info
        xmin, ymin, xmax, ymax = Polygon(scenario.domain.outer).bounds
        self.diameter = math.hypot(xmax - xmin, ymax - ymin)
        self.threshold = DIRECTION_THRESHOLD / self.diameter
        self._regions = Regions.from_scenario(scenario)
        self._map: RegionMap | None = None

    @classmethod
    def from_scenario(
        cls,
        scenario: str | Path | Scenario,
        *,
        use_cache: bool = True,
        cache_dir: str | Path | None = None,
    ) -> Field:
        """Load the cached field of this geometry, or solve it and cache it.

        `cache_dir` defaults to $FLUIDSWARM_CACHE, else ~/.cache/fluidswarm/fields.
        """
        scn = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
        if not use_cache:
            return cls.solve(scn)
        key = cache.cache_key(scn)
        path = cache.cache_path(scn, cache_dir)
        arrays = cache.load(path, key)
        if arrays is not None:
            try:
                return cls._from_arrays(scn, arrays, path)
            except (KeyError, ValueError):
                pass  # stale or damaged content: solve again and overwrite it
        field = cls.solve(scn)
        try:
            cache.save(path, key, field._to_arrays())
        except OSError as err:
            warnings.warn(f"field cache not written to {path}: {err}", stacklevel=2)
            return field
        field.info = replace(field.info, cache_path=path)
        return field

    @classmethod
    def solve(cls, scn: Scenario) -> Field:
        """Mesh, solve and resample, without the cache."""
        # The meshing and FEM stack is imported only when a field must be computed, so
        # loading a cached field (robot processes, the field service) stays light.
        from fluidswarm.fieldsvc.mesh import mesh_free_space
        from fluidswarm.fieldsvc.resample import build_grid
        from fluidswarm.fieldsvc.solve import solve_laplace

        t0 = time.perf_counter()
        mesh = mesh_free_space(scn)
        t1 = time.perf_counter()
        solution = solve_laplace(mesh, scn.field.order)
        t2 = time.perf_counter()
        bounds = Polygon(scn.domain.outer).bounds
        grid = build_grid(solution, mesh, bounds, scn.field.grid_spacing)
        t3 = time.perf_counter()
        info = FieldInfo(
            key=cache.cache_key(scn),
            vertices=len(mesh.points),
            triangles=len(mesh.triangles),
            dofs=solution.n_dofs,
            order=solution.order,
            electrode_radius=mesh.electrode.radius if mesh.electrode else 0.0,
            mesh_seconds=t1 - t0,
            solve_seconds=t2 - t1,
            grid_seconds=t3 - t2,
            source="solved",
        )
        return cls(scn, grid, info)

    # -- sampling ------------------------------------------------------------------

    def region(self, xy: np.ndarray) -> np.ndarray:
        """Region codes (n,) int8 of points xy (n, 2)."""
        x, y = _points(xy)
        return self._regions.classify(x, y)

    def potential(self, xy: np.ndarray) -> np.ndarray:
        """V (n,) at points xy (n, 2)."""
        return self.sample(xy)[0]

    def direction(self, xy: np.ndarray) -> np.ndarray:
        """E/|E| (n, 2) at points xy (n, 2); zero in the band and where |E| is tiny."""
        a = _point_array(xy)
        if len(a) == 1:
            return self._sample_one(float(a[0, 0]), float(a[0, 1]))[1]
        if len(a) > _BLOCK:
            return np.concatenate([self.direction(a[b]) for b in _blocks(len(a))])
        return self._direction(a, *self._lookup(a))

    def sample(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(V (n,), E/|E| (n, 2), region (n,) int8) at points xy (n, 2), in one pass."""
        a = _point_array(xy)
        n = len(a)
        if n == 1:
            return self._sample_one(float(a[0, 0]), float(a[0, 1]))
        v, e, code = np.empty(n), np.empty((n, 2)), np.empty(n, dtype=np.int8)
        for b in _blocks(n):
            cb, values = self._lookup(a[b])
            code[b] = cb
            v[b] = self._potential(cb, values)
            e[b] = self._direction(a[b], cb, values)
        return v, e, code

    def _lookup(self, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Region codes (n,) and interpolated (V, Ex, Ey) (n, 3) at points a (n, 2)."""
        cell, t = locate(self.grid, a)
        return self._region_map().classify(self._regions, cell, a), interpolate(self.grid, cell, t)

    def tile_at(self, x: float, y: float) -> fieldtile.Tile:
        """The field tile (common/fieldtile.py) holding the cell of (x, y): the grid's
        nodes, region codes and probes there, for a robot to interpolate itself."""
        frame = self.grid.geometry
        tx, ty = frame.tile_of(*frame.cell_of(x, y))
        i0, j0, ci, cj = frame.tile_cells(tx, ty)
        values = np.ascontiguousarray(self.grid.values[j0 : j0 + cj + 1, i0 : i0 + ci + 1])
        region_map = self._region_map()
        codes = region_map.codes.reshape(frame.ny, frame.nx)[j0 : j0 + cj, i0 : i0 + ci]
        probe = region_map.probe.reshape(frame.ny, frame.nx)[j0 : j0 + cj, i0 : i0 + ci]
        probes = {int(k): region_map.probes[probe.flat[k]] for k in np.flatnonzero(probe >= 0)}
        return fieldtile.Tile(
            frame,
            tx,
            ty,
            i0,
            j0,
            ci,
            cj,
            array("d", values.astype("<f8").tobytes()),
            array("b", np.ascontiguousarray(codes).tobytes()),
            self.threshold,
            probes,
        )

    def local_region(self, xy: np.ndarray) -> np.ndarray:
        """Region codes (n,) int8 of points xy (n, 2) where a tile can tell them (the
        region map and its probes), UNSURE (-1) where only a point query can (the grid's
        outermost ring)."""
        a = _point_array(xy)
        return self._region_map().local(locate(self.grid, a)[0], a)

    def prepare(self) -> None:
        """Build now what the first answer would: the region map (fieldsvc/regionmap.py)."""
        self._region_map()

    def _region_map(self) -> RegionMap:
        """Stored in the cache with the field; built here (~0.2 s for fig3) only for a
        field just solved, on first use."""
        if self._map is None:
            self._map = RegionMap.build(self._regions, self.grid)
        return self._map

    def _sample_one(self, x: float, y: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """`sample` of one point without array overhead (a robot's query): the same
        operations as the batch path in plain floats, so the same bits."""
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ValueError(f"xy row 0 is not finite: ({x}, {y})")
        frame = self.grid.geometry
        ix, iy = frame.cell_of(x, y)
        c = self._region_map().classify_one(self._regions, iy * frame.nx + ix, x, y)
        code = np.array([c], dtype=np.int8)
        v, ex, ey = interpolate_one(self.grid, x, y)
        if c >= REGION_OBSTACLE:
            values = np.array([[v, ex, ey]])
            return np.ones(1), self._direction(np.array([[x, y]]), code, values), code
        v = 0.0 if c == REGION_BAND else v
        magnitude = math.sqrt(ex * ex + ey * ey)
        if c == REGION_FREE and magnitude >= self.threshold:
            e = np.array([[ex / magnitude, ey / magnitude]])
        else:
            e = np.zeros((1, 2))
        return np.array([v]), e, code

    def _potential(self, code: np.ndarray, values: np.ndarray) -> np.ndarray:
        v = values[:, 0].copy()
        v[code == REGION_BAND] = 0.0
        v[code >= REGION_OBSTACLE] = 1.0
        return v

    def _direction(self, xy: np.ndarray, code: np.ndarray, values: np.ndarray) -> np.ndarray:
        e = values[:, 1:]
        magnitude = np.sqrt(e[:, 0] * e[:, 0] + e[:, 1] * e[:, 1])
        use_field = magnitude >= self.threshold
        use_field &= code == REGION_FREE
        out = np.zeros_like(e)
        off = np.flatnonzero(code >= REGION_OBSTACLE)
        if off.size:
            unit, dist = self._regions.toward_free(xy[off, 0], xy[off, 1])
            far = dist > _ON_BOUNDARY * self.diameter  # False for NaN as well
            out[off[far]] = unit[far]
            on = off[~far]
            use_field[on] = magnitude[on] >= self.threshold
        return np.divide(e, magnitude[:, None], out=out, where=use_field[:, None])

    # -- cache ---------------------------------------------------------------------

    def _to_arrays(self) -> dict[str, np.ndarray]:
        info = {k: v for k, v in asdict(self.info).items() if k not in ("source", "cache_path")}
        g = self.grid
        return {
            "values": g.values,
            "origin": np.array([g.x0, g.y0, g.spacing]),
            "info": np.array(json.dumps(info)),
            **self._region_map().to_arrays(),
        }

    @classmethod
    def _from_arrays(cls, scn: Scenario, arrays: dict[str, np.ndarray], path: Path) -> Field:
        x0, y0, spacing = (float(v) for v in arrays["origin"])
        values = arrays["values"]
        want_x0, want_y0, nx, ny = grid_over(
            Polygon(scn.domain.outer).bounds, scn.field.grid_spacing
        )
        if (
            values.shape != (ny, nx, 3)
            or values.dtype != np.float64
            or (x0, y0, spacing) != (want_x0, want_y0, scn.field.grid_spacing)
            or not np.isfinite(values).all()
        ):
            raise ValueError(f"{path}: grid does not match the scenario")
        info = FieldInfo(**json.loads(str(arrays["info"])), source="cache", cache_path=path)
        field = cls(scn, Grid(x0=x0, y0=y0, spacing=spacing, values=values), info)
        field._map = RegionMap.from_arrays(arrays, nx * ny)
        return field


def _blocks(n: int) -> list[slice]:
    """Blocks small enough for the CPU cache: ~3x faster than whole-batch temporaries,
    and every operation is per point, so blocking never changes a result."""
    return [slice(s, s + _BLOCK) for s in range(0, n, _BLOCK)]


def _point_array(xy: np.ndarray) -> np.ndarray:
    """An (n, 2) float64 array of finite points; ValueError naming a bad row."""
    a = np.asarray(xy, dtype=np.float64)
    if a.ndim == 2 and a.shape[1] == 2 and math.isfinite(a.sum()):
        return a  # the common case in one reduction (a sum that overflows is re-checked)
    _points(a)
    return a


def _points(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Columns x, y of an (n, 2) array of finite points; ValueError naming a bad row."""
    a = np.asarray(xy, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 2:
        raise ValueError(f"xy: expected an (n, 2) array of points, got shape {a.shape}")
    bad = np.flatnonzero(~np.isfinite(a).all(axis=1))
    if bad.size:
        i = int(bad[0])
        more = f" (and {bad.size - 1} more rows)" if bad.size > 1 else ""
        raise ValueError(f"xy row {i} is not finite: ({a[i, 0]}, {a[i, 1]}){more}")
    return a[:, 0], a[:, 1]
