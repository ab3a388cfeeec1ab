"""The real-time multi-process driver (`run --engine processes --realtime`).

The same processes as lock-step (orchestrator.emulation.fleet_launched: router, field
service, one process per robot), admitted in "realtime" mode; then the physics runs on
its own wall-clock schedule and never waits for a robot: tick k starts at
t0 + k dt / time_scale (time_scale: simulated seconds per wall second). Per tick it
1. publishes every robot's state_k (sensed = true x, v; true x for the radio layer) with
   congestion control DROP: only the newest state matters, and a blocked put would stall
   the physics clock (and possibly the router, zenoh issue #1876) for every robot because
   of one slow link; a dropped state is superseded one period later;
2. takes every control that has arrived (the newest per robot wins);
3. records the frame and integrates with the newest control of each robot, held since it
   arrived (zero-order hold; zero before a robot's first control).
It counts overruns (ticks that ended after the next tick was due: the physics fell
behind its schedule, then catches up by running ticks back to back) and the age of the
controls used (tick minus the tick of the state each control was computed from).

Robot failures: `kill` faults and `[failure]` kill the robot processes at their tick
(SIGKILL), and a robot whose liveliness token stays away REJOIN_GRACE_S (a crash) is
dead too; a dead robot's motors stop (u = 0, v = 0 from then on: it stays where it
died) and its late controls are ignored. The other fault kinds (restart, freeze, field
outage, channel zones, partitions) need the lock-step and are refused at start.

The per-link radio ledger of lock-step cannot be kept here: each robot's radio layer
decides alone, on the wall clock, so the ledger carries the counts the robots report.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from fluidswarm.common import messages, wire
from fluidswarm.common.faults import ChannelState, Schedule
from fluidswarm.common.scenario import Scenario, ScenarioError
from fluidswarm.orchestrator.emulation.fleet import JOIN_TIMEOUT_S, Fleet
from fluidswarm.orchestrator.emulation.launch import fleet_launched
from fluidswarm.orchestrator.sim.engine import (
    SKIN_H,
    DirectionField,
    FaultLog,
    FrameSink,
    RunSummary,
)
from fluidswarm.orchestrator.sim.physics import World
from fluidswarm.orchestrator.sim.proximity import PairList
from fluidswarm.orchestrator.sim.sensing import sense

DEFAULT_TIME_SCALE = 0.1
"""Simulated seconds per wall second. With dt = 0.01 s: a 100 ms loop, which 81 robot
processes on 2 cores keep (a robot iteration costs ~2 ms of CPU, most of it zenoh and
the kernel); at 0.15 they saturate the machine (docs/architecture.md, "Real-time mode")."""
CONTROL_RING = 1 << 14
"""Controls the orchestrator's ring keeps between two ticks (at most one per robot and
state are sent, so it only overflows, dropping the oldest, after a long stall)."""
POLL_S = 1.0
"""How often (wall s) the physics loop checks the children and the robots' tokens."""
AGE_BINS = 256
"""Control ages (ticks) are histogrammed; the last bin holds every older age."""
DROP = {
    "congestion_control": zenoh.CongestionControl.DROP,
    "reliability": zenoh.Reliability.RELIABLE,
    "express": True,
}
"""Publisher options of the real-time states: drop rather than block, do not batch."""


