"""Real-time robot processes: the `Robots` of an emulation whose physics never waits.

The same processes as lock-step (orchestrator.emulation.launch: router, field service,
one process per robot), admitted in "realtime" mode; the engine runs on the wall clock
(orchestrator.sim.clock.WallClock: tick k starts at t0 + k dt / time_scale). Per tick it
1. publishes every robot's state_k (sensed x, v; true x for the radio layer) with
   congestion control DROP (Fleet.publish_newest);
2. takes every control that has arrived (the newest per robot wins);
3. records the frame and integrates with the newest control of each robot, held since it
   arrived (zero-order hold; zero before a robot's first control).
It counts the age of the controls used (tick minus the tick of the state each control
was computed from); the clock counts overruns.

Robot failures: `kill` faults and `[failure]` kill the robot processes at their tick
(SIGKILL), and a robot whose liveliness token stays away REJOIN_GRACE_S (a crash) is
dead too; a dead robot's motors stop (u = 0, v = 0 from then on: it stays where it
died) and its late controls are ignored. The other fault kinds (restart, freeze, field
outage, channel zones, partitions) need the lock-step and are refused at start
(`check_faults`).

The per-link radio ledger of lock-step cannot be kept here: each robot's radio layer
decides alone, on the wall clock, so the ledger carries the counts the robots report.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from fluidswarm.common import messages
from fluidswarm.common.scenario import Scenario, ScenarioError
from fluidswarm.orchestrator.emulation.fleet import Fleet
from fluidswarm.orchestrator.sim.engine import Thought, TickView

POLL_S = 1.0
"""How often (wall s) the physics loop checks the children and the robots' tokens."""
AGE_BINS = 256
"""Control ages (ticks) are histogrammed; the last bin holds every older age."""


def check_faults(scn: Scenario, time_scale: float) -> None:
    """ScenarioError for what real time cannot do: a bad time scale, or faults other
    than kills."""
    if not (time_scale > 0.0 and np.isfinite(time_scale)):
        raise ScenarioError(f"--time-scale must be a finite number > 0, got {time_scale}")
    other = sorted({f.kind for f in scn.faults} - {"kill"})
    if other:
        raise ScenarioError(
            f"real-time mode applies kill faults and [failure] only, not {', '.join(other)}: "
            "use lock-step for those"
        )


