"""Figures of a run record: snapshots like the paper's Fig. 3, the convergence curve and
an optional animation. Matplotlib without pyplot (no global state, Agg rendering), so
figures can be drawn from any thread or process without a display.

World frame of the scenario, metres; times in seconds.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import shapely
from matplotlib.animation import PillowWriter
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Polygon as PolygonPatch

from fluidswarm.common.geometry import band_polygon, free_space
from fluidswarm.fieldsvc.plot import draw_world
from fluidswarm.orchestrator.lab.metrics import CONVERGED_FRACTION, in_band, in_band_series
from fluidswarm.orchestrator.lab.record import ANIMATION_GIF, CONVERGENCE_PNG, SNAPSHOTS_PNG
from fluidswarm.orchestrator.sim.movers import MoverPath

if TYPE_CHECKING:
    from fluidswarm.common.scenario import Scenario

PANEL_INCHES = 4.2  # width of one snapshot panel
ARROWS_ACROSS = 28  # field arrows along the longer side of the domain
GIF_FRAMES = 100
GIF_INCHES, GIF_DPI, GIF_FPS = 4.0, 80, 12
ROBOT_RADIUS_H = 0.25  # drawn robot dot radius, in h
IN_BAND_COLOUR, OFF_BAND_COLOUR = "black", "tab:red"
ROBOT_ZORDER = 6  # above fieldsvc.plot.draw_world's layers (band 3, walls 4, curve 5)
MOVER_COLOUR = "tab:purple"


class DirectionField(Protocol):
    def direction(self, xy: np.ndarray) -> np.ndarray: ...


def render_figures(
    out_dir: Path,
    scn: Scenario,
    field: DirectionField | None,
    t: np.ndarray,
    x: np.ndarray,
    metrics: dict[str, Any],
    gif: bool = False,
) -> list[Path]:
    """Write snapshots.png, convergence.png and (gif=True) animation.gif into out_dir.

    `metrics` supplies split_frame and t95 (orchestrator.lab.metrics); `field` (with
    direction(xy (n, 2)) -> unit vectors (n, 2)) draws the faint background arrows and
    may be None.
    """
    out_dir = Path(out_dir)
    t, x = np.asarray(t, dtype=float), np.asarray(x, dtype=float)
    arrows = field_arrows(scn, field) if field is not None else None
    paths = [
        snapshots(out_dir / SNAPSHOTS_PNG, scn, arrows, t, x, metrics),
        convergence(out_dir / CONVERGENCE_PNG, scn, t, x, metrics),
    ]
    if gif:
        paths.append(animation(out_dir / ANIMATION_GIF, scn, arrows, t, x))
    return paths


def field_arrows(scn: Scenario, field: DirectionField) -> tuple[np.ndarray, np.ndarray]:
    """Points of a coarse grid in the free space off the band, and the field direction."""
    free = free_space(scn)
    xmin, ymin, xmax, ymax = shapely.bounds(free)
    step = max(xmax - xmin, ymax - ymin) / ARROWS_ACROSS
    gx, gy = np.meshgrid(
        np.arange(xmin + step / 2, xmax, step), np.arange(ymin + step / 2, ymax, step)
    )
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    keep = shapely.contains_xy(free, pts[:, 0], pts[:, 1])
    keep &= ~shapely.intersects_xy(band_polygon(scn), pts[:, 0], pts[:, 1])
    pts = pts[keep]
    return pts, np.asarray(field.direction(pts), dtype=float) * (0.6 * step)


def _draw_arrows(ax: Axes, arrows: tuple[np.ndarray, np.ndarray] | None) -> None:
    if arrows is None or not len(arrows[0]):
        return
    (p, d) = arrows
    ax.quiver(
        p[:, 0], p[:, 1], d[:, 0], d[:, 1], angles="xy", scale_units="xy", scale=1.0,
        color="0.55", alpha=0.5, width=0.0025, headwidth=3.5, zorder=0.5,
    )  # fmt: skip


def _dot_area(ax: Axes, scn: Scenario, fig_width_in: float) -> float:
    """Marker area (pt^2) of a dot of radius ROBOT_RADIUS_H h at the panel's scale."""
    xmin, xmax = ax.get_xlim()
    pt_per_m = fig_width_in * 72.0 / (xmax - xmin)
    return float((2.0 * ROBOT_RADIUS_H * scn.sph.h * pt_per_m) ** 2)


def _colours(scn: Scenario, xy: np.ndarray) -> np.ndarray:
    return np.where(in_band(scn, xy), IN_BAND_COLOUR, OFF_BAND_COLOUR)


def _panel_frames(t: np.ndarray, metrics: dict[str, Any]) -> list[tuple[int, str]]:
    """(frame, label) of the start, the widest split (or midway) and the end."""
    last = len(t) - 1
    split = metrics.get("split_frame")
    if split is not None and 0 <= split <= last:
        middle = (int(split), "split")
    else:
        t95 = metrics.get("t95")
        mid_t = 0.5 * t95 if t95 is not None else 0.5 * t[-1]
        middle = (int(np.searchsorted(t, mid_t)), "on the way")
    return [(0, "(a) start"), (middle[0], f"(b) {middle[1]}"), (last, "(c) end")]


