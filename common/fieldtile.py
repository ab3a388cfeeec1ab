"""Field tiles: a block of the field service's sampler grid that a robot interpolates
itself, with the bits of a point query (docs/protocol.md, "Field tiles").

The field service samples E/|E| by bilinear interpolation of (V, Ex, Ey) on a regular
grid (fieldsvc/sampler.py) and classifies points with an exact region map of the grid's
cells (fieldsvc/regionmap.py: free, band, obstacle, outside, or UNSURE near a boundary).
A tile is the grid nodes and cell codes of TILE_CELLS x TILE_CELLS cells (plus
TILE_MARGIN cells around them), aligned on the grid. A robot asks for the tile at its
sensed position, keeps it while its position's cell lies in it, and asks for the next
one only when it leaves: a handful of queries per run instead of one per control step.

In a tile's free and band cells, `Tile.direction` is the field service's own
computation (`interpolate_one` below is the one implementation of the one-point
interpolation, used by the service too), so a tile answer and a point answer are the
same bits (tests/test_field_tiles.py). In a cell the region map is not sure of, the
tile's probe of the cell (common/regionprobe.py) decides the region exactly, as the
service does. Points in obstacles or outside (whose direction needs the exact geometry
to the nearest free point), and in the grid's outermost ring, still take a point
query. Which robot holds which tile is a pure function of its positions, so the
in-process engine models it (orchestrator/sim/field_cache_model.py) and field outages stay
bit-identical between the engines.

Units: metres, world frame. Plain Python floats, no numpy: what a robot process runs.
"""

from __future__ import annotations

import math
import sys
from array import array
from typing import Any, NamedTuple

from fluidswarm.common import regionprobe, wire

TILE_CELLS = 32
"""Cells per tile edge (grid spacing h/20: 1.6 h, ~160 control steps at full speed)."""
TILE_MARGIN = 4
"""Cells of the neighbouring tiles a tile also holds: a robot that just left a tile is
still covered for a while, so one wandering along a tile edge does not ask again and
again."""
UNSURE = -1
"""Region map code of a cell a boundary passes near: the exact predicates decide."""
CODES = frozenset({UNSURE, wire.REGION_FREE, wire.REGION_BAND, wire.REGION_OBSTACLE, 3})
MAX_TILE_BYTES = 1 << 20


class GridFrame(NamedTuple):
    """The sampler grid: node (i, j) at (x0 + i spacing, y0 + j spacing), nx x ny nodes."""

    x0: float
    y0: float
    spacing: float
    nx: int
    ny: int

    def position(self, x: float, y: float) -> tuple[float, float, int, int]:
        """(fx, fy, ix, iy): the point in grid units, clipped to the grid, and its cell
        (lower-left node), the last cell for points on or beyond the far edges. The same
        operations as fieldsvc.sampler.locate, in plain floats."""
        s = self.spacing
        fx = (min(max(x, self.x0), self.x0 + (self.nx - 1) * s) - self.x0) / s
        fy = (min(max(y, self.y0), self.y0 + (self.ny - 1) * s) - self.y0) / s
        return fx, fy, min(math.floor(fx), self.nx - 2), min(math.floor(fy), self.ny - 2)

    def cell_of(self, x: float, y: float) -> tuple[int, int]:
        return self.position(x, y)[2:]

    def tile_of(self, ix: int, iy: int) -> tuple[int, int]:
        """The tile whose own cells hold cell (ix, iy)."""
        return ix // TILE_CELLS, iy // TILE_CELLS

    def tile_cells(self, tx: int, ty: int) -> tuple[int, int, int, int]:
        """(i0, j0, ci, cj): first cell and cell counts of tile (tx, ty) with its margin,
        clipped to the grid's cells."""
        i0 = max(tx * TILE_CELLS - TILE_MARGIN, 0)
        j0 = max(ty * TILE_CELLS - TILE_MARGIN, 0)
        i1 = min((tx + 1) * TILE_CELLS + TILE_MARGIN, self.nx - 1)
        j1 = min((ty + 1) * TILE_CELLS + TILE_MARGIN, self.ny - 1)
        return i0, j0, i1 - i0, j1 - j0


