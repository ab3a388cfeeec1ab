"""Stand-ins for the engine tests: a field that needs no solve, small scenarios, and the
metrics of a hand-made trajectory."""

from __future__ import annotations

from typing import Any

import numpy as np

from fluidswarm.agent.controllers.sph import Sph
from fluidswarm.common.runresult import RunResult
from fluidswarm.orchestrator.lab.metrics import compute_metrics

SQUARE_16 = {
    "name": "t",
    "seed": 5,
    "domain": {"outer": [[0, 0], [30, 0], [30, 30], [0, 30]]},
    "pattern": {"kind": "circle", "center": [20, 15], "radius": 3.0},
    "swarm": {
        "count": 16,
        "start": {"kind": "grid", "origin": [4, 13], "rows": 4, "cols": 4, "spacing": 1.0},
    },
    # The stand-in fields below answer point queries only: no sampler grid to tile.
    "field": {"query": "point"},
}
"""16 robots (4 x 4, 1 m apart) west of a circle in an empty 30 m square; no [time]."""

SMALL_FLOCK = {
    "swarm.count": 16,
    "swarm.start.rows": 4,
    "swarm.start.cols": 4,
    "time.duration": 30,
    "controller.params.goal_x": 20.0,
    "controller.params.goal_y": 15.0,
}
"""Overrides of flocking_obstacles: 16 robots, 30 s, a goal beside them."""


class Toward:
    """A stand-in field: unit vectors toward a point (elementwise, like fieldsvc's)."""

    def __init__(self, target: tuple[float, float]) -> None:
        self.target = np.array(target)

    def direction(self, xy: np.ndarray) -> np.ndarray:
        d = self.target - xy
        n = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1])
        return d / np.maximum(n, 1e-12)[:, None]


def metrics_of(scn: Any, t: Any, x: Any, v: Any, events: dict[str, Any] | None = None) -> dict:
    """The metrics of a run of the sph controller with trajectory t (T,), x, v (T, N, 2);
    `events` as the engine counts them, alive_at_end among them (default: all alive)."""
    events = dict(events or {})
    alive = np.asarray(events.pop("alive_at_end", np.ones(np.shape(x)[1], bool)), bool)
    run = RunResult(scn, np.arange(len(t)), np.asarray(t, float), np.asarray(x, float),
                    np.asarray(v, float), {}, alive)  # fmt: skip
    return compute_metrics(run, events, Sph)