def _draw_movers(ax: Axes, scn: Scenario, t: float) -> list[tuple[MoverPath, PolygonPatch]]:
    """The moving obstacles where they are at time t (s); the patches, to move them."""
    out = []
    for m in scn.domain.movers:
        path = MoverPath(m)
        patch = PolygonPatch(path.vertices(t), closed=True, fc=MOVER_COLOUR, ec="black",
                             lw=0.8, alpha=0.8, zorder=ROBOT_ZORDER - 1)  # fmt: skip
        ax.add_patch(patch)
        out.append((path, patch))
    return out


def _aspect(scn: Scenario) -> float:
    xmin, ymin, xmax, ymax = shapely.bounds(shapely.Polygon(scn.domain.outer))
    return (ymax - ymin) / (xmax - xmin)


def snapshots(
    path: Path,
    scn: Scenario,
    arrows: tuple[np.ndarray, np.ndarray] | None,
    t: np.ndarray,
    x: np.ndarray,
    metrics: dict[str, Any],
) -> Path:
    """Three panels like the paper's Fig. 3: start, widest split, end. Robots in band
    are black, the others red."""
    panels = _panel_frames(t, metrics)
    fig = Figure(
        figsize=(PANEL_INCHES * 3, PANEL_INCHES * _aspect(scn) + 0.7), layout="constrained"
    )
    axes = fig.subplots(1, 3)
    for ax, (frame, label) in zip(axes, panels, strict=True):
        draw_world(ax, scn)
        _draw_arrows(ax, arrows)
        _draw_movers(ax, scn, float(t[frame]))
        xy = x[frame]
        ax.scatter(xy[:, 0], xy[:, 1], s=_dot_area(ax, scn, PANEL_INCHES * 0.8),
                   c=_colours(scn, xy), lw=0, zorder=ROBOT_ZORDER)  # fmt: skip
        ax.set_title(f"{label}, t = {t[frame]:.1f} s", fontsize=9)
    movers = ", purple: moving obstacles" if scn.domain.movers else ""
    title = f"{scn.name}: {x.shape[1]} robots (black: in band, red: off band{movers})"
    fig.suptitle(title, fontsize=10)
    fig.savefig(path, dpi=110)
    return path


def convergence(
    path: Path, scn: Scenario, t: np.ndarray, x: np.ndarray, metrics: dict[str, Any]
) -> Path:
    """Fraction of robots in band against time, with the 0.95 level and t95."""
    frac = in_band_series(scn, x)
    fig = Figure(figsize=(6.0, 3.4), layout="constrained")
    ax = fig.subplots()
    ax.plot(t, frac, color="tab:blue", lw=1.2, label="in band")
    ax.axhline(CONVERGED_FRACTION, color="0.4", ls="--", lw=0.8, label=f"{CONVERGED_FRACTION:g}")
    t95 = metrics.get("t95")
    if t95 is not None:
        ax.axvline(t95, color="tab:red", ls=":", lw=1.0, label=f"t95 = {t95:.1f} s")
    ax.set_xlim(t[0], max(t[-1], t[0] + 1e-9))
    ax.set_ylim(0.0, 1.02)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("fraction of robots in band")
    reached = "" if t95 is not None else f" ({CONVERGED_FRACTION:g} never reached)"
    ax.set_title(f"{scn.name}: convergence{reached}", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    fig.savefig(path, dpi=110)
    return path


def animation(
    path: Path,
    scn: Scenario,
    arrows: tuple[np.ndarray, np.ndarray] | None,
    t: np.ndarray,
    x: np.ndarray,
) -> Path:
    """About GIF_FRAMES frames evenly spaced in the record, small and palette-friendly."""
    frames = np.unique(np.linspace(0, len(t) - 1, min(GIF_FRAMES, len(t))).round().astype(int))
    fig = Figure(figsize=(GIF_INCHES, GIF_INCHES * _aspect(scn) + 0.3))
    ax = fig.subplots()
    draw_world(ax, scn)
    _draw_arrows(ax, arrows)
    movers = _draw_movers(ax, scn, float(t[0]))
    fig.tight_layout()
    dots = ax.scatter(x[0, :, 0], x[0, :, 1], s=_dot_area(ax, scn, GIF_INCHES * 0.85),
                      c=_colours(scn, x[0]), lw=0, zorder=ROBOT_ZORDER)  # fmt: skip
    title = ax.set_title("", fontsize=8)
    writer = PillowWriter(fps=GIF_FPS)
    with writer.saving(fig, str(path), dpi=GIF_DPI):
        for f in frames:
            dots.set_offsets(x[f])
            dots.set_color(_colours(scn, x[f]))
            for path, patch in movers:
                patch.set_xy(path.vertices(float(t[f])))
            title.set_text(f"{scn.name}, t = {t[f]:.1f} s")
            writer.grab_frame()
    return path
