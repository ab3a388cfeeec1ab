"""Run metrics: the general ones of every run, whatever its controller, and the
controller's own (docs/metrics.md).

Each metric is defined in docs/metrics.md (definition, unit, how it is computed); this
module is the computation, and METRICS the registry every consumer reads: what
metrics.json holds and in which order, the terminal summary of `fluidswarm run` and
`deploy`, the sweep's figures, table of means and timing.csv, the docs test.

Lengths are metres, times seconds, everything in the world frame of the scenario. A
trajectory is `t` (T,) and `x`, `v` (T, N, 2): frame 0 is the start, frame T-1 the end
("final" metrics are taken there). The controller's metrics come from its class's
`metrics(run)` (the paper's band metrics are the `sph` controller's:
agent/controllers/sph_metrics.py), merged in beside these; its `headline` says which of
them the terminal summary and the sweep's figures show first.
"""

from __future__ import annotations

import math
import traceback
from collections.abc import Callable
from dataclasses import dataclass, replace
from functools import cached_property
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


class MetricInputs:
    """What the metrics are computed from: the run (all its robots; `run.alive` says
    which are measured), the controller class (None: no controller's metrics) and the
    robot control steps the engine counted. The series several metrics share are
    computed once, on first use, over the robots alive at the end."""

    def __init__(
        self, run: RunResult, cls: type[Controller] | None = None, robot_steps: int | None = None
    ) -> None:
        self.run = run
        self.cls = cls
        self.robot_steps = robot_steps
        self.scenario = run.scenario

    @cached_property
    def alive(self) -> RunResult:
        """The run over the robots alive at the end."""
        return self.run.survivors()

    @cached_property
    def components(self) -> tuple[np.ndarray, np.ndarray]:
        """Per frame: components of the radio-range graph, robots outside the largest."""
        return component_series(self.alive.x, self.scenario.control.comm_range)

    @cached_property
    def final_speed(self) -> np.ndarray:
        """m/s, per robot at the end."""
        va = self.alive.v
        return np.hypot(va[-1, :, 0], va[-1, :, 1])

    @cached_property
    def polarisation(self) -> np.ndarray:
        """Per frame (NaN where no robot moves)."""
        return polarisation(self.alive.v)

    @cached_property
    def split(self) -> int | None:
        return split_frame(self.components[1])

    @cached_property
    def regroup(self) -> int | None:
        return regroup_frame(self.components[0])


RUN, ROBOTS, ENGINE = "run", "robots", "engine"
"""What a metric is over. RUN: the whole run. ROBOTS: the robots alive at the end (and
again over the honest ones and the adversaries, "Runs with adversaries"); the
controller's own metrics follow these. ENGINE: counted by the engine on every tick and
passed in its events, not computed from the frames."""


@dataclass(frozen=True)
class Metric:
    """A general metric, declared once: its key in metrics.json, how it is computed,
    its unit and title as printed and plotted, and where it appears. Its definition is
    its row in docs/metrics.md."""

    key: str
    value: Callable[[MetricInputs], Any] | None
    """The computation; None for an ENGINE metric."""
    unit: str = ""
    """As printed after the value ("" for counts and ratios)."""
    title: str = ""
    """What it means, in a few words: the terminal summary's and the figures' text."""
    over: str = RUN
    summary: int | None = None
    """Its place in the terminal summary of `fluidswarm run` and `deploy`, after the
    controller's headline (ascending); None: not shown."""
    plotted: int | None = None
    """Its place among the general metrics of a sweep's figures and table of means,
    after the controllers' headline (ascending); None: not plotted."""
    count: bool = False
    """A whole number (a sweep's figures give it an integer axis)."""
    wall_clock: bool = False
    """Differs between equal runs: in a sweep's timing.csv instead of summary.csv."""
    costly: bool = False
    """Estimated from the frames only when the engine's events do not have it."""


def _final(series: np.ndarray) -> float | None:
    return None if np.isnan(series[-1]) else float(series[-1])


def _time(f: MetricInputs, frame: int | None) -> float | None:
    return None if frame is None else float(f.run.t[frame])