def interpolate_one(frame: GridFrame, node: Any, x: float, y: float) -> tuple[float, float, float]:
    """Bilinear (V, Ex, Ey) at (x, y) in plain Python floats; node(i, j) gives the
    (V, Ex, Ey) of grid node (i, j). The same IEEE double operations in the same order
    as fieldsvc.sampler.interpolate: (c00 (1 - tx) + c10 tx) (1 - ty) + (c01 (1 - tx) +
    c11 tx) ty."""
    fx, fy, ix, iy = frame.position(x, y)
    tx, ty = fx - float(ix), fy - float(iy)
    c00, c10 = node(ix, iy), node(ix + 1, iy)
    c01, c11 = node(ix, iy + 1), node(ix + 1, iy + 1)
    out = []
    for k in range(3):
        lower = c00[k] * (1.0 - tx) + c10[k] * tx
        upper = c01[k] * (1.0 - tx) + c11[k] * tx
        out.append(lower * (1.0 - ty) + upper * ty)
    return out[0], out[1], out[2]


def unit_direction(code: int, ex: float, ey: float, threshold: float) -> tuple[float, float]:
    """E/|E| of a free point (code REGION_FREE), zero in the band or where |E| is below
    the field's threshold: fieldsvc.electrostatic.Field's rule, for one point."""
    if code != wire.REGION_FREE:
        return 0.0, 0.0
    magnitude = math.sqrt(ex * ex + ey * ey)
    if magnitude >= threshold:
        return ex / magnitude, ey / magnitude
    return 0.0, 0.0


class Tile(NamedTuple):
    """Tile (tx, ty) of `frame`: cells i0 <= i < i0 + ci, j0 <= j < j0 + cj with their
    region codes (cj * ci, row-major), and the (V, Ex, Ey) of their nodes ((cj + 1) *
    (ci + 1) * 3, row-major); threshold: the |E| below which the field has no direction;
    probes: the exact region test of UNSURE cells, by index in `codes`."""

    frame: GridFrame
    tx: int
    ty: int
    i0: int
    j0: int
    ci: int
    cj: int
    values: array
    codes: array
    threshold: float
    probes: dict[int, regionprobe.Probe]

    def covers(self, ix: int, iy: int) -> bool:
        return self.i0 <= ix < self.i0 + self.ci and self.j0 <= iy < self.j0 + self.cj

    def _node(self, i: int, j: int) -> tuple[float, float, float]:
        at = ((j - self.j0) * (self.ci + 1) + (i - self.i0)) * 3
        v = self.values
        return v[at], v[at + 1], v[at + 2]

    def direction(self, x: float, y: float) -> tuple[float, float] | None:
        """E/|E| at (x, y), the field service's answer to the bit; None where this tile
        cannot say (not covered, an unsure cell without a probe, an obstacle or
        outside): then a point query decides.

        `interpolate_one`'s operations for Ex and Ey, written out (a robot asks once per
        control step; V is not needed for the direction)."""
        fx, fy, ix, iy = self.frame.position(x, y)
        i, j = ix - self.i0, iy - self.j0
        ci = self.ci
        if not (0 <= i < ci and 0 <= j < self.cj):
            return None
        code = self.codes[j * ci + i]
        if code == UNSURE:
            probe = self.probes.get(j * ci + i)
            if probe is None:
                return None
            code = probe.region(x, y)
        if code == wire.REGION_BAND:
            return 0.0, 0.0
        if code != wire.REGION_FREE:
            return None
        tx, ty = fx - float(ix), fy - float(iy)
        sx, sy = 1.0 - tx, 1.0 - ty
        v = self.values
        a = (j * (ci + 1) + i) * 3  # node (ix, iy); +3: (ix + 1, iy); +row: (ix, iy + 1)
        b = a + (ci + 1) * 3
        ex = (v[a + 1] * sx + v[a + 4] * tx) * sy + (v[b + 1] * sx + v[b + 4] * tx) * ty
        ey = (v[a + 2] * sx + v[a + 5] * tx) * sy + (v[b + 2] * sx + v[b + 5] * tx) * ty
        return unit_direction(code, ex, ey, self.threshold)


