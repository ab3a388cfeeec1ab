"""Which metrics a sweep's report shows (figures and table of means): the headline of the
controllers the cells run, then the general metrics the registry marks as plotted
(orchestrator/lab/metrics.py METRICS)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, NamedTuple

from fluidswarm.orchestrator.lab.layout import controller_entry
from fluidswarm.orchestrator.lab.metrics import BY_KEY, METRICS
from fluidswarm.orchestrator.lab.record import SCENARIO_TOML
from fluidswarm.orchestrator.lab.seed_statistics import metric_value
from fluidswarm.orchestrator.lab.sweep_runs import Run


class Plotted(NamedTuple):
    """A plotted metric: its key in metrics.json, its unit, what it means (a
    controller's `headline` entry, or one of GENERAL) and whether it is a whole number
    (None: not declared, judged from the runs' values)."""

    key: str
    unit: str = ""
    meaning: str = ""
    count: bool | None = None


GENERAL = tuple(
    Plotted(m.key, m.unit, m.title, m.count)
    for m in sorted((m for m in METRICS if m.plotted is not None), key=lambda m: m.plotted)
)
"""The general metrics of every run (lab/metrics.py METRICS, `plotted`) plotted and
tabulated after the controller's headline; one that is null in every run (polarisation
where no robot moves) is left out."""


def controllers(out: Path, sweep: dict[str, Any], runs: list[Run]) -> list[dict[str, Any]]:
    """The controllers the sweep's cells run (layout.controller_entry and "cells", the
    number of cells running it), as sweep.json lists them; for a sweep.json from before
    they were recorded, the controller of the first complete cell's scenario.toml (all
    its cells ran the same one then). Empty if it cannot be found."""
    if "controllers" in sweep:
        return list(sweep["controllers"])
    for r in runs:
        if r.complete:
            from fluidswarm.orchestrator import loading  # the controller classes

            try:
                cls = loading.controller_of(loading.load(out / r.name / SCENARIO_TOML))
            except (ValueError, OSError):  # ScenarioError, ControllerLoadError
                return []
            return [controller_entry(cls) | {"cells": len(runs)}]
    return []


def plotted(runs: list[Run], found: list[dict[str, Any]]) -> list[Plotted]:
    """What the figures and the table of means show: the headline metrics of the
    controllers `found` (several when the controller is swept: each key once, in order),
    then the GENERAL metrics that are not among them and not null in every complete run."""
    metrics: dict[str, Plotted] = {}
    for c in found:
        for key, unit, meaning in c["headline"]:
            declared = BY_KEY[key].count if key in BY_KEY else None
            metrics.setdefault(key, Plotted(key, unit, meaning, declared))
    done = [r for r in runs if r.complete]
    for m in GENERAL:
        if m.key not in metrics and any(metric_value(r, m.key) is not None for r in done):
            metrics[m.key] = m
    return list(metrics.values())