class RealtimeFleet(Fleet):
    """A Fleet whose states go out with DROP and whose controls are taken as they come.
    The stop message still goes out on Fleet's blocking publishers: it must arrive.

    Once the robots are admitted, controls come through a RingChannel drained with
    try_recv instead of Fleet's Python callback: this process is the router, and a zenoh
    thread that calls into Python waits for the GIL (up to the 5 ms switch interval while
    the physics loop runs), stalling the routing of every robot's messages."""

    def __init__(
        self,
        session: zenoh.Session,
        run: str,
        scn: Scenario,
        check: Callable[[], None],
        time_scale: float = DEFAULT_TIME_SCALE,
    ) -> None:
        super().__init__(session, run, scn, check)
        self.time_scale = time_scale
        net = scn.network
        # The channel every state carries (lock-step's radio reads it; a real-time robot
        # takes its channel from the scenario: no channel faults in real time yet).
        self.channel = ChannelState(net.loss, net.latency, net.jitter)
        self._newest = [
            session.declare_publisher(wire.state_key(run, i), **DROP) for i in range(self.n)
        ]

    def admit(
        self, timeout: float = JOIN_TIMEOUT_S, mode: str = "realtime", time_scale: float = 1.0
    ) -> list[str]:
        zids = super().admit(timeout=timeout, mode=mode, time_scale=time_scale)
        # The ring first, then the callback goes: no control falls between the two.
        self._ring = self.session.declare_subscriber(
            wire.control_pattern(self.run), zenoh.handlers.RingChannel(CONTROL_RING)
        )
        self._controls.undeclare()
        return zids

    def publish(self, tick: int, x: np.ndarray, v: np.ndarray, true_x: np.ndarray) -> None:
        """state_tick of every robot: sensed x, v and true x, each (n, 2)."""
        for i, pub in enumerate(self._newest):
            # heard_x (lock-step's position at tick - 1) is not read by a real-time robot.
            t = true_x[i]
            pub.put(messages.encode_state(tick, x[i], v[i], t, heard_x=t, channel=self.channel))

    def poll(self) -> None:
        """EmulationError if a child that must live died (the field service); note the
        robots whose liveliness token vanished (in `gone`)."""
        self.check()
        self._notice_departures()

    def take(self) -> list[messages.RealtimeControl]:
        """Every well-formed control with its slot's secret that has arrived (malformed and
        refused ones are counted)."""
        out = []
        while (sample := self._ring.handler.try_recv()) is not None:
            try:
                c = messages.decode_realtime_control(sample.payload.to_bytes())
                if c.slot >= self.n:
                    raise wire.MalformedMessage(f"slot {c.slot} out of range")
            except wire.MalformedMessage as err:
                self.counts.count_malformed(err)
                continue
            if not self.authentic(c.slot, c.secret):
                continue  # not the slot's robot: never held, never counted as its control
            self.counts.count_ok()
            out.append(c)
        return out