# ---------------------------------------------------------------- wire (msgpack maps)


def encode_tile_request(x: float, y: float, version: int = 0) -> bytes:
    """{"tile_at": [x, y]}: the tile holding the cell of (x, y), of field `version`."""
    return wire.encode(wire.with_version({"tile_at": [float(x), float(y)]}, version))


def decode_tile_request(m: dict[str, Any]) -> tuple[float, float]:
    """The point of a tile request map (wire.decode_map already checked it is a map)."""
    wire.require_keys(m, {"tile_at"})
    at = m["tile_at"]
    if type(at) is not list or len(at) != 2:
        raise wire.MalformedMessage("tile_at must be an array of 2 numbers")
    return wire.finite_float(at[0], "tile_at[0]"), wire.finite_float(at[1], "tile_at[1]")


def encode_tile(tile: Tile) -> bytes:
    f = tile.frame
    return wire.encode(
        {
            "frame": [f.x0, f.y0, f.spacing, f.nx, f.ny],
            "tile": [tile.tx, tile.ty],
            "cells": [tile.i0, tile.j0, tile.ci, tile.cj],
            "values": _little_endian(tile.values),
            "codes": tile.codes.tobytes(),
            "threshold": tile.threshold,
            "probes": _encode_probes(tile.probes),
        }
    )


def decode_tile(payload: bytes | None, x: float, y: float) -> Tile:
    """A tile reply for the request at (x, y): MalformedMessage if it is not one, or not
    the tile that holds (x, y) (the wrong place), or inconsistent in any way."""
    m = wire.decode_map(payload, MAX_TILE_BYTES)
    wire.require_keys(m, {"frame", "tile", "cells", "values", "codes", "threshold", "probes"})
    fr = m["frame"]
    if type(fr) is not list or len(fr) != 5:
        raise wire.MalformedMessage("frame must be [x0, y0, spacing, nx, ny]")
    frame = GridFrame(
        wire.finite_float(fr[0], "frame x0"),
        wire.finite_float(fr[1], "frame y0"),
        wire.at_least(fr[2], "frame spacing", 0.0, strict=True),
        wire.integer(fr[3], "frame nx", 2),
        wire.integer(fr[4], "frame ny", 2),
    )
    tile = _ints(m["tile"], "tile", 2)
    cells = _ints(m["cells"], "cells", 4)
    want = frame.tile_of(*frame.cell_of(x, y))
    if tuple(tile) != want:
        raise wire.MalformedMessage(f"tile {tile} is not the tile {list(want)} of ({x}, {y})")
    if tuple(cells) != frame.tile_cells(*want):
        raise wire.MalformedMessage(f"cells {cells} are not tile {list(want)}'s")
    i0, j0, ci, cj = cells
    values, codes = m["values"], m["codes"]
    if type(values) is not bytes or len(values) != (ci + 1) * (cj + 1) * 3 * 8:
        raise wire.MalformedMessage(f"values must be {(ci + 1) * (cj + 1) * 3} float64")
    if type(codes) is not bytes or len(codes) != ci * cj:
        raise wire.MalformedMessage(f"codes must be {ci * cj} int8")
    v = _native("d", values)
    if not all(map(math.isfinite, v)):
        raise wire.MalformedMessage("values must be finite")
    c = array("b", codes)
    if set(c) - CODES:
        raise wire.MalformedMessage(f"codes must be in {sorted(CODES)}")
    threshold = wire.at_least(m["threshold"], "threshold", 0.0)
    probes = _decode_probes(m["probes"], c)
    return Tile(frame, want[0], want[1], i0, j0, ci, cj, v, c, threshold, probes)


_PROBE_KEYS = {"cells", "refs", "inside", "counts", "edges", "table"}


