"""A raster of the sampler grid's cells that answers `Regions.classify` without GEOS.

Most cells of the grid lie wholly in one region; only the cells that a boundary (of
free space, the band or an obstacle) passes near need the exact predicates. The map
holds, per grid cell, the region code of every point in it, or UNSURE:

- cells within 0.3 cell of a boundary are UNSURE: the boundaries are sampled at a
  quarter cell (shapely.segmentize), and every cell within 0.3 cell of a sample is
  marked, so no boundary point comes closer than ~0.17 cell to a sure cell (far beyond
  any rounding in the cell lookup);
- the other cells fall into 4-connected components (scipy.ndimage.label) that no
  boundary crosses, so each component is in one region: that of its first cell's
  centre, from the exact predicates;
- the grid's outermost ring is UNSURE, because `locate` moves every point beyond the
  grid into it.

A point's code from the map is therefore the code GEOS gives it, bit for bit, in any
batch; the map only makes the common case cheap (one gather instead of three
point-in-polygon tests).

Every UNSURE cell but those of the outermost ring also gets a probe
(common/regionprobe.py): a reference point and the boundary edges meeting the cell,
from which a point's region is decided exactly in plain floats. The service, the
in-process engine and a robot holding the cell's tile all decide an unsure point with
it, so they agree by construction; GEOS decides only the outermost ring.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import shapely
from scipy import ndimage

from fluidswarm.common import fieldtile, regionprobe, wire
from fluidswarm.fieldsvc.regions import Regions
from fluidswarm.fieldsvc.sampler import Grid

UNSURE = fieldtile.UNSURE
_SAMPLE = 0.25  # boundary sample spacing, in cells
_REACH = 0.3  # cells marked around each sample, in cells
_CANDIDATES = ((0.5, 0.5), (0.25, 0.25), (0.75, 0.25), (0.25, 0.75), (0.75, 0.75))
"""Where in its cell a probe's reference point may be (cell units): the one farthest
from every edge meeting the cell."""


@dataclass(frozen=True)
class RegionMap:
    """codes (ny * nx,) int8: the region of every point of cell (i, j) at index j nx + i,
    UNSURE where the exact predicates must decide; probe (ny * nx,) int32: the index in
    `probes` of an UNSURE cell's probe, -1 for the other cells and the outermost ring."""

    codes: np.ndarray
    probe: np.ndarray
    probes: ProbeTable

    @classmethod
    def build(cls, regions: Regions, grid: Grid) -> RegionMap:
        ny, nx = grid.shape
        s = grid.spacing
        near = np.zeros((ny, nx), bool)
        near[[0, -2, -1], :] = True
        near[:, [0, -2, -1]] = True
        lines = [shapely.boundary(g) for g in (regions.free, regions.band, regions.obstacles)]
        lines = [g for g in lines if not g.is_empty]
        if lines:
            dense = shapely.segmentize(shapely.GeometryCollection(lines), _SAMPLE * s)
            q = shapely.get_coordinates(dense)
            for dx in (-_REACH, _REACH):
                for dy in (-_REACH, _REACH):
                    i = np.floor((q[:, 0] + dx * s - grid.x0) / s).astype(np.intp)
                    j = np.floor((q[:, 1] + dy * s - grid.y0) / s).astype(np.intp)
                    near[np.clip(j, 0, ny - 1), np.clip(i, 0, nx - 1)] = True
        labels, count = ndimage.label(~near)
        codes = np.full(ny * nx, UNSURE, np.int8)
        if count:
            flat = labels.ravel()
            first = np.unique(flat, return_index=True)[1][1:]  # label 0 is `near`
            i, j = first % nx, first // nx
            per_label = regions.classify(grid.x0 + (i + 0.5) * s, grid.y0 + (j + 0.5) * s)
            codes[flat > 0] = per_label[flat[flat > 0] - 1]
        probe, probes = _probes(regions, grid, codes)
        return cls(codes, probe, ProbeTable.of(probes))

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The map as plain arrays for the field cache (fieldsvc/cache.py): building it
        costs ~0.2 s of GEOS and Python per field, which a run with mover versions would
        otherwise pay for each version while it runs (fieldsvc/fieldset.py)."""
        t = self.probes
        return {
            "map_codes": self.codes,
            "map_probe": self.probe,
            "probe_ref": t.ref,
            "probe_inside": t.inside,
            "probe_counts": t.counts,
            "probe_edges": t.edges,
        }

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], cells: int) -> RegionMap:
        """The map `to_arrays` stored, for a grid of `cells` cells; KeyError if it is
        missing, ValueError if it does not fit (the field is then solved again)."""
        codes, probe = arrays["map_codes"], arrays["map_probe"]
        ref, inside = arrays["probe_ref"], arrays["probe_inside"]
        counts, edges = arrays["probe_counts"], arrays["probe_edges"]
        m = len(ref)
        if (
            codes.shape != (cells,)
            or codes.dtype != np.int8
            or probe.shape != (cells,)
            or probe.dtype != np.int32
            or ref.shape != (m, 2)
            or inside.shape != (m,)
            or counts.shape != (m, 3)
            or edges.ndim != 2
            or edges.shape[1] != 4
            or (counts < 0).any()
            or int(counts.sum()) != len(edges)
            or not -1 <= int(probe.min()) <= int(probe.max()) < m
            or not (np.isfinite(ref).all() and np.isfinite(edges).all())
        ):
            raise ValueError("the stored region map does not fit the grid")
        return cls(codes, probe, ProbeTable(ref, inside, counts, edges))

    def local(self, cell: np.ndarray, xy: np.ndarray) -> np.ndarray:
        """Region codes (n,) int8 of points xy (n, 2) in grid cells `cell`
        (sampler.locate) from the map and the probes: UNSURE only in the outermost ring
        (what a tile can answer itself)."""
        code = self.codes.take(cell)
        unsure = np.flatnonzero(code < 0)
        if unsure.size:
            p = self.probe.take(cell[unsure])
            probed = unsure[p >= 0]
            if probed.size:
                code[probed] = self.probes.regions(p[p >= 0], xy[probed, 0], xy[probed, 1])
        return code

    def classify(self, regions: Regions, cell: np.ndarray, xy: np.ndarray) -> np.ndarray:
        """Region codes (n,) int8 of points xy (n, 2) in grid cells `cell`: `local`, and
        GEOS in the outermost ring."""
        code = self.local(cell, xy)
        unsure = np.flatnonzero(code < 0)
        if unsure.size:
            code[unsure] = regions.classify(xy[unsure, 0], xy[unsure, 1])
        return code

    def classify_one(self, regions: Regions, cell: int, x: float, y: float) -> int:
        """`classify` of one point (x, y) in grid cell `cell`, in plain floats."""
        code = int(self.codes[cell])
        if code >= 0:
            return code
        p = int(self.probe[cell])
        return self.probes[p].region(x, y) if p >= 0 else regions.classify_one(x, y)


class ProbeTable(Sequence[regionprobe.Probe]):
    """A map's probes as arrays: reference points ref (m, 2), inside bits (m,) int8,
    edges per geometry counts (m, 3) and the edges (E, 4), probe by probe, geometry by
    geometry. Indexing gives a `Probe` (made when first asked for: a run touches a few
    hundred of fig3's ~9,500, and a field tile carries them); `regions` answers a batch
    of points at once, with the same exact predicates."""

    def __init__(
        self, ref: np.ndarray, inside: np.ndarray, counts: np.ndarray, edges: np.ndarray
    ) -> None:
        self.ref, self.inside, self.counts, self.edges = ref, inside, counts, edges
        self._start = np.concatenate([[0], np.cumsum(counts.sum(axis=1))]).astype(np.intp)
        self._geometry = np.repeat(np.tile(np.arange(3, dtype=np.intp), len(ref)), counts.ravel())
        self._made: dict[int, regionprobe.Probe] = {}

    @classmethod
    def of(cls, probes: list[regionprobe.Probe]) -> ProbeTable:
        counts = np.array([[len(e) for e in p.edges] for p in probes], np.int32).reshape(-1, 3)
        edges = [edge for p in probes for g in p.edges for edge in g]
        return cls(
            np.array([(p.rx, p.ry) for p in probes], np.float64).reshape(-1, 2),
            np.array([p.inside for p in probes], np.int8),
            counts,
            np.array(edges, np.float64).reshape(-1, 4),
        )

    def __len__(self) -> int:
        return len(self.ref)

    def __getitem__(self, k):  # type: ignore[override]  # an index or a slice, as a list's
        if isinstance(k, slice):
            return [self[i] for i in range(*k.indices(len(self.ref)))]
        made = self._made.get(k)
        if made is None:
            if not 0 <= k < len(self.ref):
                raise IndexError(f"probe {k}: the map has {len(self.ref)}")
            at = int(self._start[k])
            groups = []
            for n in self.counts[k].tolist():
                groups.append(tuple(tuple(e) for e in self.edges[at : at + n].tolist()))
                at += n
            rx, ry = self.ref[k].tolist()
            made = regionprobe.Probe(rx, ry, int(self.inside[k]), (groups[0], groups[1], groups[2]))
            self._made[k] = made
        return made

    def regions(self, p: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Region codes (n,) int8 of the points (x, y), each (n,), by their cells'
        probes p (n,): `Probe.region` of each, in numpy over every (point, edge) pair.
        Each orientation sign passes the same floating-point filter and, where it cannot
        decide, the same exact arithmetic (common/regionprobe.py): exact signs, so the
        same codes as the plain-float test of a robot's tile, bit for bit. A converged
        swarm has nearly every robot in such a cell, every tick: one Python call per
        robot was ~40% of an in-process run."""
        n = len(p)
        first, last = self._start[p], self._start[p + 1]
        per = last - first
        point = np.repeat(np.arange(n), per)
        edge = np.arange(int(per.sum())) - np.repeat(np.cumsum(per) - per, per) + first[point]
        ax, ay, bx, by = self.edges[edge].T
        px, py = x[point], y[point]
        rx, ry = self.ref[p, 0][point], self.ref[p, 1][point]
        on_line = _orient(ax, ay, bx, by, px, py)
        on_edge = (
            (on_line == 0)
            & (np.minimum(ax, bx) <= px)
            & (px <= np.maximum(ax, bx))
            & (np.minimum(ay, by) <= py)
            & (py <= np.maximum(ay, by))
        )
        sides = (_orient(px, py, rx, ry, ax, ay) >= 0) != (_orient(px, py, rx, ry, bx, by) >= 0)
        cross = sides & (on_line * _orient(ax, ay, bx, by, rx, ry) < 0)
        slot = point * 3 + self._geometry[edge]
        on = np.bincount(slot, weights=on_edge, minlength=3 * n).reshape(n, 3) > 0
        odd = np.bincount(slot, weights=cross, minlength=3 * n).reshape(n, 3).astype(np.int64) % 2
        bits = self.inside[p].astype(np.int64)[:, None] >> np.arange(3)
        member = (bits & 1) != odd  # the crossing parity; on an edge, closed sets hold it
        band = on[:, regionprobe.BAND] | member[:, regionprobe.BAND]
        free = ~on[:, regionprobe.FREE] & member[:, regionprobe.FREE]
        hit = on[:, regionprobe.OBSTACLES] | member[:, regionprobe.OBSTACLES]
        code = np.full(n, wire.REGION_OUTSIDE, np.int8)
        code[hit] = wire.REGION_OBSTACLE
        code[free] = wire.REGION_FREE
        code[band] = wire.REGION_BAND
        return code


def _orient(
    ax: np.ndarray, ay: np.ndarray, bx: np.ndarray, by: np.ndarray, cx: np.ndarray, cy: np.ndarray
) -> np.ndarray:
    """regionprobe.orient of each element: the same filter on the same float64 products
    (elementwise numpy rounds as Python floats do), the exact test where it fails."""
    left = (bx - ax) * (cy - ay)
    right = (by - ay) * (cx - ax)
    det = left - right
    bound = regionprobe.ERRBOUND * (np.abs(left) + np.abs(right))
    sign = np.zeros(len(det), np.int64)
    sure = bound > regionprobe.TINY
    sign[sure & (det > bound)] = 1
    sign[sure & (-det > bound)] = -1
    for i in np.flatnonzero(sign == 0).tolist():
        sign[i] = regionprobe.orient(
            float(ax[i]), float(ay[i]), float(bx[i]), float(by[i]), float(cx[i]), float(cy[i])
        )
    return sign


def _edges(g: shapely.Geometry) -> np.ndarray:
    """(m, 4) float64: every edge (ax, ay, bx, by) of every ring of polygon(s) g."""
    rings = shapely.get_rings(shapely.get_parts(g)) if not g.is_empty else []
    out = [np.empty((0, 4))]
    for ring in rings:
        c = shapely.get_coordinates(ring)
        out.append(np.column_stack([c[:-1], c[1:]]))
    return np.concatenate(out)


def _probes(
    regions: Regions, grid: Grid, codes: np.ndarray
) -> tuple[np.ndarray, list[regionprobe.Probe]]:
    """A probe for every UNSURE cell off the outermost ring (there a point may lie
    beyond the grid, outside its cell). None at all if a geometry is not valid: the
    crossing parity is the geometry's membership only for valid polygons."""
    ny, nx = grid.shape
    probe = np.full(ny * nx, -1, np.int32)
    geometries = (regions.free, regions.band, regions.obstacles)
    if not all(g.is_empty or shapely.is_valid(g) for g in geometries):
        return probe, []
    j, i = np.divmod(np.flatnonzero(codes == UNSURE), nx)
    keep = (i > 0) & (i < nx - 2) & (j > 0) & (j < ny - 2)
    i, j = i[keep], j[keep]
    if not i.size:
        return probe, []
    edges = [_edges(g) for g in geometries]
    kind = np.concatenate([np.full(len(e), k, np.int8) for k, e in enumerate(edges)])
    table = np.concatenate(edges)
    s = grid.spacing
    m = regionprobe.PROBE_MARGIN * s
    lo_x, lo_y = grid.x0 + i * s, grid.y0 + j * s
    boxes = shapely.box(lo_x - m, lo_y - m, lo_x + s + m, lo_y + s + m)
    lines = shapely.linestrings(table.reshape(-1, 2, 2))
    cell_of, edge_of = shapely.STRtree(lines).query(boxes, predicate="intersects")
    order = np.lexsort((edge_of, cell_of))
    cell_of, edge_of = cell_of[order], edge_of[order]
    # The reference point: of the candidates, the one farthest from the cell's edges.
    best = np.full((len(i), 2), np.nan)
    clearance = np.full(len(i), -1.0)
    for cx, cy in _CANDIDATES:
        px, py = lo_x + cx * s, lo_y + cy * s
        gap = np.full(len(i), np.inf)
        if len(cell_of):
            d = shapely.distance(shapely.points(px[cell_of], py[cell_of]), lines[edge_of])
            np.minimum.at(gap, cell_of, d)
        better = gap > clearance
        clearance[better] = gap[better]
        best[better] = np.column_stack([px, py])[better]
    inside = shapely.contains_xy(regions.free, best[:, 0], best[:, 1]).astype(np.int8)
    in_band = shapely.intersects_xy(regions.band, best[:, 0], best[:, 1])
    inside |= in_band.astype(np.int8) << regionprobe.BAND
    if not regions.obstacles.is_empty:
        hit = shapely.intersects_xy(regions.obstacles, best[:, 0], best[:, 1])
        inside |= hit.astype(np.int8) << regionprobe.OBSTACLES
    starts = np.searchsorted(cell_of, np.arange(len(i) + 1))
    rows = [tuple(map(float, e)) for e in table.tolist()]
    probes = []
    for k in range(len(i)):
        if not clearance[k] > 0.0:
            continue  # every candidate on an edge: this cell keeps its point queries
        mine = edge_of[starts[k] : starts[k + 1]]
        per = tuple(tuple(rows[e] for e in mine if kind[e] == g) for g in range(3))
        probe[j[k] * nx + i[k]] = len(probes)
        probes.append(regionprobe.Probe(float(best[k, 0]), float(best[k, 1]), int(inside[k]), per))
    return probe, probes
