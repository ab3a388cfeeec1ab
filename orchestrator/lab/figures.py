"""Figures of a run record: snapshots like the paper's Fig. 3, the convergence curve (a
run with a pattern), the controller's telemetry over time (a run with telemetry) and an
optional animation. Matplotlib without pyplot (no global state, Agg rendering), so
figures can be drawn from any thread or process without a display.

World frame of the scenario, metres; times in seconds.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import shapely
from matplotlib.animation import FFMpegWriter, PillowWriter
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from matplotlib.patches import Polygon as PolygonPatch

from fluidswarm.common.band import CONVERGED_FRACTION, in_band_series
from fluidswarm.common.geometry import band_polygon, free_space
from fluidswarm.common.movers import MoverPath
from fluidswarm.fieldsvc.plot import BAND, draw_world
from fluidswarm.orchestrator.lab.record import (
    ANIMATION_GIF,
    CONVERGENCE_PNG,
    SNAPSHOTS_PNG,
    TELEMETRY_PNG,
)
from fluidswarm.orchestrator.lab.states import DEAD, robot_states, state_names

if TYPE_CHECKING:
    from fluidswarm.common.scenario import Scenario

PANEL_INCHES = 4.2  # width of one snapshot panel
ARROWS_ACROSS = 28  # field arrows along the longer side of the domain
GIF_FRAMES = 100
GIF_INCHES, GIF_DPI, GIF_FPS = 4.0, 80, 12
DOT_RADIUS = 0.125
"""A robot is drawn as a dot of this radius in comm_range (0.25 h at the SPH default),
or of its own radius if it is larger."""
DOT_CAP = 0.015
"""...but at most this share of the domain's larger side (0.6 m in fig3's 40 m)."""
IN_BAND_COLOUR, OFF_BAND_COLOUR = "black", "tab:red"
STATE_COLOURS = np.array([IN_BAND_COLOUR, OFF_BAND_COLOUR, "0.62", "tab:blue", "tab:orange"])
"""By orchestrator.lab.states code: in band, off band, dead, frozen, adversary."""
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
    states: np.ndarray | None = None,
    telemetry: dict[str, np.ndarray] | None = None,
) -> list[Path]:
    """Write snapshots.png, convergence.png (with a pattern), telemetry.png (with
    telemetry) and (gif=True) animation.gif into out_dir.

    `metrics` supplies split_frame and t95 (orchestrator.lab.metrics); `field` (with
    direction(xy (n, 2)) -> unit vectors (n, 2)) draws the faint background arrows and
    may be None; `states` (T, N) (orchestrator.lab.states: in band, off band, dead,
    frozen) colours the robots, by default in band or not; `telemetry`: the controller's,
    by name, each (T, N).
    """
    out_dir = Path(out_dir)
    t, x = np.asarray(t, dtype=float), np.asarray(x, dtype=float)
    if states is None:
        states = robot_states(scn, None, np.arange(len(t)), x)
    arrows = field_arrows(scn, field) if field is not None else None
    paths = [snapshots(out_dir / SNAPSHOTS_PNG, scn, arrows, t, x, metrics, states)]
    if scn.pattern is not None:
        paths.append(convergence(out_dir / CONVERGENCE_PNG, scn, t, x, metrics))
    if telemetry:
        paths.append(telemetry_figure(out_dir / TELEMETRY_PNG, scn, t, telemetry, states))
    if gif:
        paths.append(animation(out_dir / ANIMATION_GIF, scn, arrows, t, x, states))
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
    if scn.pattern is not None:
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


def dot_radius(scn: Scenario) -> float:
    """The radius (m) a robot is drawn with: its own, or a share of its radio range, at
    most DOT_CAP of the domain's larger side (a radio that reaches across the domain
    would otherwise draw dots that cover it)."""
    outer = np.asarray(scn.domain.outer, float)
    extent = float((outer.max(axis=0) - outer.min(axis=0)).max())
    return max(scn.swarm.radius, min(DOT_RADIUS * scn.control.comm_range, DOT_CAP * extent))


def _dot_area(ax: Axes, scn: Scenario, fig_width_in: float) -> float:
    """Marker area (pt^2) of a robot's dot (`dot_radius`) at the panel's scale."""
    xmin, xmax = ax.get_xlim()
    pt_per_m = fig_width_in * 72.0 / (xmax - xmin)
    return float((2.0 * dot_radius(scn) * pt_per_m) ** 2)


def _legend(fig: Figure, scn: Scenario, states: np.ndarray, arrows: bool) -> None:
    """What the marks mean: the robot states that occur, band, curve, movers, arrows."""
    names = state_names(scn)
    always = {0, 1} if scn.pattern is not None else {0}  # in and off band always
    shown = sorted(set(np.unique(states).tolist()) | always)
    handles = [
        Line2D(
            [],
            [],
            ls="",
            marker="o",
            ms=5,
            color=STATE_COLOURS[k],
            label=names[k].replace("_", " "),
        )
        for k in shown
    ]
    if scn.pattern is not None:
        handles += [
            Patch(fc=BAND, alpha=0.35, ec=BAND, label="band"),
            Line2D([], [], color="0.3", ls=":", label="pattern curve"),
        ]
    if scn.domain.movers:
        handles.append(Patch(fc=MOVER_COLOUR, alpha=0.8, ec="black", label="moving obstacle"))
    if arrows:
        handles.append(Line2D([], [], color="0.55", marker=">", ms=4, label="field direction"))
    fig.legend(handles=handles, loc="outside lower center", ncols=len(handles), fontsize=8,
               frameon=False)  # fmt: skip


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


def describe(scn: Scenario, n: int) -> str:
    """The scenario in words, for a figure's title."""
    p = scn.pattern
    if scn.controller.is_sph and p is not None:
        shape = {"circle": "a circle", "star": "a star", "polyline": "a polyline"}.get(p.kind)
        parts = [f"{n} robots form {shape or p.kind}"]
    else:
        c = scn.controller
        name = c.use if c.file is None else Path(c.file.rpartition(".py")[0]).name
        parts = [f"{n} robots run {name}"]
    if scn.domain.obstacles:
        k = len(scn.domain.obstacles)
        parts.append(f"around {k} obstacle{'s' if k > 1 else ''}")
    extra = []
    if scn.failure.fraction > 0:
        extra.append(f"{scn.failure.fraction:.0%} killed at {scn.failure.at:g} s")
    if scn.domain.movers:
        k = len(scn.domain.movers)
        extra.append(f"{k} moving obstacle{'s' if k > 1 else ''}")
    if scn.sensing.range > 0:
        extra.append(f"sensing {scn.sensing.range:g} m")
    if scn.swarm.radius > 0:
        extra.append(f"radius {scn.swarm.radius:g} m")
    if scn.network.loss > 0 or scn.network.latency > 0:
        extra.append(f"loss {scn.network.loss:g}, latency {scn.network.latency} ticks")
    tail = f" ({'; '.join(extra)})" if extra else ""
    return f"{scn.name}: {' '.join(parts)}{tail}"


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
    states: np.ndarray,
) -> Path:
    """Three panels like the paper's Fig. 3: start, widest split, end; robots coloured
    by state (in band black, off band red, dead grey, frozen blue), with a legend."""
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
                   c=STATE_COLOURS[states[frame]], lw=0, zorder=ROBOT_ZORDER)  # fmt: skip
        ax.set_title(f"{label}, t = {t[frame]:.1f} s", fontsize=9)
    _legend(fig, scn, states[[f for f, _ in panels]], arrows is not None)
    fig.suptitle(describe(scn, x.shape[1]), fontsize=10)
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
    ax.set_title(f"{describe(scn, x.shape[1])}\nconvergence{reached}", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    fig.savefig(path, dpi=110)
    return path


def telemetry_figure(
    path: Path,
    scn: Scenario,
    t: np.ndarray,
    telemetry: dict[str, np.ndarray],
    states: np.ndarray,
    panels: int = 4,
) -> Path:
    """The controller's telemetry over time, one panel per name (the first `panels`):
    over the robots alive at each frame, the median, the 10-90% range and the min and
    max."""
    names = list(telemetry)[:panels]
    fig = Figure(figsize=(6.0, 1.2 + 2.2 * len(names)), layout="constrained")
    axes = fig.subplots(len(names), 1, sharex=True, squeeze=False)[:, 0]
    alive = states != DEAD
    for ax, name in zip(axes, names, strict=True):
        values = np.where(alive, telemetry[name], np.nan)
        with warnings.catch_warnings():  # a frame with no value yet: NaN, drawn as a gap
            warnings.simplefilter("ignore", RuntimeWarning)
            lo, p10, med, p90, hi = np.nanpercentile(values, (0, 10, 50, 90, 100), axis=1)
        ax.fill_between(t, p10, p90, color="tab:blue", alpha=0.25, lw=0, label="10-90%")
        ax.plot(t, med, color="tab:blue", lw=1.2, label="median")
        ax.plot(t, lo, color="tab:blue", lw=0.5, ls=":", label="min, max")
        ax.plot(t, hi, color="tab:blue", lw=0.5, ls=":")
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize=7, ncols=3)
    axes[-1].set_xlabel("time (s)")
    title = f"{describe(scn, states.shape[1])}\ntelemetry of the robots alive"
    axes[0].set_title(title, fontsize=9)
    fig.savefig(path, dpi=110)
    return path


