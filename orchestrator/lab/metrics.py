"""Run metrics: the general ones of every run, whatever its controller, and the
controller's own (docs/metrics.md).

Each metric is defined in docs/metrics.md (definition, unit, how it is computed); this
module is the computation. Lengths are metres, times seconds, everything in the world
frame of the scenario. A trajectory is `t` (T,) and `x`, `v` (T, N, 2): frame 0 is the
start, frame T-1 the end ("final" metrics are taken there). The controller's metrics
come from its class's `metrics(run)` (the paper's band metrics are the `sph`
controller's: agent/controllers/sph_metrics.py), merged in beside these.
"""

from __future__ import annotations

import math
import traceback
from dataclasses import replace
from typing import TYPE_CHECKING, Any

import numpy as np
import shapely
from scipy.spatial import cKDTree
from shapely.geometry import Polygon

from fluidswarm.common.errors import ControllerError
from fluidswarm.common.graph import component_series
from fluidswarm.common.groups import ever_adversaries
from fluidswarm.common.runresult import RunResult

if TYPE_CHECKING:
    from fluidswarm.agent.controller import Controller
    from fluidswarm.common.scenario import Scenario

STILL = 1e-9
"""m/s: a robot slower than this has no heading (left out of the polarisation)."""


def split_frame(outside: np.ndarray) -> int | None:
    """The frame of the widest split: most robots outside the largest component; among
    tied frames the middle of the longest (then first) run. None if never split."""
    peak = outside.max(initial=0)
    if peak == 0:
        return None
    at_peak = np.concatenate([[0], (outside == peak).astype(np.int8), [0]])
    edges = np.flatnonzero(np.diff(at_peak))
    starts, stops = edges[::2], edges[1::2]
    longest = int(np.argmax(stops - starts))
    return int((starts[longest] + stops[longest] - 1) // 2)


def regroup_frame(count: np.ndarray) -> int | None:
    """First frame from which the proximity graph stays connected to the end, if the
    group was ever split and is connected at the end; else None."""
    split = np.flatnonzero(count > 1)
    if len(split) == 0 or count[-1] > 1:
        return None
    return int(split[-1] + 1)


def obstacle_penetrations(scn: Scenario, x: np.ndarray) -> int:
    """Robot-frames strictly inside an obstacle polygon (as given, not grown)."""
    if not scn.domain.obstacles:
        return 0
    union = shapely.union_all([Polygon(o) for o in scn.domain.obstacles])
    shapely.prepare(union)
    flat = x.reshape(-1, 2)
    return int(shapely.contains_xy(union, flat[:, 0], flat[:, 1]).sum())


def domain_exits(scn: Scenario, x: np.ndarray) -> int:
    """Robot-frames outside the outer polygon (the walls); non-finite positions count."""
    outer = Polygon(scn.domain.outer)
    shapely.prepare(outer)
    flat = x.reshape(-1, 2)
    return int((~shapely.intersects_xy(outer, flat[:, 0], flat[:, 1])).sum())


def min_pair_distance(x: np.ndarray) -> float | None:
    """Smallest distance (m) between two robots (with finite positions) over all frames;
    None if no frame has two."""
    best = math.inf
    for frame in x:
        ok = frame[np.isfinite(frame).all(axis=1)]
        if len(ok) >= 2:
            best = min(best, float(cKDTree(ok).query(ok, k=2)[0][:, 1].min()))
    return best if math.isfinite(best) else None


def polarisation(v: np.ndarray) -> np.ndarray:
    """Per frame of v (T, N, 2): |sum_i v_i / |v_i|| / N over the moving robots, 1 when
    all head the same way, about 1/sqrt(N) for random headings (Vicsek's order
    parameter); NaN in a frame where none moves."""
    speed = np.hypot(v[..., 0], v[..., 1])
    moving = speed > STILL
    unit = np.where(moving[..., None], v / np.where(moving, speed, 1.0)[..., None], 0.0)
    count = moving.sum(axis=1)
    total = np.hypot(unit[..., 0].sum(axis=1), unit[..., 1].sum(axis=1))
    return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def telemetry_summary(telemetry: dict[str, np.ndarray]) -> dict[str, dict[str, Any]]:
    """Per telemetry name: its mean, min, max and population standard deviation over the
    robots at the end, and its mean over robots and frames (NaN left out; None if
    there is no value)."""

    def num(value: float) -> float | None:
        return float(value) if np.isfinite(value) else None

    out = {}
    for name, series in telemetry.items():
        final = series[-1][np.isfinite(series[-1])] if len(series) else np.zeros(0)
        every = series[np.isfinite(series)]
        out[name] = {
            "final_mean": num(final.mean()) if len(final) else None,
            "final_min": num(final.min()) if len(final) else None,
            "final_max": num(final.max()) if len(final) else None,
            "final_std": num(final.std()) if len(final) else None,
            "mean": num(every.mean()) if len(every) else None,
        }
    return out


def beacons_heard_per_step(ledger: dict[str, Any], robot_steps: int | None) -> float | None:
    """Beacons the robots' radios released to them, per robot control step (real time:
    per control the orchestrator received)."""
    heard = ledger.get("totals", {}).get("heard")
    if ledger.get("mode") == "realtime":
        robot_steps = sum(ledger.get("robots", {}).get("controls", []))
    if heard is None or not robot_steps:
        return None
    return heard / robot_steps


def group_records(scn: Any) -> list[dict[str, Any]]:
    """Who ran what: each [[controller.groups]] entry's name, controller and slots."""
    from fluidswarm.common.groups import label, members

    return [
        {"name": g.name or label(g), "controller": label(g), "slots": list(slots)}
        for g, slots in zip(scn.controller.groups, members(scn), strict=True)
    ]


def compute_metrics(
    run: RunResult, events: dict[str, Any], cls: type[Controller] | None = None
) -> dict[str, Any]:
    """The general metrics of docs/metrics.md for the run, the controller's own (`cls`,
    its `metrics(run)`), and the `events` the engine counted on every tick
    (obstacle_penetrations, min_pair_distance, ticks, wall_seconds, ticks_per_second,
    ...), which take precedence over what can only be estimated from the recorded
    frames. Every metric computed here is over the robots alive at the end
    (`run.alive`); collisions with the dead are in the physics' events."""
    t, x, v = run.t, run.x, run.v
    if x.ndim != 3 or x.shape[2] != 2 or len(t) != len(x) or v.shape != x.shape or not len(t):
        raise ValueError(f"need t (T,), x and v (T, N, 2) with T >= 1; got {t.shape}, {x.shape}")
    if run.alive.shape != (x.shape[1],):
        raise ValueError(f"alive_at_end: need {x.shape[1]} flags, got {run.alive.shape}")
    events = dict(events)
    robot_steps = events.pop("robot_steps", None)
    scn = run.scenario
    if not run.alive.any():
        raise ValueError("no robot is alive at the end: there is nothing to measure")
    m: dict[str, Any] = {
        "controller": cls.name if cls is not None else None,
        "groups": group_records(scn),
        "n_robots": run.n,
        "frames": len(t),
        "duration": float(t[-1]),
        **measures(run, cls, pairs="min_pair_distance" not in events),
        "beacons_heard_per_step": beacons_heard_per_step(run.ledger, robot_steps),
        "ticks": round(float(t[-1] - t[0]) / scn.time.dt),
        "wall_seconds": None,
        "ticks_per_second": None,
    }
    liars = ever_adversaries(scn)
    if liars.any():
        # The same measures apart: the honest robots alive at the end, and the liars'.
        m["honest"] = measures(replace(run, alive=run.alive & ~liars), cls)
        m["adversaries"] = {
            "slots": np.flatnonzero(liars).tolist(),
            **measures(replace(run, alive=run.alive & liars), None),
        }
    return m | events


def measures(
    run: RunResult, cls: type[Controller] | None = None, pairs: bool = True
) -> dict[str, Any]:
    """The general metrics over the robots alive at the end (`run.alive`), and the
    controller's own (`cls`); {} when none is. `pairs`: with min_pair_distance from the
    frames (the engine's, counted on every tick, replaces it for the whole run)."""
    alive = run.survivors()
    scn = run.scenario
    xa, va = alive.x, alive.v
    if xa.shape[1] == 0:
        return {}
    count, outside = component_series(xa, scn.control.comm_range)
    split, regroup = split_frame(outside), regroup_frame(count)
    speed = np.hypot(va[-1, :, 0], va[-1, :, 1])
    polar = polarisation(va)
    t = run.t
    m: dict[str, Any] = {
        "n_alive": xa.shape[1],
        "final_mean_speed": float(speed.mean()),
        "final_max_speed": float(speed.max()),
        "polarisation": None if np.isnan(polar[-1]) else float(polar[-1]),
        "mean_polarisation": None if np.isnan(polar).all() else float(np.nanmean(polar)),
        "max_components": int(count.max()),
        "final_components": int(count[-1]),
        "split_frame": split,
        "split_time": None if split is None else float(t[split]),
        "regroup_time": None if regroup is None else float(t[regroup]),
        "obstacle_penetrations": obstacle_penetrations(scn, xa),
        "domain_exits": domain_exits(scn, xa),
        "nonfinite_positions": int((~np.isfinite(xa).all(axis=2)).sum()),
        "telemetry": telemetry_summary(alive.telemetry),
    }
    if pairs:
        m["min_pair_distance"] = min_pair_distance(xa)
    if cls is not None:
        m |= controller_metrics(cls, run)
    return m


def controller_metrics(cls: type[Controller], run: RunResult) -> dict[str, Any]:
    """The controller's own metrics; what its `metrics` raises is its failure, named."""
    try:
        own = cls.metrics(run)
    except Exception as err:  # the controller's code may raise anything
        raise ControllerError(
            cls.name, -1, int(run.tick[-1]), f"metrics raised {type(err).__name__}: {err}",
            "".join(traceback.format_exception(err)),
        ) from err  # fmt: skip
    if not isinstance(own, dict):
        raise ControllerError(
            cls.name, -1, int(run.tick[-1]), f"metrics returned {type(own).__name__}, not a dict"
        )
    return own
