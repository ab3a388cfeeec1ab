"""Real-time robot processes: the `Robots` of an emulation whose physics never waits.

The same processes as lock-step (orchestrator.emulation.launch: router, field service,
one process per robot), admitted in "realtime" mode; the engine runs on the wall clock
(orchestrator.sim.clock.WallClock: tick k starts at t0 + k dt / time_scale). Per tick it
1. at a control step (every `control.period`), publishes every robot's state_k (sensed
   x, v; true x for the radio layer) with congestion control DROP
   (Fleet.publish_newest): each robot computes once per state, on its own;
2. takes every control that has arrived (the newest per robot wins);
3. records the frame and integrates with the newest control of each robot, held since it
   arrived (zero-order hold; zero before a robot's first control).
It counts the age of the controls used (tick minus the tick of the state each control
was computed from), and says whether the robots kept up (`keeping_up`: control age p95
at most 2 periods, and at most 5% of the states skipped by the robots); the clock counts
the physics' own overruns.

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
from fluidswarm.common.scenario import Scenario, ScenarioError, fault_kinds
from fluidswarm.orchestrator.emulation import steptimes
from fluidswarm.orchestrator.emulation.fleet import Fleet
from fluidswarm.orchestrator.sim.engine import Thought, TickView

POLL_S = 1.0
"""How often (wall s) the physics loop checks the children and the robots' tokens."""
AGE_BINS = 1024
"""Control ages (ticks) are histogrammed; the last bin holds every older age."""
KEEP_UP_AGE = 2.0
"""Robots keep up while the control age p95 is at most this many control periods: a
control computed from the state of a step and held until the next one is at most one
period plus the robot's reaction time old."""
AUTO_SCALES = (0.1, 0.2, 0.3, 0.5, 0.7, 1.0, 1.5, 2.0, 3.0, 5.0)
"""The time scales `--time-scale auto` tries, in this order, up to its maximum (1 for
`auto`, MAX for `auto:MAX`, which is tried last if it is not one of these)."""
AUTO_MAX = 1.0
READY_STEPS = 3
"""Before the first trial every robot computes this many control steps at the smallest
scale: its first fetches its field tile and meets its neighbours (the start's costs, not
the run's)."""
READY_S = 60.0
"""... waiting at most this long (wall s) for the slowest robot."""
SETTLE_S = 1.0
"""Wall seconds at the start of each trial that are not measured: the robots' backlog
from the previous scale drains, and the ring of states refills."""
WARMUP_S = 3.0
"""Wall seconds of each `--time-scale auto` trial that are measured."""
AUTO_AGE = 1.0
AUTO_SKIPPED = 0.01
"""A trial passes only with margin: control age p95 at most AUTO_AGE periods and at most
AUTO_SKIPPED of the states skipped (the run's verdict allows 2 and 5%). The trials run on
the frozen start state, where the robots do less than in the run (no new beacon cells,
no crowding into the band): measured on fig3 (docs/benchmarks.md), a trial at 1.0 with
p95 1.2 periods and 0.3% skipped was followed by a run at p95 4 and 8% skipped."""


def auto_scales(text: str) -> tuple[float, ...]:
    """The scales `--time-scale auto` or `auto:MAX` tries; ValueError naming the option
    for anything else, or a maximum below the smallest scale."""
    if text == "auto":
        top = AUTO_MAX
    elif text.startswith("auto:"):
        try:
            top = float(text[5:])
        except ValueError:
            raise ValueError(f"--time-scale {text}: MAX must be a number, e.g. auto:2") from None
        if not (top > 0.0 and math.isfinite(top)):
            raise ValueError(f"--time-scale {text}: MAX must be a finite number > 0")
    else:
        raise ValueError(f"--time-scale {text}: expected a number > 0, auto or auto:MAX")
    if top < AUTO_SCALES[0]:
        raise ValueError(
            f"--time-scale {text}: the maximum {top:g} is below the smallest scale auto tries, "
            f"{AUTO_SCALES[0]:g}; give a time scale instead"
        )
    scales = tuple(s for s in AUTO_SCALES if s <= top)
    return scales if scales[-1] == top else (*scales, top)


KEEP_UP_SKIPPED = 0.05
"""... and while they skip at most this share of the states (a robot that computes
slower than the states come skips the older ones), and overrun their period in at
most this share of their control steps."""