def animation(
    path: Path,
    scn: Scenario,
    arrows: tuple[np.ndarray, np.ndarray] | None,
    t: np.ndarray,
    x: np.ndarray,
    states: np.ndarray,
    frames: int = GIF_FRAMES,
    inches: float = GIF_INCHES,
) -> Path:
    """About `frames` frames evenly spaced in the record, `inches` wide, small and
    palette-friendly: a GIF, or an MP4 if the path ends in .mp4 (needs ffmpeg)."""
    picked = np.unique(np.linspace(0, len(t) - 1, min(frames, len(t))).round().astype(int))
    fig = Figure(figsize=(inches, inches * _aspect(scn) + 0.3))
    ax = fig.subplots()
    draw_world(ax, scn)
    _draw_arrows(ax, arrows)
    movers = _draw_movers(ax, scn, float(t[0]))
    fig.tight_layout()
    dots = ax.scatter(x[0, :, 0], x[0, :, 1], s=_dot_area(ax, scn, inches * 0.85),
                      c=STATE_COLOURS[states[0]], lw=0, zorder=ROBOT_ZORDER)  # fmt: skip
    title = ax.set_title("", fontsize=8)
    writer = FFMpegWriter(fps=GIF_FPS) if Path(path).suffix == ".mp4" else PillowWriter(fps=GIF_FPS)
    with writer.saving(fig, str(path), dpi=GIF_DPI):
        for f in picked:
            dots.set_offsets(x[f])
            dots.set_color(STATE_COLOURS[states[f]])
            for path, patch in movers:
                patch.set_xy(path.vertices(float(t[f])))
            title.set_text(f"{scn.name}, t = {t[f]:.1f} s")
            writer.grab_frame()
    return path
