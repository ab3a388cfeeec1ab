"""What each robot was at each recorded frame: in band, off band, dead or frozen.

From the record alone: the frames (orchestrator.lab.record), the ledger's fault events
(kills, crashes noticed, restarts, rejoins) and the scenario's fault schedule (freezes).
The figures colour robots by it and `fluidswarm render --csv` writes it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from fluidswarm.common.faults import Schedule
from fluidswarm.common.scenario import Scenario
from fluidswarm.orchestrator.lab.metrics import in_band

IN_BAND, OFF_BAND, DEAD, FROZEN = 0, 1, 2, 3
NAMES = ("in_band", "off_band", "dead", "frozen")
DIES = ("kill", "died")
"""Fault-log kinds after which a robot is dead (docs/metrics.md, the ledger's faults)."""
COMES_BACK = ("restart", "rejoined")


def robot_states(
    scn: Scenario, ledger: dict[str, Any] | None, tick: np.ndarray, x: np.ndarray
) -> np.ndarray:
    """States (T, N) int8 of the frames at `tick` (T,) with positions x (T, N, 2)."""
    n = x.shape[1]
    state = np.where(in_band(scn, x), IN_BAND, OFF_BAND).astype(np.int8)
    events = sorted(((ledger or {}).get("faults") or {}).get("events", []), key=lambda e: e["tick"])
    dead = np.zeros(n, bool)
    order = np.argsort(tick, kind="stable")
    at = 0
    schedule = Schedule.from_scenario(scn)
    for f in order.tolist():
        while at < len(events) and events[at]["tick"] <= tick[f]:
            e = events[at]
            robots = [r for r in e["robots"] if 0 <= r < n]
            if e["kind"] in DIES:
                dead[robots] = True
            elif e["kind"] in COMES_BACK:
                dead[robots] = False
            at += 1
        if not schedule.empty:
            state[f, schedule.frozen_at(int(tick[f]), n)] = FROZEN
        state[f, dead] = DEAD
    return state
