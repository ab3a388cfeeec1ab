"""The sampler: defined everywhere, exact regions, continuous, batch-independent bits."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from field_helpers import ShippedField, random_points
from matplotlib.tri import TrapezoidMapTriFinder, Triangulation
from shapely.geometry import Point

from fluidswarm.common import geometry
from fluidswarm.fieldsvc import REGION_BAND, REGION_FREE, REGION_OBSTACLE, REGION_OUTSIDE, Field
from fluidswarm.fieldsvc.mesh import mesh_free_space
from fluidswarm.fieldsvc.resample import evaluate
from fluidswarm.fieldsvc.solve import solve_laplace


@pytest.fixture(scope="module")
def fig2(shipped_field: ShippedField) -> Field:
    return shipped_field("fig2_field")


def _everywhere(field: Field, n: int, seed: int) -> np.ndarray:
    """Random points over the domain's bounding box grown by 3 m: every region occurs."""
    rng = np.random.default_rng(seed)
    xmin, ymin, xmax, ymax = geometry.outer_polygon(field.scenario).bounds
    return random_points(rng, (xmin - 3, ymin - 3, xmax + 3, ymax + 3), n)


def _angles(e: np.ndarray) -> np.ndarray:
    return np.unwrap(np.arctan2(e[:, 1], e[:, 0]))


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_input_raises_naming_the_row(fig2: Field, bad: float) -> None:
    xy = np.array([[1.0, 1.0], [2.0, 2.0], [3.0, 3.0], [4.0, bad], [5.0, 5.0]])
    for fn in (fig2.sample, fig2.direction, fig2.potential, fig2.region):
        with pytest.raises(ValueError, match=r"row 3\b"):
            fn(xy)


def test_wrong_shape_raises(fig2: Field) -> None:
    with pytest.raises(ValueError, match=r"\(n, 2\)"):
        fig2.sample(np.zeros((4, 3)))
    with pytest.raises(ValueError, match=r"\(n, 2\)"):
        fig2.sample(np.zeros(2))


def test_regions_match_the_exact_geometry(fig2: Field) -> None:
    scn = fig2.scenario
    xy = _everywhere(fig2, 100_000, seed=11)
    x, y = xy[:, 0], xy[:, 1]
    want = np.full(len(xy), REGION_OUTSIDE)
    want[shapely.intersects_xy(geometry.grown_obstacles(scn), x, y)] = REGION_OBSTACLE
    want[shapely.contains_xy(geometry.free_space(scn), x, y)] = REGION_FREE
    want[shapely.intersects_xy(geometry.band_polygon(scn), x, y)] = REGION_BAND
    got = fig2.region(xy)
    assert got.dtype == np.int8
    assert np.array_equal(got, want)
    assert set(np.unique(got)) == {REGION_FREE, REGION_BAND, REGION_OBSTACLE, REGION_OUTSIDE}


def _near_boundaries(field: Field, seed: int) -> np.ndarray:
    """Points on every boundary of the regions and just off them, at 1e-9 to 1 cell."""
    scn = field.scenario
    lines = [
        shapely.boundary(g)
        for g in (
            geometry.free_space(scn),
            geometry.band_polygon(scn),
            geometry.grown_obstacles(scn),
        )
        if not g.is_empty
    ]
    on = shapely.get_coordinates(
        shapely.segmentize(shapely.GeometryCollection(lines), 0.1 * field.grid.spacing)
    )
    rng = np.random.default_rng(seed)
    scale = field.grid.spacing * 10.0 ** rng.uniform(-9, 0, (len(on), 1))
    return np.concatenate([on, on + scale * rng.standard_normal(on.shape)])


@pytest.mark.parametrize("name", ["fig2_field", "fig3_circle_obstacle", "fig4_star"])
def test_batch_regions_from_the_cell_map_are_the_exact_ones(
    shipped_field: ShippedField, name: str
) -> None:
    field = shipped_field(name)
    xy = np.concatenate([_everywhere(field, 50_000, seed=12), _near_boundaries(field, 13)])
    got = field.sample(xy)[2]
    assert np.array_equal(got, field.region(xy))
    assert set(np.unique(got)) >= {REGION_FREE, REGION_BAND, REGION_OUTSIDE}
    codes = field._region_map().codes
    assert (codes >= 0).mean() > 0.8  # the map decides most cells itself


def test_off_domain_points_point_back_to_free_space(fig2: Field) -> None:
    free = geometry.free_space(fig2.scenario)
    xy = _everywhere(fig2, 50_000, seed=12)
    xy = np.vstack([xy, [[1e6, -1e6], [-5e3, 20.0], [17.0, 20.0]]])  # far away, obstacle centre
    v, e, region = fig2.sample(xy)
    off = region >= REGION_OBSTACLE
    assert off.sum() > 1000
    assert np.isfinite(e).all() and np.isfinite(v).all()
    assert np.allclose(np.hypot(e[off, 0], e[off, 1]), 1.0, atol=1e-12)
    assert (v[off] == 1.0).all()
    p = xy[off]
    d0 = shapely.distance(shapely.points(p), free)
    step = 1e-3 * np.minimum(d0, 1.0)
    d1 = shapely.distance(shapely.points(p + step[:, None] * e[off]), free)
    assert (d1 < d0 - 0.99 * step).all()  # straight at the nearest free point


