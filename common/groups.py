"""Which robots each `[[controller.groups]]` entry takes (docs/scenarios.md).

A group names its robots (`slots`) or a number of them (`count`): those are picked by
keyed draws (seed, "groups/pick", group index, slot) among the slots that no group names,
in the groups' order, so the same seed gives the same robots in every engine and a
sweep over `count` keeps the robots it picked at a smaller count (the lowest draws
first). Every other robot runs the run's own controller.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from fluidswarm.common import streams
from fluidswarm.common.faults import Schedule

if TYPE_CHECKING:
    from fluidswarm.common.scenario import Scenario

BASE = -1
"""The group index of a robot that runs the run's own controller."""


def members(scn: Scenario) -> list[tuple[int, ...]]:
    """The slots of each group, ascending, in the order of [[controller.groups]]."""
    groups, n = scn.controller.groups, scn.swarm.count
    named = {s for g in groups for s in g.slots}
    free = np.array(sorted(set(range(n)) - named), dtype=np.int64)
    out: list[tuple[int, ...]] = []
    for i, g in enumerate(groups):
        if g.count is None:
            out.append(tuple(sorted(g.slots)))
            continue
        draws = streams.uniform(scn.seed, "groups/pick", i, free, 0)
        chosen = free[np.argsort(draws, kind="stable")[: g.count]]
        out.append(tuple(sorted(chosen.tolist())))
        free = np.setdiff1d(free, chosen)
    return out


def group_of(scn: Scenario) -> list[int]:
    """Each slot's group index (BASE: the run's own controller)."""
    out = [BASE] * scn.swarm.count
    for i, slots in enumerate(members(scn)):
        for s in slots:
            out[s] = i
    return out


def adversaries(scn: Scenario) -> np.ndarray:
    """(N,) bool: the robots of the [[controller.groups]] entries that are adversaries
    (`adversary`, resolved by a run)."""
    out = np.zeros(scn.swarm.count, bool)
    for g, slots in zip(scn.controller.groups, members(scn), strict=True):
        if g.adversary:
            out[list(slots)] = True
    return out


def ever_adversaries(scn: Scenario) -> np.ndarray:
    """(N,) bool: the robots that lie at some time of the run: the adversaries of the
    [[controller.groups]] entries and every robot a compromise fault switches. The
    honest robots of a run's metrics are the others (docs/metrics.md)."""
    out = adversaries(scn)
    if any(f.kind == "compromise" for f in scn.faults):
        for e in Schedule.from_scenario(scn).events:
            if e.kind == "compromise":
                out[list(e.robots)] = True
    return out


def label(c: object) -> str:
    """How the record names the controller a group or a compromise fault `c` runs: its
    `use`, its file's name, or "the run's"."""
    use, file = getattr(c, "use", None), getattr(c, "file", None)
    return use or (file.rpartition("/")[2] if file else "the run's")