class RealtimeRobots:
    """`Robots` on their own loops: think publishes the states and holds the newest
    control of each robot (zero-order hold)."""

    radio = None  # no per-link ledger: each robot's radio layer decides on its own clock

    def __init__(self, scn: Scenario, fleet: Fleet, clock: Any = time.monotonic) -> None:
        n = self.n = fleet.n
        self.fleet = fleet
        self.clock = clock
        self.period = scn.time.dt / fleet.time_scale  # wall s per tick
        self.u = np.zeros((n, 2))
        self.rho = np.full(n, scn.sph.rho0)
        self.alive = np.ones(n, bool)
        self.loop = np.full(n, -1, np.int64)  # robot loop of the held control
        self.state_tick = np.full(n, -1, np.int64)  # state tick it was computed from
        self.controls = np.zeros(n, np.int64)
        self.counts = np.zeros((n, len(messages.REALTIME_COUNTS)), np.int64)
        self.superseded = 0  # controls older than the one already held
        self.ages = np.zeros(AGE_BINS, np.int64)
        self.zero_held = 0  # robot-ticks integrated before the robot's first control
        self._next_poll = -math.inf  # the first tick polls

    def notice(self, tick: int, alive: np.ndarray) -> tuple[list[int], list[int]]:
        """Every POLL_S: robots whose token has been away REJOIN_GRACE_S (or whose
        process of ours has exited) died; tokens that came back."""
        if self.clock() < self._next_poll:
            return [], []
        self._next_poll = self.clock() + POLL_S
        self.fleet.poll()
        return self.fleet.dead(alive), self.fleet.take_rejoined()

    def kill(self, slots: np.ndarray) -> None:
        for slot in slots:
            self.fleet.kill(int(slot))
        self._stopped(slots)

    def _stopped(self, slots: Any) -> None:
        self.alive[slots] = False
        self.u[slots] = 0.0

    def restart(self, slots: np.ndarray, x: np.ndarray) -> np.ndarray:
        raise ScenarioError("real-time mode cannot restart robots")  # check_faults refuses

    def set_outage(self, down: bool) -> None:
        raise ScenarioError("real-time mode has no field outages")  # check_faults refuses

    def _take(self) -> None:
        for c in self.fleet.take_newest():
            i = c.slot
            if not self.alive[i]:
                continue  # sent before it died: its motors have stopped
            self.controls[i] += 1
            if c.loop <= self.loop[i]:
                self.superseded += 1
                continue
            self.loop[i] = c.loop
            self.state_tick[i] = c.state_tick
            self.u[i] = c.u
            self.rho[i] = c.rho
            self.counts[i] = [c.counts[k] for k in messages.REALTIME_COUNTS]

    def _account(self, tick: int) -> None:
        """The ages of the controls held at `tick`."""
        held = self.state_tick >= 0
        self.zero_held += int(self.n - held.sum())
        age = np.minimum(tick - self.state_tick[held], AGE_BINS - 1)
        self.ages += np.bincount(np.maximum(age, 0), minlength=AGE_BINS)

    def think(self, view: TickView) -> Thought:
        self._stopped(~view.active)  # died since (noticed by the engine): motors stop
        self.fleet.publish_newest(view.tick, view.x, view.v, view.true_x)
        return self.final_rho(view)

    def final_rho(self, view: TickView) -> Thought:
        self._take()
        self._account(view.tick)
        ones = np.ones(self.n, bool)
        return Thought(self.u.copy(), self.rho.copy(), ones, ~ones)

    def ledger(self) -> dict[str, Any]:
        """The run's real-time ledger: schedule, control ages, the robots' counts."""
        per_robot = dict(zip(messages.REALTIME_COUNTS, self.counts.T.tolist(), strict=True))
        totals = {k: int(sum(v)) for k, v in per_robot.items()}
        in_range = totals["received"] - totals["out_of_range"] - totals["reordered"]
        totals["loss_fraction"] = totals["lost"] / in_range if in_range else None
        return {
            "mode": "realtime",
            "control_age": self._age_summary(),
            "robots": {
                "controls": self.controls.tolist(),
                "loops": (self.loop + 1).tolist(),
                **per_robot,
            },
            "totals": totals,
            "departed": sorted(self.fleet.gone),
            "messages": {
                "controls_ok": self.fleet.counts.ok,
                "controls_malformed": self.fleet.counts.malformed,
                "controls_superseded": self.superseded,
                "controls_refused": sum(self.fleet.counts.refused.values()),
                "robots_controls_refused": self.fleet.counts.refused_by_slot(self.n),
                "last_error": self.fleet.counts.last_error,
            },
            "definitions": (
                "schedule: tick k is due at t0 + k period (period = dt / time_scale wall "
                "s); overruns = ticks that ended after the next tick was due; max_lag_ms = "
                "the latest a tick started after it was due. control_age: per robot and "
                "tick, the tick minus the tick of the state the held control was computed "
                "from (ticks; ms = wall ms); zero_held = robot-ticks before a robot's first "
                "control (u = 0). departed: robots whose liveliness token vanished (their "
                "last control stays held). messages.controls_refused: well-formed controls "
                "without their slot's secret, never held (per slot: robots_controls_refused). "
                "robots: controls received, loops done (newest control), "
                "and each robot's own counts (agent/realtime.py RADIO_COUNTS) as of its "
                "newest control; totals.loss_fraction = lost / (received - out_of_range - "
                "reordered)."
            ),
        }

    def _age_summary(self) -> dict[str, Any]:
        total = int(self.ages.sum())
        summary: dict[str, Any] = {"samples": total, "zero_held": self.zero_held}
        if not total:
            return summary
        bins = np.arange(AGE_BINS)
        cdf = np.cumsum(self.ages) / total
        ticks = {
            "mean": float((bins * self.ages).sum() / total),
            "p50": int(np.searchsorted(cdf, 0.5)),
            "p95": int(np.searchsorted(cdf, 0.95)),
            "max": int(bins[self.ages > 0].max()),
        }
        summary["ticks"] = ticks
        summary["ms"] = {k: v * self.period * 1e3 for k, v in ticks.items()}
        summary["histogram"] = self.ages[: ticks["max"] + 1].tolist()
        return summary