def test_absurdly_far_points_still_get_a_direction_home(fig2: Field) -> None:
    far = np.array([[1e300, -1e300], [-1.7e308, 5.0], [3e17, 3e17], [-1e9, 1e9]])
    v, e, region = fig2.sample(far)
    assert (region == REGION_OUTSIDE).all() and (v == 1.0).all()
    assert np.allclose(np.hypot(e[:, 0], e[:, 1]), 1.0)
    home = -far / np.abs(far).max(axis=1, keepdims=True)  # (centre - p) for huge p
    home /= np.hypot(home[:, 0], home[:, 1])[:, None]
    assert ((e * home).sum(axis=1) > 0.99).all()


def test_direction_is_zero_in_the_band_and_unit_elsewhere(fig2: Field) -> None:
    xy = _everywhere(fig2, 50_000, seed=13)
    e, region = fig2.direction(xy), fig2.region(xy)
    norm = np.hypot(e[:, 0], e[:, 1])
    assert (e[region == REGION_BAND] == 0.0).all()
    free = region == REGION_FREE
    assert np.allclose(norm[free], 1.0, atol=1e-12)  # no free point is exactly at a saddle


def test_single_point_answers_have_the_bits_of_the_batch(fig2: Field) -> None:
    xy = _everywhere(fig2, 40_000, seed=14)  # more than one internal block
    batch = fig2.sample(xy)
    pick = np.random.default_rng(0).choice(len(xy), 3000, replace=False)
    assert set(batch[2][pick].tolist()) == {0, 1, 2, 3}  # the one-point path in every region
    for i in pick:
        one = fig2.sample(xy[i : i + 1])
        for a, b in zip(one, batch, strict=True):
            assert a.tobytes() == b[i : i + 1].tobytes(), i
    order = np.random.default_rng(1).permutation(len(xy))
    shuffled = fig2.sample(xy[order])
    for a, b in zip(shuffled, batch, strict=True):
        assert a.tobytes() == b[order].tobytes()
    assert fig2.direction(xy[pick]).tobytes() == batch[1][pick].tobytes()
    assert fig2.potential(xy[pick]).tobytes() == batch[0][pick].tobytes()


def test_direction_is_continuous_along_lines(fig2: Field) -> None:
    """Along 2 m lines sampled every 0.1 mm, away from walls, band and electrode, the
    direction turns by < 0.02 degrees per sample. A P1 (per-triangle constant) gradient
    jumps by degrees at element edges; even the raw P2 gradient jumps by ~0.4 degrees."""
    scn = fig2.scenario
    safe = (
        geometry.free_space(scn)
        .buffer(-1.0)
        .difference(geometry.band_polygon(scn).buffer(1.0))
        .difference(Point(geometry.interior_max_point(scn)).buffer(1.5))
    )
    shapely.prepare(safe)
    rng = np.random.default_rng(5)
    s = np.linspace(0.0, 2.0, 20_001)
    lines = 0
    while lines < 20:
        p, t = rng.uniform(2, 38, 2), rng.uniform(0, 2 * np.pi)
        xy = p + s[:, None] * [np.cos(t), np.sin(t)]
        if not shapely.contains_xy(safe, xy[:, 0], xy[:, 1]).all():
            continue
        turn = np.degrees(np.abs(np.diff(_angles(fig2.direction(xy)))))
        assert turn.max() < 0.02
        lines += 1


def test_grid_agrees_with_the_fem_solution_it_resamples(fig2: Field) -> None:
    scn = fig2.scenario
    mesh = mesh_free_space(scn)
    solution = solve_laplace(mesh, scn.field.order)
    finder = TrapezoidMapTriFinder(
        Triangulation(solution.points[:, 0], solution.points[:, 1], solution.triangles)
    )
    xy = _everywhere(fig2, 20_000, seed=15)
    tri = finder(xy[:, 0], xy[:, 1])
    v, e, region = fig2.sample(xy)
    keep = (tri >= 0) & (region == REGION_FREE)
    exact = evaluate(solution, tri[keep], xy[keep, 0], xy[keep, 1])
    assert np.percentile(np.abs(v[keep] - exact[:, 0]), 99) < 1e-3
    cos = (e[keep] * exact[:, 1:]).sum(axis=1) / np.hypot(exact[:, 1], exact[:, 2])
    angle = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    assert np.median(angle) < 0.05
    assert np.percentile(angle, 95) < 1.0
