"""Statistics over a sweep's runs: a run's metric as a number, the mean over seeds with
its Student-t confidence interval, whether a metric is a whole number."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy import stats

from fluidswarm.orchestrator.lab.sweep_runs import Run

CONFIDENCE = 0.95  # of the intervals the figures and the table of means show


def mean_ci(values: list[float], confidence: float = CONFIDENCE) -> tuple[float, float, int]:
    """Mean, half-width of the Student-t confidence interval of the mean, and n, over
    the finite values; the half-width is NaN with fewer than two (no spread to use)."""
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    n = len(v)
    if n == 0:
        return math.nan, math.nan, 0
    mean = float(v.mean())
    if n < 2:
        return mean, math.nan, 1
    t = float(stats.t.ppf(0.5 + confidence / 2.0, n - 1))
    return mean, t * float(v.std(ddof=1)) / math.sqrt(n), n


def number(value: Any) -> float | None:
    """An int or float as a float; None for anything else (booleans included)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    return float(value)


def metric_value(run: Run, key: str) -> float | None:
    """A run's metric as a number; true/false as 1/0 (its mean: the share of runs)."""
    value = None if run.metrics is None else run.metrics.get(key)
    return float(value) if isinstance(value, bool) else number(value)


def is_count(runs: list[Run], key: str) -> bool:
    """Whether the metric is a whole number in every run that has it (an integer axis)."""
    values = [r.metrics.get(key) for r in runs if r.metrics is not None]
    values = [v for v in values if v is not None]
    return bool(values) and all(type(v) is int for v in values)