# metrics.json has the RUN metrics in this order, the ROBOTS block (with the
# controller's own after it) where its first metric is, then the engine's events.
METRICS: tuple[Metric, ...] = (
    Metric("controller", lambda f: f.cls.name if f.cls is not None else None,
           title="the controller the robots ran"),
    Metric("groups", lambda f: group_records(f.scenario),
           title="who ran which controller"),
    Metric("n_robots", lambda f: f.run.n, title="robots in the run, dead ones included",
           count=True),
    Metric("frames", lambda f: len(f.run.t), title="recorded frames", count=True),
    Metric("duration", lambda f: float(f.run.t[-1]), "s", "time of the last frame"),
    Metric("n_alive", lambda f: f.alive.x.shape[1], title="robots alive at the end",
           over=ROBOTS, count=True),
    Metric("final_mean_speed", lambda f: float(f.final_speed.mean()), "m/s",
           "mean speed at the end", over=ROBOTS, summary=6),
    Metric("final_max_speed", lambda f: float(f.final_speed.max()), "m/s",
           "largest speed at the end", over=ROBOTS),
    Metric("polarisation", lambda f: _final(f.polarisation), "",
           "alignment of the headings at the end, 0 to 1", over=ROBOTS, summary=7, plotted=3),
    Metric("mean_polarisation",
           lambda f: None if np.isnan(f.polarisation).all() else float(np.nanmean(f.polarisation)),
           "", "mean alignment of the headings over the frames", over=ROBOTS),
    Metric("max_components", lambda f: int(f.components[0].max()), "",
           "most components at any frame", over=ROBOTS, summary=2, count=True),
    Metric("final_components", lambda f: int(f.components[0][-1]), "",
           "radio-range components at the end", over=ROBOTS, summary=1, plotted=2, count=True),
    Metric("split_frame", lambda f: f.split, title="frame of the widest split", over=ROBOTS,
           count=True),
    Metric("split_time", lambda f: _time(f, f.split), "s", "time of the widest split",
           over=ROBOTS),
    Metric("regroup_time", lambda f: _time(f, f.regroup), "s",
           "time from which the group stays one", over=ROBOTS),
    Metric("obstacle_penetrations", lambda f: obstacle_penetrations(f.scenario, f.alive.x), "",
           "robot-frames inside an obstacle", over=ROBOTS, summary=4, count=True),
    Metric("domain_exits", lambda f: domain_exits(f.scenario, f.alive.x), "",
           "robot-frames outside the walls", over=ROBOTS, summary=5, count=True),
    Metric("nonfinite_positions", lambda f: int((~np.isfinite(f.alive.x).all(axis=2)).sum()),
           "", "robot-frames with a non-finite position", over=ROBOTS, count=True),
    Metric("telemetry", lambda f: telemetry_summary(f.alive.telemetry),
           title="the controller's telemetry summarised", over=ROBOTS),
    Metric("min_pair_distance", lambda f: min_pair_distance(f.alive.x), "m",
           "closest two robots, whole run", over=ROBOTS, plotted=1, costly=True),
    Metric("beacons_heard_per_step",
           lambda f: beacons_heard_per_step(f.run.ledger, f.robot_steps), "",
           "beacons a robot's controller got per control step", summary=8, plotted=4),
    Metric("ticks", lambda f: round(float(f.run.t[-1] - f.run.t[0]) / f.scenario.time.dt),
           title="simulated ticks", count=True),
    Metric("wall_seconds", lambda f: None, "s", "wall time of the run", wall_clock=True),
    Metric("ticks_per_second", lambda f: None, "ticks/s", "how fast the run went", summary=9,
           wall_clock=True),
    Metric("close_pair_ticks", None, title="pair-ticks closer than 0.2 h", over=ENGINE,
           count=True),
    Metric("min_dead_distance", None, "m", "closest a live robot came to a dead one",
           over=ENGINE),
    Metric("contacts", None, title="contacts that began", over=ENGINE),
    Metric("penetrating_robots", None, title="robots that entered an obstacle", over=ENGINE),
    Metric("exiting_robots", None, title="robots that left the walls", over=ENGINE),
    Metric("min_clearance", None, "m", "closest two robots, or a robot and a wall, came (surfaces)",
           over=ENGINE, summary=3),
    Metric("realtime_kept_up", None, title="the robots kept up with the world (real time)",
           over=ENGINE),
    Metric("control_age_p95_periods", None, "periods",
           "95th percentile of the control age (real time)", over=ENGINE),
)  # fmt: skip
"""Every general metric of a run, whatever its controller (docs/metrics.md, "The
metrics" and "Real-time runs only"). A new one is one entry here and one row there."""
BY_KEY = {m.key: m for m in METRICS}


def summary_rows() -> tuple[tuple[str, str, str], ...]:
    """The terminal summary's general rows after the controller's headline: key, unit,
    title, in their `summary` order."""
    shown = sorted((m for m in METRICS if m.summary is not None), key=lambda m: m.summary)
    return tuple((m.key, m.unit, m.title) for m in shown)


def compute_metrics(
    run: RunResult, events: dict[str, Any], cls: type[Controller] | None = None
) -> dict[str, Any]:
    """The general metrics of docs/metrics.md for the run (METRICS), the controller's own
    (`cls`, its `metrics(run)`), and the `events` the engine counted on every tick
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
    frames = MetricInputs(run, cls, events.pop("robot_steps", None))
    if not run.alive.any():
        raise ValueError("no robot is alive at the end: there is nothing to measure")
    m: dict[str, Any] = {}
    measured = False
    for metric in METRICS:
        if metric.over == RUN:
            m[metric.key] = metric.value(frames)
        elif metric.over == ROBOTS and not measured:  # all of them, where the first is
            m |= _measures(frames, pairs="min_pair_distance" not in events)
            measured = True
    liars = ever_adversaries(run.scenario)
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
    """The ROBOTS metrics over the robots alive at the end (`run.alive`), and the
    controller's own (`cls`); {} when none is. `pairs`: with min_pair_distance from the
    frames (the engine's, counted on every tick, replaces it for the whole run)."""
    return _measures(MetricInputs(run, cls), pairs)


def _measures(frames: MetricInputs, pairs: bool) -> dict[str, Any]:
    if frames.alive.x.shape[1] == 0:
        return {}
    m = {
        metric.key: metric.value(frames)
        for metric in METRICS
        if metric.over == ROBOTS and (pairs or not metric.costly)
    }
    if frames.cls is not None:
        m |= controller_metrics(frames.cls, frames.run)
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