class RealtimeEngine:
    """Physics on the wall clock with zero-order hold on the robots' latest controls.

    clock and sleep are injectable (seconds) for tests; the default is the monotonic clock.
    """

    def __init__(
        self,
        scn: Scenario,
        field: DirectionField,
        fleet: RealtimeFleet,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        del field  # the robots ask the field service; kept for the engines' signature
        self.scn = scn
        self.fleet = fleet
        self.clock = clock
        self.sleep = sleep
        self.time_scale = fleet.time_scale
        self.period = scn.time.dt / self.time_scale
        n = self.n = fleet.n
        self.world = World(scn, fleet.x0)
        self.pairs = PairList(scn.control.comm_range, SKIN_H * scn.sph.h)
        self.u = np.zeros((n, 2))
        self.rho = np.full(n, scn.sph.rho0)
        self.loop = np.full(n, -1, np.int64)  # robot loop of the held control
        self.state_tick = np.full(n, -1, np.int64)  # state tick it was computed from
        self.controls = np.zeros(n, np.int64)
        self.counts = np.zeros((n, len(messages.REALTIME_COUNTS)), np.int64)
        self.superseded = 0  # controls older than the one already held
        self.ages = np.zeros(AGE_BINS, np.int64)
        self.zero_held = 0  # robot-ticks integrated before the robot's first control
        self.overruns = 0
        self.max_lag = 0.0  # s a tick started after it was due, at most
        self.tick = 0
        self.poll_every = max(1, round(POLL_S / self.period))
        self.schedule = Schedule.from_scenario(scn)
        self.alive = np.ones(n, bool)
        self.faults = FaultLog(n)

    def _apply_faults(self, tick: int) -> None:
        """The scheduled kills of this tick (launched() lets no other kind through)."""
        for event in self.schedule.events_at(tick):
            robots = [r for r in event.robots if self.alive[r]]
            for slot in robots:
                self.fleet.kill(slot)
            self._stop(tick, "kill", robots)

    def _notice_deaths(self, tick: int) -> None:
        """Robots whose token has been away REJOIN_GRACE_S (or whose process of ours has
        exited) died; tokens that came back are logged."""
        self._stop(tick, "died", self.fleet.dead(self.alive))
        if back := self.fleet.take_rejoined():
            self.faults.log(tick, "rejoined", back)

    def _stop(self, tick: int, kind: str, robots: list[int]) -> None:
        """These robots are dead from `tick` on: their motors stop where they are."""
        if not robots:
            return
        self.alive[robots] = False
        self.u[robots] = 0.0
        self.world.v[robots] = 0.0
        self.faults.deaths[robots] += 1
        self.faults.log(tick, kind, robots)

    def sensed(self, tick: int) -> tuple[np.ndarray, np.ndarray]:
        """What the robots sense of their own state at `tick` (orchestrator.sim.sensing: the
        true state plus the scenario's keyed localisation noise, as in the other engines)."""
        return sense(self.scn.sensing, self.scn.seed, tick, self.world.x, self.world.v)

    def _take(self) -> None:
        for c in self.fleet.take():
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
        """Pairs for the collision log and the ages of the controls used at `tick`."""
        x = self.world.x
        pairs = self.pairs.update(x)
        d = x.take(pairs.i, axis=0) - x.take(pairs.j, axis=0)
        self.world.account_pairs(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1])
        held = self.state_tick >= 0
        self.zero_held += int(self.n - held.sum())
        age = np.minimum(tick - self.state_tick[held], AGE_BINS - 1)
        self.ages += np.bincount(np.maximum(age, 0), minlength=AGE_BINS)

    def _record(self, sink: FrameSink | None, tick: int) -> None:
        if sink is not None:
            sink.append(tick, tick * self.scn.time.dt, self.world.x, self.world.v, self.rho)

    def run(
        self,
        ticks: int | None = None,
        sink: FrameSink | None = None,
        progress: Callable[[int], None] | None = None,
    ) -> RunSummary:
        """Run `ticks` ticks (default: the scenario's duration) on the wall clock, then
        record the final state. progress(n): n ticks done since the previous call."""
        ticks = self.scn.ticks if ticks is None else ticks
        every = max(1, ticks // 200)
        start = self.clock()
        for k in range(ticks):
            due = start + k * self.period
            now = self.clock()
            if now < due:
                self.sleep(due - now)
            else:
                self.max_lag = max(self.max_lag, now - due)
            self.tick = k
            self._apply_faults(k)
            self.fleet.publish(k, *self.sensed(k), self.world.x)
            self._take()
            self._record(sink, k)
            self._account(k)
            self.world.step(self.u)
            if self.clock() > due + self.period:
                self.overruns += 1
            if progress is not None and (k + 1) % every == 0:
                progress(every)
            if k % self.poll_every == 0:
                self.fleet.poll()
                self._notice_deaths(k + 1)
        self.tick = ticks
        self._take()
        self._record(sink, ticks)
        self._account(ticks)
        wall = self.clock() - start
        if progress is not None and ticks % every:
            progress(ticks % every)
        events = self.world.log.as_events()
        if not np.isfinite(events["min_pair_distance"]):
            events["min_pair_distance"] = None
        return RunSummary(events, self.ledger(ticks, wall), ticks, wall)

    def ledger(self, ticks: int, wall: float) -> dict[str, Any]:
        """The run's real-time ledger: schedule, control ages, the robots' counts."""
        per_robot = dict(zip(messages.REALTIME_COUNTS, self.counts.T.tolist(), strict=True))
        totals = {k: int(sum(v)) for k, v in per_robot.items()}
        in_range = totals["received"] - totals["out_of_range"] - totals["reordered"]
        totals["loss_fraction"] = totals["lost"] / in_range if in_range else None
        return {
            "mode": "realtime",
            "faults": self.faults.as_dict(self.alive),
            "schedule": {
                "time_scale": self.time_scale,
                "period_ms": self.period * 1e3,
                "ticks": ticks,
                "scheduled_seconds": ticks * self.period,
                "wall_seconds": wall,
                "overruns": self.overruns,
                "max_lag_ms": self.max_lag * 1e3,
            },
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


@contextlib.contextmanager
def launched(
    scn: Scenario,
    field: DirectionField,
    scenario_file: Path,
    out_dir: Path,
    listen: str | None = None,
    log: Callable[[str], None] = print,
    time_scale: float = DEFAULT_TIME_SCALE,
    **external: Any,
) -> Iterator[RealtimeEngine]:
    """A RealtimeEngine with its router, field service and robot processes running (the
    lock-step launch, orchestrator.emulation.fleet_launched, in "realtime" mode);
    `external`: its connect, spawn_robots and spawn_fieldsvc (deployments)."""
    if not (time_scale > 0.0 and np.isfinite(time_scale)):
        raise ScenarioError(f"--time-scale must be a finite number > 0, got {time_scale}")
    other = sorted({f.kind for f in scn.faults} - {"kill"})
    if other:
        raise ScenarioError(
            f"real-time mode applies kill faults and [failure] only, not {', '.join(other)}: "
            "use lock-step for those"
        )

    def make_fleet(
        session: zenoh.Session, run: str, s: Scenario, check: Callable[[], None]
    ) -> RealtimeFleet:
        return RealtimeFleet(session, run, s, check, time_scale)

    with fleet_launched(
        scn,
        scenario_file,
        out_dir,
        listen,
        log,
        mode="realtime",
        time_scale=time_scale,
        make_fleet=make_fleet,
        **external,
    ) as fleet:
        assert isinstance(fleet, RealtimeFleet)
        period = scn.time.dt / time_scale
        log(f"realtime: time scale {time_scale:g}, physics and robot period {period * 1e3:.1f} ms")
        yield RealtimeEngine(scn, field, fleet)
