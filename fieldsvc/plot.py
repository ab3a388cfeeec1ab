"""Figures of the field: the paper's Fig. 2, and the world drawing other figures reuse.

matplotlib is imported here only (never at package import); figures are drawn on a
bare `Figure` (no pyplot, no global backend state), so this works headless.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import PathPatch
from matplotlib.path import Path as MplPath
from shapely.geometry import Polygon

from fluidswarm.common import geometry
from fluidswarm.fieldsvc.regions import REGION_FREE

if TYPE_CHECKING:
    from fluidswarm.common.scenario import Scenario
    from fluidswarm.fieldsvc.electrostatic import Field

WALL = "#222222"
OBSTACLE = "#8c8c8c"
BAND = "#ff7f0e"
CURVE = "#ffffff"


def draw_world(ax: Axes, scn: Scenario) -> None:
    """Walls, obstacles, the band and the pattern curve (if there is a pattern), in world
    coordinates (metres).

    Grown outlines (dashed) are drawn when the scenario has a safety margin.
    """
    outer = Polygon(scn.domain.outer)
    ax.plot(*outer.exterior.xy, color=WALL, lw=2.0, zorder=4)
    for o in scn.domain.obstacles:
        ax.fill(*Polygon(o).exterior.xy, color=OBSTACLE, ec=WALL, lw=1.0, zorder=4)
    if scn.domain.safety_margin > 0:
        ax.plot(*geometry.outer_polygon(scn).exterior.xy, color=WALL, lw=0.8, ls="--", zorder=4)
        grown = geometry.grown_obstacles(scn)
        for g in getattr(grown, "geoms", [grown]):
            if not g.is_empty:
                ax.plot(*g.exterior.xy, color=WALL, lw=0.8, ls="--", zorder=4)
    if scn.pattern is not None:
        band = geometry.band_polygon(scn)
        ax.add_patch(_patch(band, fc=BAND, alpha=0.35, ec=BAND, lw=1.0, zorder=3))
        pts, closed = geometry.pattern_curve(scn)
        if closed:
            pts = np.vstack([pts, pts[:1]])
        ax.plot(pts[:, 0], pts[:, 1], color=CURVE, lw=1.2, ls=":", zorder=5)
    xmin, ymin, xmax, ymax = outer.bounds
    pad = 0.02 * max(xmax - xmin, ymax - ymin)
    ax.set_xlim(xmin - pad, xmax + pad)
    ax.set_ylim(ymin - pad, ymax + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def plot_field(field: Field, path: str | Path, arrows: int = 30) -> None:
    """Paper Fig. 2: V as colour and E/|E| as arrows on an `arrows` x `arrows` lattice."""
    scn = field.scenario
    xmin, ymin, xmax, ymax = Polygon(scn.domain.outer).bounds
    aspect = (ymax - ymin) / (xmax - xmin)
    fig = Figure(figsize=(8.0, 0.6 + 6.8 * aspect), layout="constrained")
    ax = fig.add_subplot()

    gx, gy = field.grid.axes()
    image = ax.imshow(
        field.grid.values[:, :, 0],
        origin="lower",
        extent=(gx[0], gx[-1], gy[0], gy[-1]),
        cmap="viridis",
        vmin=0.0,
        vmax=1.0,
        interpolation="bilinear",
        zorder=1,
    )
    fig.colorbar(image, ax=ax, shrink=0.8, label="potential V")

    step = max(xmax - xmin, ymax - ymin) / arrows
    ax_, ay_ = np.meshgrid(
        np.arange(xmin + step / 2, xmax, step), np.arange(ymin + step / 2, ymax, step)
    )
    xy = np.column_stack([ax_.ravel(), ay_.ravel()])
    _, e, region = field.sample(xy)
    show = region == REGION_FREE
    ax.quiver(
        xy[show, 0],
        xy[show, 1],
        e[show, 0],
        e[show, 1],
        color="white",
        angles="xy",
        scale_units="xy",
        scale=1.0 / (0.7 * step),
        width=0.0025,
        headwidth=4,
        zorder=6,
    )
    draw_world(ax, scn)
    ax.set_title(f"{scn.name}: normalised electric field E/|E| and potential V")
    fig.savefig(path, dpi=150)


def _patch(poly: Polygon, **kw: object) -> PathPatch:
    """A polygon with holes as a matplotlib patch (holes left unfilled)."""
    rings = [np.asarray(poly.exterior.coords), *(np.asarray(r.coords) for r in poly.interiors)]
    verts = np.vstack(rings)
    codes = np.concatenate(
        [[MplPath.MOVETO, *([MplPath.LINETO] * (len(r) - 2)), MplPath.CLOSEPOLY] for r in rings]
    )
    return PathPatch(MplPath(verts, codes), **kw)
