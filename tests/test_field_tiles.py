"""Field tiles (common/fieldtile.py): a robot's own interpolation of a tile of the
field service's grid gives the service's point answers bit for bit; a tile says None
where only the exact geometry can answer; malformed tiles and tiles of the wrong place
are refused."""

from __future__ import annotations

import numpy as np
import pytest

from fluidswarm.common import fieldtile, wire
from fluidswarm.fieldsvc.service import FieldService


@pytest.fixture(scope="module", params=["fig3_circle_obstacle", "fig4_star"])
def field(request: pytest.FixtureRequest, shipped_field):
    return shipped_field(request.param)


def points_over(field, n: int, seed: int) -> np.ndarray:
    """Random points over the grid and a little beyond it, plus points on cell corners."""
    f = field.grid.geometry
    rng = np.random.default_rng(seed)
    lo = np.array([f.x0, f.y0]) - 1.0
    hi = np.array([f.x0 + (f.nx - 1) * f.spacing, f.y0 + (f.ny - 1) * f.spacing]) + 1.0
    pts = rng.uniform(lo, hi, size=(n, 2))
    corners = np.array([f.x0, f.y0]) + f.spacing * rng.integers(0, [f.nx, f.ny], size=(200, 2))
    return np.concatenate([pts, corners])


def test_a_tile_answers_with_the_bits_of_a_point_query(field) -> None:
    pts = points_over(field, 4000, seed=1)
    batch = field.direction(pts)
    tiles: dict[tuple[int, int], fieldtile.Tile] = {}
    answered = unsure = 0
    for (x, y), want in zip(pts.tolist(), batch, strict=True):
        frame = field.grid.geometry
        key = frame.tile_of(*frame.cell_of(x, y))
        tile = tiles.get(key) or tiles.setdefault(key, field.tile_at(x, y))
        got = tile.direction(x, y)
        if got is None:
            unsure += 1
            continue
        answered += 1
        assert np.array(got).tobytes() == want.tobytes(), (x, y)
        assert np.array(got).tobytes() == field.direction(np.array([[x, y]]))[0].tobytes()
    assert answered > 0.8 * len(pts) and unsure > 0  # obstacles, outside, near boundaries


def test_a_tile_serves_its_margin_and_says_none_beyond(field) -> None:
    frame = field.grid.geometry
    x, y = 0.5 * (frame.x0 + frame.x0 + (frame.nx - 1) * frame.spacing), frame.y0 + 10.0
    tile = field.tile_at(x, y)
    ix, iy = frame.cell_of(x, y)
    assert tile.covers(ix, iy)
    i0, j0, ci, cj = frame.tile_cells(tile.tx, tile.ty)
    assert (tile.i0, tile.j0, tile.ci, tile.cj) == (i0, j0, ci, cj)
    inside = tile.tx * fieldtile.TILE_CELLS - 1  # a cell of the tile to the left: margin
    assert tile.covers(inside, iy) == (inside >= i0)
    beyond = (tile.tx + 1) * fieldtile.TILE_CELLS + fieldtile.TILE_MARGIN
    bx = frame.x0 + (beyond + 0.5) * frame.spacing
    assert not tile.covers(beyond, iy) and tile.direction(bx, y) is None


def test_the_service_sends_tiles_that_decode_to_the_same(field) -> None:
    service = FieldService(field, "fluidswarm/x/field")
    x, y = 30.0, 20.0
    ok, body = service.answer(fieldtile.encode_tile_request(x, y))
    assert ok and service.tiles == 1
    got = fieldtile.decode_tile(body, x, y)
    want = field.tile_at(x, y)
    assert got == want
    # The right tile for this place, and no other: a reply for (x, y) is refused for a
    # point of another tile.
    far = x + 2 * fieldtile.TILE_CELLS * field.grid.spacing
    with pytest.raises(wire.MalformedMessage, match="not the tile"):
        fieldtile.decode_tile(body, far, y)


@pytest.mark.parametrize(
    "change, message",
    [
        ({"values": b"\x00" * 8}, "values must be"),
        ({"codes": b"\x07" * 4}, "codes must be"),
        ({"cells": [0, 0, 1, 1]}, "are not tile"),
        ({"frame": [0.0, 0.0, 0.0, 10, 10]}, "spacing"),
        ({"threshold": float("nan")}, "threshold"),
        ({"extra": 1}, "unknown key"),
    ],
)
def test_malformed_tiles_are_refused(field, change: dict, message: str) -> None:
    x, y = 30.0, 20.0
    good = wire.decode_map(fieldtile.encode_tile(field.tile_at(x, y)), 1 << 22)
    if "codes" in change:
        ci, cj = good["cells"][2:]
        change = {"codes": bytes([7]) + good["codes"][1:]}
        assert len(change["codes"]) == ci * cj
    with pytest.raises(wire.MalformedMessage, match=message):
        fieldtile.decode_tile(wire.encode(good | change), x, y)


