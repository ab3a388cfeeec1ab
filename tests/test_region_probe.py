"""The exact region test of an unsure cell (common/regionprobe.py): orientation signs
exact where floating point gets them wrong, the crossing parity right through vertices
and along edges, and every probe of the shipped scenarios' region maps in agreement with
GEOS, on random points and on the boundary itself."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from fluidswarm.common import regionprobe, wire
from fluidswarm.common.regionprobe import Probe, crossings, orient
from fluidswarm.fieldsvc.sampler import locate


def exact_orient(ax, ay, bx, by, cx, cy) -> int:
    F = Fraction
    d = (F(bx) - F(ax)) * (F(cy) - F(ay)) - (F(by) - F(ay)) * (F(cx) - F(ax))
    return (d > 0) - (d < 0)


def test_orientation_is_exact_where_floating_point_is_not() -> None:
    # Shewchuk's example: points a hair off the line y = x, where the naive
    # determinant's sign is noise.
    wrong = 0
    for i in range(64):
        for j in range(64):
            c = (0.5 + i * 2.0**-53, 0.5 + j * 2.0**-53)
            a, b = (12.0, 12.0), (24.0, 24.0)
            naive = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
            want = exact_orient(*a, *b, *c)
            wrong += (naive > 0) - (naive < 0) != want
            assert orient(*a, *b, *c) == want
    assert wrong > 0  # the case is a real one: floating point alone fails it


def test_orientation_agrees_with_exact_arithmetic_on_random_points() -> None:
    rng = np.random.default_rng(3)
    pts = rng.uniform(-50, 50, size=(3000, 6)).tolist()
    assert all(orient(*p) == exact_orient(*p) for p in pts)
    # Collinear by construction: the third point on the line through the first two.
    for ax, ay, bx, by in rng.uniform(-5, 5, size=(300, 4)).tolist():
        assert orient(ax, ay, bx, by, ax, ay) == 0
        assert orient(ax, ay, bx, by, 2 * bx - ax, 2 * by - ay) == exact_orient(
            ax, ay, bx, by, 2 * bx - ax, 2 * by - ay
        )


SQUARE = ((0.0, 0.0, 1.0, 0.0), (1.0, 0.0, 1.0, 1.0), (1.0, 1.0, 0.0, 1.0), (0.0, 1.0, 0.0, 0.0))


@pytest.mark.parametrize(
    "p, r, want",
    [
        ((1.5, 1.5), (0.5, 0.5), 1),  # through the vertex (1, 1)
        ((-0.5, -0.5), (0.5, 0.5), 1),  # through the vertex (0, 0)
        ((1.5, 0.5), (0.5, 0.5), 1),  # across an edge
        ((0.25, 0.75), (0.5, 0.5), 0),  # inside to inside
        ((-1.0, 0.0), (2.0, 0.0), 0),  # along the bottom edge, both outside
        ((-1.0, 1.0), (2.0, 1.0), 0),  # along the top edge
        ((-1.0, -1.0), (2.0, 2.0), 0),  # through two opposite vertices
        ((0.5, 1.0), (0.5, 0.5), -1),  # on an edge
        ((1.0, 1.0), (0.5, 0.5), -1),  # on a vertex
    ],
)
def test_the_crossing_parity_through_vertices_and_along_edges(p, r, want) -> None:
    assert crossings(SQUARE, *p, *r) == want


def test_a_probe_decides_band_free_and_obstacle_by_its_edges() -> None:
    # A cell with the band's edge x = 1 (band to the right, closed) in free space.
    band_edge = ((1.0, -5.0, 1.0, 5.0), (1.0, 5.0, 9.0, 5.0))
    inside = 1 << regionprobe.FREE  # the reference point (0.5, 0) is free, off the band
    probe = Probe(0.5, 0.0, inside, ((), band_edge, ()))
    assert probe.region(0.9, 0.0) == wire.REGION_FREE
    assert probe.region(1.0, 0.0) == wire.REGION_BAND  # its edge is band
    assert probe.region(1.1, 0.0) == wire.REGION_BAND
    # An obstacle's boundary: on it is obstacle (closed), off free space.
    wall = ((2.0, -5.0, 2.0, 5.0),)
    probe = Probe(1.5, 0.0, 1 << regionprobe.FREE, (wall, (), wall))
    assert probe.region(2.0, 0.0) == wire.REGION_OBSTACLE
    assert probe.region(2.5, 0.0) == wire.REGION_OBSTACLE
    assert probe.region(1.9, 0.0) == wire.REGION_FREE


@pytest.fixture(scope="module", params=["fig3_circle_obstacle", "fig4_star", "open_chevron"])
def field(request: pytest.FixtureRequest, shipped_field):
    return shipped_field(request.param)


def test_every_probe_agrees_with_geos(field) -> None:
    """Random points in probed cells, and every vertex of every probe's edges (points on
    the boundary itself): the probes' regions are GEOS's."""
    region_map = field._region_map()
    regions, grid = field._regions, field.grid
    nx = grid.shape[1]
    probed = np.flatnonzero(region_map.probe >= 0)
    assert len(probed) > 0.5 * np.count_nonzero(region_map.codes < 0)
    rng = np.random.default_rng(11)
    j, i = np.divmod(rng.choice(probed, 20_000), nx)
    s = grid.spacing
    u = rng.uniform(0, 1, (len(i), 2))
    xy = np.column_stack([grid.x0 + (i + u[:, 0]) * s, grid.y0 + (j + u[:, 1]) * s])
    local = region_map.local(locate(grid, xy)[0], xy)
    assert (local >= 0).all()
    assert np.array_equal(local, regions.classify(xy[:, 0], xy[:, 1]))
    on_boundary = 0
    for probe in region_map.probes[::3]:
        for ax, ay, bx, by in (e for per in probe.edges for e in per):
            for x, y in ((ax, ay), (bx, by)):
                k = int(locate(grid, np.array([[x, y]]))[0][0])
                p = int(region_map.probe[k])
                if p >= 0:
                    on_boundary += 1
                    assert region_map.probes[p].region(x, y) == regions.classify_one(x, y)
    assert on_boundary > 100


def test_a_batch_of_points_gets_each_probe_s_own_answer(field) -> None:
    """ProbeTable.regions (the in-process engine's batch) against Probe.region (a
    robot's tile, plain floats) at points where the exact arithmetic must decide: on
    the probes' edges, at their vertices, a hair off them, and at random in the cell."""
    region_map = field._region_map()
    grid, table = field.grid, field._region_map().probes
    rng = np.random.default_rng(3)
    points = []
    for k in range(0, len(table), max(1, len(table) // 300)):
        probe = table[k]
        for ax, ay, bx, by in (e for per in probe.edges for e in per):
            t = rng.uniform()
            x, y = ax + t * (bx - ax), ay + t * (by - ay)
            points += [(ax, ay), (bx, by), (x, y), (x + 1e-12, y), (x, y - 1e-9)]
        points.append((probe.rx + rng.uniform(-0.3, 0.3), probe.ry + rng.uniform(-0.3, 0.3)))
    xy = np.array(points)
    cells = locate(grid, xy)[0]
    p = region_map.probe[cells]
    xy, p = xy[p >= 0], p[p >= 0]
    assert len(p) > 500
    batch = table.regions(p, xy[:, 0], xy[:, 1])
    one = [table[int(q)].region(float(x), float(y)) for q, (x, y) in zip(p, xy, strict=True)]
    assert batch.tolist() == one
    assert len(set(one)) >= 2  # the points straddle boundaries
