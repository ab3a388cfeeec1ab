"""The solved field is the right one: analytic case, maximum principle, field lines."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
import skfem
from field_helpers import (
    SCENARIOS,
    ShippedField,
    annulus_scenario,
    free_seeds,
    random_points,
    trace,
)
from shapely.geometry import Point
from skfem.models.poisson import laplace

from fluidswarm.common import geometry
from fluidswarm.common.scenario import load_scenario
from fluidswarm.fieldsvc import REGION_BAND, REGION_FREE, REGION_OBSTACLE, REGION_OUTSIDE, Field
from fluidswarm.fieldsvc.mesh import mesh_free_space


@pytest.fixture(scope="module")
def fig2(shipped_field: ShippedField) -> Field:
    return shipped_field("fig2_field")


@pytest.fixture(scope="module")
def star(shipped_field: ShippedField) -> Field:
    return shipped_field("fig4_star")


def _annulus_errors(order: int) -> tuple[float, float]:
    """Relative L2 error of V and median angle error of E/|E| (degrees), a < r < b."""
    b, a = 10.0, 2.5
    field = Field.from_scenario(annulus_scenario(b=b, a_c=2.0, w=0.5, order=order), use_cache=False)
    rng = np.random.default_rng(1)
    # Stay clear of the polygonal walls' sagitta (b (1 - cos(pi / 512)) ~ 2e-4).
    r = np.sqrt(rng.uniform((a + 0.01) ** 2, (b - 0.01) ** 2, 20_000))
    t = rng.uniform(0.0, 2.0 * np.pi, r.size)
    xy = np.column_stack([r * np.cos(t), r * np.sin(t)])
    v, e, region = field.sample(xy)
    assert (region == REGION_FREE).all()
    exact = np.log(r / a) / np.log(b / a)
    rel_l2 = float(np.linalg.norm(v - exact) / np.linalg.norm(exact))
    # V grows with r, so E = -grad V points to the centre.
    cos = -(e[:, 0] * xy[:, 0] + e[:, 1] * xy[:, 1]) / r
    angle = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    return rel_l2, float(np.median(angle))


def test_annulus_matches_the_logarithmic_potential() -> None:
    rel_l2, median_angle = _annulus_errors(order=2)
    assert rel_l2 <= 0.01
    assert median_angle <= 2.0


def test_annulus_p1_is_also_within_tolerance() -> None:
    rel_l2, median_angle = _annulus_errors(order=1)
    assert rel_l2 <= 0.01
    assert median_angle <= 2.0


@pytest.mark.parametrize("name", ["fig2", "star"])
def test_maximum_principle_and_a_real_spread(name: str, request: pytest.FixtureRequest) -> None:
    field: Field = request.getfixturevalue(name)
    rng = np.random.default_rng(2)
    xmin, ymin, xmax, ymax = shapely.bounds(geometry.outer_polygon(field.scenario))
    xy = random_points(rng, (xmin - 2, ymin - 2, xmax + 2, ymax + 2), 50_000)
    v, _, region = field.sample(xy)
    assert np.isfinite(v).all()
    assert v.min() >= 0.0 and v.max() <= 1.0
    assert (v[region == REGION_BAND] == 0.0).all()
    assert (v[region >= REGION_OBSTACLE] == 1.0).all()
    # A field stuck at 1 (the band never imposed) or at 0 must fail here.
    free = v[region == REGION_FREE]
    assert np.percentile(free, 5) < 0.3
    assert np.percentile(free, 95) > 0.7
    assert ((free > 0.01) & (free < 0.99)).mean() > 0.5


def test_p1_stiffness_is_an_m_matrix() -> None:
    """Conforming Delaunay meshes: no positive off-diagonal, so no spurious minima."""
    for name in ("fig2_field", "fig4_star", "open_chevron"):
        mesh = mesh_free_space(load_scenario(SCENARIOS / f"{name}.toml"))
        m = skfem.MeshTri(mesh.points.T.copy(), mesh.triangles.T.copy())
        a = laplace.assemble(skfem.Basis(m, skfem.ElementTriP1())).tocoo()
        off = a.row != a.col
        assert a.data[off].max() <= 1e-12 * a.diagonal().max(), name


@pytest.mark.parametrize("name", ["fig2", "star"])
def test_field_lines_reach_the_band_without_touching_obstacles(
    name: str, request: pytest.FixtureRequest
) -> None:
    field: Field = request.getfixturevalue(name)
    seeds = free_seeds(field, 1000, seed=7)
    step = field.scenario.sph.h / 4
    out = trace(field, seeds, step=step, max_length=3 * field.diameter)
    assert out["reached"].mean() >= 0.99
    assert not out["left_free"].any()


@pytest.mark.parametrize("name", ["fig2", "star"])
def test_inside_a_closed_pattern_the_field_points_out_to_the_band(
    name: str, request: pytest.FixtureRequest
) -> None:
    """Between the electrode and the band, E/|E| points away from the electrode centre c.

    The interior of both patterns (the circle or star shrunk by the band) is star-shaped
    with respect to c, and the potential falls from the electrode (V = 1) to the band
    (V = 0): the field must carry every point outward, (x - c) . E/|E| > 0, and its
    field lines must end on the band.
    """
    field: Field = request.getfixturevalue(name)
    scn = field.scenario
    c = np.array(geometry.interior_max_point(scn))
    inside = geometry.pattern_interior(scn).difference(
        Point(c).buffer(1.05 * field.info.electrode_radius)
    )
    shapely.prepare(inside)
    rng = np.random.default_rng(3)
    xy = random_points(rng, inside.bounds, 20_000)
    xy = xy[shapely.contains_xy(inside, xy[:, 0], xy[:, 1])][:3000]
    e = field.direction(xy)
    outward = ((xy - c) * e).sum(axis=1) > 0
    assert outward.mean() >= 0.99
    out = trace(field, xy[:500], step=scn.sph.h / 4, max_length=field.diameter)
    assert out["reached"].mean() >= 0.99


def test_region_codes_of_known_points(fig2: Field) -> None:
    xy = np.array([[5.0, 5.0], [30.0, 20.0], [30.0, 24.5], [17.0, 20.0], [-3.0, 20.0]])
    want = [REGION_FREE, REGION_FREE, REGION_BAND, REGION_OBSTACLE, REGION_OUTSIDE]
    assert fig2.region(xy).tolist() == want
    v = fig2.potential(xy)
    assert v[2] == 0.0 and v[3] == 1.0 and v[4] == 1.0
    assert 0.0 < v[0] < 1.0