def test_a_non_finite_value_is_refused(field) -> None:
    x, y = 30.0, 20.0
    good = wire.decode_map(fieldtile.encode_tile(field.tile_at(x, y)), 1 << 22)
    values = bytearray(good["values"])
    values[8:16] = np.float64(np.inf).tobytes()
    with pytest.raises(wire.MalformedMessage, match="finite"):
        fieldtile.decode_tile(wire.encode(good | {"values": bytes(values)}), x, y)


def boundary_points(field, n: int) -> np.ndarray:
    """Points on and a hair off the band's and the obstacles' edges inside the grid:
    where a converged swarm stands, in cells the region map is not sure of."""
    region_map = field._region_map()
    rng = np.random.default_rng(5)
    out = []
    for probe in region_map.probes[:: max(1, len(region_map.probes) // n)]:
        for ax, ay, bx, by in probe.edges[1] + probe.edges[2]:
            t = rng.uniform()
            x, y = ax + t * (bx - ax), ay + t * (by - ay)
            out += [(ax, ay), (x, y), (x + 1e-9, y - 1e-9), (x - 1e-12, y)]
    return np.array(out)


def test_a_tile_decides_unsure_cells_with_the_service_bits(field) -> None:
    pts = boundary_points(field, 400)
    assert len(pts) > 200
    batch = field.direction(pts)
    frame = field.grid.geometry
    answered = 0
    for (x, y), want in zip(pts.tolist(), batch, strict=True):
        ix, iy = frame.cell_of(x, y)
        assert field._region_map().codes[iy * frame.nx + ix] == fieldtile.UNSURE
        got = field.tile_at(x, y).direction(x, y)
        single = field.direction(np.array([[x, y]]))[0]
        assert single.tobytes() == want.tobytes()
        if got is None:  # an obstacle: its direction needs the exact geometry
            assert field.region(np.array([[x, y]]))[0] == wire.REGION_OBSTACLE
            continue
        answered += 1
        assert np.array(got).tobytes() == want.tobytes(), (x, y)
    assert answered > 0.5 * len(pts)


def test_during_an_outage_a_tile_still_answers_on_the_band_edge(field) -> None:
    from fluidswarm.orchestrator.sim.field_cache_model import FieldCacheModel

    pts = boundary_points(field, 50)
    pts = pts[field.region(pts) != wire.REGION_OBSTACLE]
    model = FieldCacheModel(field, len(pts), "tile")
    active = np.ones(len(pts), bool)
    assert model.answered(pts, active, outage=False, tick=0).all()  # each fetches its tile
    assert model.answered(pts, active, outage=True, tick=1).all()  # and steers by it


def probed_tile(field) -> tuple[float, float, dict]:
    x, y = boundary_points(field, 10)[0]
    tile = field.tile_at(x, y)
    assert tile.probes
    return x, y, wire.decode_map(fieldtile.encode_tile(tile), 1 << 22)


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda p, codes: {"cells": (codes.index(0)).to_bytes(4, "little")}, "probes: "),
        (lambda p, codes: {"counts": p["counts"][:-1]}, "counts"),
        (lambda p, codes: {"table": p["table"][:-8] + np.float64(np.nan).tobytes()}, "finite"),
        (lambda p, codes: {"edges": b"\xff\xff\xff\x7f" + p["edges"][4:]}, "index the table"),
        (lambda p, codes: {"inside": b"\x08" + p["inside"][1:]}, "inside must be"),
        (lambda p, codes: {"refs": p["refs"][:-1]}, "whole"),
        (lambda p, codes: {"extra": b""}, "unknown key"),
    ],
)
def test_malformed_probes_are_refused(field, change, message: str) -> None:
    x, y, good = probed_tile(field)
    codes = list(good["codes"])
    bad = good | {"probes": good["probes"] | change(good["probes"], codes)}
    with pytest.raises(wire.MalformedMessage, match=message):
        fieldtile.decode_tile(wire.encode(bad), x, y)
    with pytest.raises(wire.MalformedMessage, match="probes must be a map"):
        fieldtile.decode_tile(wire.encode(good | {"probes": [1]}), x, y)