def _encode_probes(probes: dict[int, regionprobe.Probe]) -> dict[str, bytes]:
    """{"cells": int32 (n), "refs": float64 (2n), "inside": int8 (n), "counts": uint8
    (3n, edges per geometry), "edges": int32 (indices into "table"), "table": float64
    (4 per edge: ax, ay, bx, by)}, little-endian, cells ascending; an edge that meets
    several cells is in the table once."""
    cells, refs, inside, counts, edges = array("i"), array("d"), bytearray(), bytearray(), []
    table: dict[regionprobe.Edge, int] = {}
    for cell in sorted(probes):
        p = probes[cell]
        cells.append(cell)
        refs.extend((p.rx, p.ry))
        inside.append(p.inside)
        for per in p.edges:
            counts.append(len(per))
            edges += [table.setdefault(e, len(table)) for e in per]
    flat = array("d", [v for e in table for v in e])
    return {
        "cells": _little_endian(cells),
        "refs": _little_endian(refs),
        "inside": bytes(inside),
        "counts": bytes(counts),
        "edges": _little_endian(array("i", edges)),
        "table": _little_endian(flat),
    }


def _decode_probes(m: Any, codes: array) -> dict[int, regionprobe.Probe]:
    """The probes of a tile reply, strictly checked against the tile's codes."""
    if type(m) is not dict:
        raise wire.MalformedMessage("probes must be a map")
    wire.require_keys(m, _PROBE_KEYS)
    if any(type(m[k]) is not bytes for k in _PROBE_KEYS):
        raise wire.MalformedMessage("probes: every entry must be bin")
    cells, refs, table = _native("i", m["cells"]), _native("d", m["refs"]), _native("d", m["table"])
    inside, counts, edges = m["inside"], m["counts"], _native("i", m["edges"])
    n = len(cells)
    if len(refs) != 2 * n or len(inside) != n or len(counts) != 3 * n:
        raise wire.MalformedMessage(
            f"probes: {n} cells need {2 * n} refs, {n} inside, {3 * n} counts"
        )
    if len(table) % 4 or len(edges) != sum(counts):
        raise wire.MalformedMessage("probes: edges must match counts, table 4 numbers per edge")
    pairs = zip([-1, *cells], cells, strict=False)  # each cell and the one before
    if any(b <= a or b >= len(codes) or codes[b] != UNSURE for a, b in pairs):
        raise wire.MalformedMessage("probes: cells must ascend, each an UNSURE cell of the tile")
    if not all(map(math.isfinite, refs)) or not all(map(math.isfinite, table)):
        raise wire.MalformedMessage("probes: refs and table must be finite")
    if any(v > 7 for v in inside) or any(not 0 <= e < len(table) // 4 for e in edges):
        raise wire.MalformedMessage("probes: inside must be 0-7, edges index the table")
    rows = [tuple(table[k : k + 4]) for k in range(0, len(table), 4)]
    out, at = {}, 0
    for k, cell in enumerate(cells):
        per = []
        for g in range(3):
            count = counts[3 * k + g]
            per.append(tuple(rows[e] for e in edges[at : at + count]))
            at += count
        out[cell] = regionprobe.Probe(refs[2 * k], refs[2 * k + 1], inside[k], tuple(per))
    return out


def _native(typecode: str, data: bytes) -> array:
    """Little-endian bytes as an array of `typecode`; MalformedMessage if they do not
    split into whole items."""
    a = array(typecode)
    if len(data) % a.itemsize:
        raise wire.MalformedMessage(f"{len(data)} bytes are not whole {a.itemsize}-byte items")
    a.frombytes(data)
    if sys.byteorder != "little":
        a.byteswap()
    return a


def _ints(value: Any, name: str, n: int) -> list[int]:
    if type(value) is not list or len(value) != n or {type(v) for v in value} - {int}:
        raise wire.MalformedMessage(f"{name} must be an array of {n} integers")
    return value


def _little_endian(values: array) -> bytes:
    if sys.byteorder == "little":
        return values.tobytes()
    swapped = array(values.typecode, values)
    swapped.byteswap()
    return swapped.tobytes()