def check_faults(scn: Scenario, time_scale: float) -> None:
    """ScenarioError for what real time cannot do: a bad time scale, or faults of a kind
    it does not apply (the kinds' `realtime`, common/scenario.py: kill and compromise)."""
    if not (time_scale > 0.0 and np.isfinite(time_scale)):
        raise ScenarioError(f"--time-scale must be a finite number > 0 or auto, got {time_scale}")
    applies = fault_kinds(realtime=True)
    other = sorted({f.kind for f in scn.faults} - set(applies))
    if other:
        raise ScenarioError(
            f"real-time mode applies {' and '.join(applies)} faults and [failure] only, not "
            f"{', '.join(other)}: "
            "use lock-step for those"
        )


def phases(n: int, steps: int, how: str = "spread") -> np.ndarray:
    """(n,) int: the tick of the control period (0 .. steps - 1) at which each robot gets
    its states. "spread": slot i at floor(i steps / n), so the robots' control steps
    fall evenly over the period, as real robots' unsynchronised clocks do, instead of
    all waking together on one tick (docs/architecture.md, "Real-time mode");
    "together": every robot at 0 (all states at once, as before)."""
    if how == "together" or steps == 1:
        return np.zeros(n, np.int64)
    return (np.arange(n) * steps) // n


class RealtimeRobots:
    """`Robots` on their own loops: think publishes the states and holds the newest
    control of each robot (zero-order hold)."""

    radio = None  # no per-link ledger: each robot's radio layer decides on its own clock
    period = 1  # the physics takes the newest controls every tick

    def __init__(
        self,
        scn: Scenario,
        fleet: Fleet,
        clock: Any = time.monotonic,
        sleep: Any = time.sleep,
        fields: Any = None,
    ) -> None:
        """fields: the run's FieldSet (None without the field): which version each state
        names, by the world's tick."""
        n = self.n = fleet.n
        self.fleet = fleet
        self.fields = fields
        self.clock = clock
        self.sleep = sleep
        self.dt = scn.time.dt
        self.tick0 = 0  # the robots' clock: state tick = tick0 + engine tick (warm-ups)
        self.steps = scn.period_ticks  # ticks between two states: the control period
        # Each robot's phase: the ticks k with k % steps == its phase are its states'.
        phase = phases(n, self.steps, scn.control.phases)
        self._due = [np.flatnonzero(phase == r).tolist() for r in range(self.steps)]
        self.tick_s = scn.time.dt / fleet.time_scale  # wall s per tick
        self.u = np.zeros((n, 2))
        self.telemetry = np.full((n, fleet.m), np.nan)
        self.alive = np.ones(n, bool)
        self.loop = np.full(n, -1, np.int64)  # robot loop of the held control
        self.state_tick = np.full(n, -1, np.int64)  # state tick it was computed from
        self.controls = np.zeros(n, np.int64)
        self.counts = np.zeros((n, len(messages.REALTIME_COUNTS)), np.int64)
        self.superseded = 0  # controls older than the one already held
        self.ages = np.zeros(AGE_BINS, np.int64)
        self.zero_held = 0  # robot-ticks integrated before the robot's first control
        self._next_poll = -math.inf  # the first tick polls
        self._skipped_before = 0  # states the robots skipped in warm-ups
        self._overruns_before = 0  # and their overruns then
        self.times = steptimes.from_env()  # off unless FLUIDSWARM_PROFILE names a file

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

    def restart(self, slots: np.ndarray, x: np.ndarray, tick: int) -> np.ndarray:
        raise ScenarioError("real-time mode cannot restart robots")  # check_faults refuses

    def switch(self, slots: np.ndarray, tick: int, fault: int) -> None:
        """A switch before each of their states from the next one on (agent/switching.py)."""
        self.fleet.switch(slots, fault, self.tick0 + tick)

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
            self.times.taken(i, c.state_tick)
            self.u[i] = c.u
            self.telemetry[i] = c.telemetry
            self.counts[i] = [c.counts[k] for k in messages.REALTIME_COUNTS]

    def _account(self, tick: int) -> None:
        """The ages of the controls held at `tick` by the robots alive (a dead robot's
        motors stopped: its last control is not held)."""
        held = (self.state_tick >= 0) & self.alive
        self.zero_held += int(self.alive.sum() - held.sum())
        age = np.minimum(self.tick0 + tick - self.state_tick[held], AGE_BINS - 1)
        self.ages += np.bincount(np.maximum(age, 0), minlength=AGE_BINS)

    def think(self, view: TickView) -> Thought:
        self._stopped(~view.active)  # died since (noticed by the engine): motors stop
        due = self._due[view.tick % self.steps]
        if due:
            tick = self.tick0 + view.tick
            version = self.fields.version_at(view.tick) if self.fields is not None else 0
            self.times.publishing()
            self.fleet.publish_newest(tick, view.x, view.v, view.true_x, view.bodies, version, due)
            self.times.published(tick)
        self._take()
        self._account(view.tick)
        ones = np.ones(self.n, bool)
        return Thought(self.u.copy(), self.telemetry.copy(), ones, ~ones)

    def ledger(self) -> dict[str, Any]:
        """The run's real-time ledger: schedule, control ages, the robots' counts."""
        per_robot = dict(zip(messages.REALTIME_COUNTS, self.counts.T.tolist(), strict=True))
        totals = {k: int(sum(v)) for k, v in per_robot.items()}
        in_range = totals["received"] - totals["out_of_range"] - totals["reordered"]
        totals["loss_fraction"] = totals["lost"] / in_range if in_range else None
        ages = self._age_summary()
        self.times.write()  # the run is over: its timing, if asked for, goes out now
        return {
            "mode": "realtime",
            "control_age": ages,
            "keeping_up": self.keeping_up(ages, totals),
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
                "switches_refused": totals["switches_refused"],
                "robots_switches_refused": per_robot["switches_refused"],
                "last_error": self.fleet.counts.last_error,
            },
            "definitions": (
                "schedule: tick k is due at t0 + k period (period = dt / time_scale wall "
                "s); overruns = ticks that ended after the next tick was due; max_lag_ms = "
                "the latest a tick started after it was due. control_age: per robot and "
                "tick, the tick minus the tick of the state the held control was computed "
                "from (ticks; ms = wall ms; periods = control periods); zero_held = "
                "robot-ticks before a robot's first control (u = 0). keeping_up: ok when "
                "control age p95 <= 2 control periods, the robots skipped at most 5% of "
                "their states and overran their period in at most 5% of their steps; else "
                "reason says which. departed: robots whose liveliness "
                "token vanished (their last control stays held). messages.controls_refused: "
                "well-formed controls without their slot's secret, never held (per slot: "
                "robots_controls_refused). robots: controls received, loops done (newest "
                "control), "
                "and each robot's own counts (agent/realtime.py RADIO_COUNTS) as of its "
                "newest control; totals.loss_fraction = lost / (received - out_of_range - "
                "reordered)."
            ),
        }

    def set_time_scale(self, time_scale: float) -> None:
        self.tick_s = self.dt / time_scale

    def calibrate(self, x0: np.ndarray, log: Any, scales: tuple[float, ...] = ()) -> float:
        """`--time-scale auto`: once every robot has computed READY_STEPS control steps
        (its field tile fetched, its neighbours heard), the robots run at increasing time
        scales (`scales`, default auto's up to 1) on the start state, the world frozen
        (nothing integrates, their controls are dropped), SETTLE_S wall seconds unmeasured
        and then WARMUP_S measured each; the largest scale at which they keep up (the
        first at which they do not ends the search). The log says what each measured.
        The counts start afresh after it; the robots keep what they heard."""
        scales = scales or auto_scales("auto")
        self._ready(scales[0], x0, log)
        best = None
        for scale in scales:
            verdict = self._trial(scale, x0)
            p95 = verdict["control_age_p95_periods"]
            if verdict["ok"] and (
                p95 > AUTO_AGE or verdict["skipped_states_fraction"] > AUTO_SKIPPED
            ):
                verdict["ok"] = False
                verdict["reason"] = (
                    f"no margin: control age p95 {p95} periods > {AUTO_AGE:g} or skipped "
                    f"states {verdict['skipped_states_fraction']:.1%} > {AUTO_SKIPPED:.0%}"
                )
            log(
                f"realtime: warm-up at time scale {scale:g}: "
                + ("keeps up" if verdict["ok"] else f"falls behind ({verdict['reason']})")
                + f"; measured control age p95 {verdict['control_age_p95_periods']} periods, "
                f"skipped states {verdict['skipped_states_fraction']:.1%}, robot overruns "
                f"{verdict['robot_overruns_fraction']:.1%} of their steps"
            )
            if not verdict["ok"]:
                break
            best = scale
        self._fresh()
        if best is None:
            raise ScenarioError(
                f"--time-scale auto: the robots keep up at no time scale, not even "
                f"{scales[0]:g} (see the run log)"
            )
        self.set_time_scale(best)
        return best

    def _ready(self, scale: float, x0: np.ndarray, log: Any) -> None:
        """Run the frozen world at `scale` until every robot has computed READY_STEPS
        controls (at most READY_S)."""
        self._fresh()
        start = self.clock()
        self._frozen(scale, x0, READY_S, lambda: bool((self.controls >= READY_STEPS).all()))
        slow = np.flatnonzero(self.controls < READY_STEPS).tolist()
        waited = self.clock() - start
        if slow:
            log(
                f"realtime: warm-up: robots {slow[:10]}{'...' if len(slow) > 10 else ''} had "
                f"not computed {READY_STEPS} steps after {waited:.1f} s; trying the scales"
            )
        else:
            log(
                f"realtime: warm-up: every robot computed {READY_STEPS} steps (tile and "
                f"neighbours) after {waited:.1f} s"
            )

    def _frozen(self, scale: float, x0: np.ndarray, seconds: float, done: Any = None) -> None:
        """The frozen world at `scale` for `seconds` wall s (or until `done()`), its
        states at the robots' phases."""
        self.set_time_scale(scale)
        v0 = np.zeros_like(x0)
        start = self.clock()
        k = 0
        # Whole control periods only: every robot gets one state in each, so none sees a
        # gap (a skipped state) where one call ends and the next begins.
        while ((now := self.clock()) < start + seconds or k % self.steps) and not (
            done and k and k % self.steps == 0 and done()
        ):
            due_at = start + k * self.tick_s
            if now < due_at:
                self.sleep(due_at - now)
            due = self._due[k % self.steps]
            if due:
                self.fleet.publish_newest(self.tick0 + k, x0, v0, x0, slots=due)
            self._take()
            self._account(k)
            k += 1
        self.tick0 += -(-k // self.steps) * self.steps  # the next states are newer

    def _trial(self, scale: float, x0: np.ndarray) -> dict[str, Any]:
        """The frozen world at `scale`: SETTLE_S unmeasured, then WARMUP_S measured; the
        keeping_up verdict of the measured part."""
        self._frozen(scale, x0, SETTLE_S)
        self._fresh()
        self._frozen(scale, x0, WARMUP_S)
        totals = dict.fromkeys(("skipped_states", "overruns"), 0)
        for key in totals:
            totals[key] = int(self.counts[:, messages.REALTIME_COUNTS.index(key)].sum())
        return self.keeping_up(self._age_summary(), totals)

    def _fresh(self) -> None:
        """Forget the controls held and the ages counted (the robots' own counts stay)."""
        self.u[:] = 0.0
        self.state_tick[:] = -1
        self.ages[:] = 0
        self.zero_held = 0
        self.controls[:] = 0
        self.superseded = 0
        counts = dict(zip(messages.REALTIME_COUNTS, self.counts.sum(axis=0).tolist(), strict=True))
        self._skipped_before = counts["skipped_states"]
        self._overruns_before = counts["overruns"]

    def keeping_up(self, ages: dict[str, Any], totals: dict[str, Any]) -> dict[str, Any]:
        """Whether the robots kept up with the world, and the figures that say so."""
        skipped_states = totals["skipped_states"] - self._skipped_before  # since the warm-up
        states = skipped_states + int(self.controls.sum())
        skipped = skipped_states / states if states else 0.0
        p95 = ages.get("periods", {}).get("p95")
        problems = []
        if p95 is None:
            problems.append("no control ever arrived")
        elif p95 > KEEP_UP_AGE:
            problems.append(
                f"control age p95 {p95:.2f} control periods "
                f"({ages['ms']['p95']:.0f} ms, {ages['ticks']['p95']} ticks) > {KEEP_UP_AGE:g}"
            )
        if skipped > KEEP_UP_SKIPPED:
            problems.append(f"the robots skipped {skipped:.0%} of their states")
        steps = int(self.controls.sum())
        overran = (totals["overruns"] - self._overruns_before) / steps if steps else 0.0
        if overran > KEEP_UP_SKIPPED:
            problems.append(f"{overran:.0%} of the robots' control steps overran their period")
        return {
            "ok": not problems,
            "control_age_p95_periods": p95,
            "skipped_states_fraction": skipped,
            "robot_overruns": totals["overruns"],
            "robot_overruns_fraction": overran,
            "reason": "; ".join(problems),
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
        summary["ms"] = {k: v * self.tick_s * 1e3 for k, v in ticks.items()}
        summary["periods"] = {k: v / self.steps for k, v in ticks.items()}
        summary["histogram"] = self.ages[: ticks["max"] + 1].tolist()
        return summary
