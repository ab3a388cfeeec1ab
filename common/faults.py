"""The fault schedule of a scenario (`[[faults]]`, docs/scenarios.md) as ticks and states.

Times in the scenario are simulated seconds; a fault acts from the first tick at or
after its `at` (tick = ceil(at / dt)) and, with a duration, up to but not including the
first tick at or after `at + duration`. Both engines read the schedule through this
module, so they agree to the tick. Each fault kind (a class of common/scenario.py, a
FaultKind) schedules itself through a Placement, into one or more of:

- robot events (EVENT_KINDS: kill, restart, compromise, restore), which the engine
  dispatches by kind (orchestrator/sim/engine.py, `Engine.actions`: an unknown kind is an
  error naming it, never run as another), and freezes change who is *active* at a tick
  (or, compromise and restore, the software a robot runs): an active robot thinks,
  sends its beacon and its control, and hears the beacons sent at the previous tick; a
  frozen or dead robot does none of these and is held at zero acceleration (a dead one
  also stops: its velocity is set to zero when it dies);
- a field outage makes every field query of its ticks fail: robots keep the last
  direction they got;
- channel faults and partitions make the `ChannelState` of a tick, which the receiving
  radio layer (agent.radio) applies to the beacons sent at that tick. Robots do not read
  this schedule: the orchestrator hands them the channel state when it changes.

A `fraction` of the swarm is picked by keyed draws (pick): the same scenario and seed
always pick the same robots, whatever the engine.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from fluidswarm.common import streams
from fluidswarm.common.channel import ChannelState, Rect, Segment, Zone

__all__ = ["ChannelState", "Zone"]

if TYPE_CHECKING:
    from fluidswarm.common.scenario import Scenario


def tick_at(t: float, dt: float) -> int:
    """The first tick at or after simulated time t (s); robust to t / dt rounding."""
    return max(0, math.ceil(t / dt - 1e-9))


def pick(seed: int, index: int, n: int, fraction: float) -> list[int]:
    """round(fraction n) slots of n, chosen by keyed draws for fault `index`, ascending."""
    k = round(fraction * n)
    draws = streams.uniform(seed, "faults/pick", index, np.arange(n), 0)
    return sorted(np.argsort(draws, kind="stable")[:k].tolist())


def link_values(
    channel: ChannelState, sender_x: np.ndarray, receiver_x: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """ChannelState.link over arrays of links (M,): loss probability, latency, jitter
    (ticks) and whether a cut separates the ends; true positions (M, 2) at the send
    tick, metres."""
    m = len(sender_x)
    loss = np.full(m, channel.loss)
    latency = np.full(m, channel.latency, np.int64)
    jitter = np.full(m, channel.jitter, np.int64)
    for z in channel.zones:
        if z.rect is None:
            hit = np.ones(m, bool)
        else:
            hit = in_rect(sender_x, z.rect) | in_rect(receiver_x, z.rect)
        if z.loss is not None:
            loss[hit] = z.loss
        if z.latency is not None:
            latency[hit] = z.latency
        if z.jitter is not None:
            jitter[hit] = z.jitter
    cut = np.zeros(m, bool)
    for segment in channel.cuts:
        cut |= crosses(sender_x, receiver_x, segment)
    return loss, latency, jitter, cut


def in_rect(xy: np.ndarray, rect: Rect) -> np.ndarray:
    """Points (M, 2) inside the closed axis-aligned rectangle [[x0, y0], [x1, y1]]."""
    (x0, y0), (x1, y1) = rect
    x, y = xy[:, 0], xy[:, 1]
    return (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)


def crosses(a: np.ndarray, b: np.ndarray, segment: Segment) -> np.ndarray:
    """Whether each segment a-b (M, 2 each) properly crosses or touches `segment`.

    Orientation tests in plain float arithmetic, elementwise: the same link gives the
    same answer in a batch of one or of all.
    """
    (px, py), (qx, qy) = segment
    ax, ay, bx, by = a[:, 0], a[:, 1], b[:, 0], b[:, 1]

    def orient(x1: Any, y1: Any, x2: Any, y2: Any, x3: Any, y3: Any) -> np.ndarray:
        return np.sign((x2 - x1) * (y3 - y1) - (y2 - y1) * (x3 - x1))

    o1 = orient(px, py, qx, qy, ax, ay)
    o2 = orient(px, py, qx, qy, bx, by)
    o3 = orient(ax, ay, bx, by, px, py)
    o4 = orient(ax, ay, bx, by, qx, qy)
    return (o1 * o2 <= 0) & (o3 * o4 <= 0) & ~((o1 == 0) & (o2 == 0) & (o3 == 0) & (o4 == 0))


OWN = -1
"""A robot's switch back to the run's own controller (a compromise's restore)."""


@dataclass(frozen=True)
class RobotEvent:
    """Robots killed, restarted, compromised or restored at a tick (slots ascending);
    `fault`: the index in [[faults]] of a compromise (and of its restore)."""

    tick: int
    kind: str
    robots: tuple[int, ...]
    fault: int = -1


@dataclass(frozen=True)
class EventKind:
    """What a kind of robot event leaves of its robots: alive or dead, switched to a
    compromise's controller or back to their own (None: as they were)."""

    alive: bool | None
    compromised: bool | None


EVENT_KINDS = {
    "kill": EventKind(alive=False, compromised=None),
    "restart": EventKind(alive=True, compromised=None),
    "compromise": EventKind(alive=None, compromised=True),
    "restore": EventKind(alive=None, compromised=False),
}
"""The kinds of robot events, by name: those the fault kinds make and the engines act on
(orchestrator/sim/engine.py, `Engine.actions`)."""


def event_kind(event: RobotEvent) -> EventKind:
    """The kind of `event`; ValueError naming it for a kind no engine knows."""
    try:
        return EVENT_KINDS[event.kind]
    except KeyError:
        raise ValueError(
            f"unknown robot event kind {event.kind!r} at tick {event.tick}: robot events are "
            f"{', '.join(EVENT_KINDS)}"
        ) from None


class Selection(Protocol):
    """A fault on some robots: `robots` (slots) or a `fraction` of the swarm."""

    robots: list[int]
    fraction: float | None


@runtime_checkable
class FaultKind(Protocol):
    """A variant of [[faults]] (common/scenario.py): its `kind` and how it goes into the
    schedule, through a Placement."""

    kind: str

    def schedule(self, place: Placement) -> None: ...


@dataclass(frozen=True)
class Placement:
    """Where fault `index` of a scenario goes in the schedule `into`: what a fault kind's
    `schedule` calls, with times in simulated seconds as in the file (a duration None:
    to the end of the run)."""

    into: Schedule
    scn: Scenario
    index: int

    def _tick(self, t: float) -> int:
        return tick_at(t, self.scn.time.dt)

    def _span(self, at: float, duration: float | None) -> tuple[int, int]:
        stop = self.scn.ticks + 1 if duration is None else self._tick(at + duration)
        return self._tick(at), stop

    def robots(self, fault: Selection) -> tuple[int, ...]:
        """The fault's robots as given, or its fraction of the swarm picked by keyed
        draws for this fault (pick)."""
        if fault.robots:
            return tuple(fault.robots)
        assert fault.fraction is not None  # the model gives one of the two
        return tuple(pick(self.scn.seed, self.index, self.scn.swarm.count, fault.fraction))

    def slots(self, fault: Selection) -> tuple[int, ...]:
        """The fault's robots, each once, ascending."""
        return tuple(sorted(set(self.robots(fault))))

    def event(self, at: float, kind: str, robots: tuple[int, ...], fault: int = -1) -> None:
        """A robot event of `kind` (EVENT_KINDS) at `at` s."""
        self.into.events.append(RobotEvent(self._tick(at), kind, robots, fault))

    def freeze(self, at: float, duration: float, robots: tuple[int, ...]) -> None:
        self.into.freezes.append((*self._span(at, duration), robots))

    def outage(self, at: float, duration: float) -> None:
        self.into.outages.append(self._span(at, duration))

    def zone(
        self,
        at: float,
        duration: float | None,
        region: Rect | None,
        loss: float | None,
        latency: int | None,
        jitter: int | None,
    ) -> None:
        self.into.zones.append((*self._span(at, duration), Zone(region, loss, latency, jitter)))

    def cut(self, at: float, duration: float | None, line: Segment) -> None:
        self.into.cuts.append((*self._span(at, duration), line))


@dataclass
class Schedule:
    """The faults of a scenario in ticks."""

    base: ChannelState
    events: list[RobotEvent] = field(default_factory=list)
    freezes: list[tuple[int, int, tuple[int, ...]]] = field(default_factory=list)
    outages: list[tuple[int, int]] = field(default_factory=list)
    zones: list[tuple[int, int, Zone]] = field(default_factory=list)
    cuts: list[tuple[int, int, Segment]] = field(default_factory=list)

    @classmethod
    def from_scenario(cls, scn: Scenario) -> Schedule:
        """Each fault schedules itself (its kind's `schedule`); ValueError naming a kind
        that cannot."""
        net, dt, n = scn.network, scn.time.dt, scn.swarm.count
        sched = cls(ChannelState(net.loss, net.latency, net.jitter))
        for i, f in enumerate(scn.faults):
            if not isinstance(f, FaultKind):
                raise ValueError(
                    f"faults[{i}]: unknown fault kind {getattr(f, 'kind', None)!r}: it does "
                    "not say how it schedules itself"
                )
            f.schedule(Placement(sched, scn, i))
        if scn.failure.fraction > 0:
            # The [failure] shorthand acts as one more kill fault after the listed ones.
            robots = tuple(pick(scn.seed, len(scn.faults), n, scn.failure.fraction))
            sched.events.append(RobotEvent(tick_at(scn.failure.at, dt), "kill", robots))
        sched.events.sort(key=lambda e: e.tick)  # stable: same-tick events in file order
        return sched

    @property
    def empty(self) -> bool:
        return not (self.events or self.freezes or self.outages or self.zones or self.cuts)

    def compromised_at(self, tick: int, n: int) -> np.ndarray:
        """(n,) bool: the robots a compromise fault has switched at `tick` (and not yet
        restored): adversaries for the record, the view and the honest metrics."""
        out = np.zeros(n, bool)
        for e in self.events:  # in tick order: a later event wins
            if e.tick > tick:
                break
            switched = event_kind(e).compromised
            if switched is not None:
                out[list(e.robots)] = switched
        return out

    def events_at(self, tick: int) -> list[RobotEvent]:
        return [e for e in self.events if e.tick == tick]

    def frozen_at(self, tick: int, n: int) -> np.ndarray:
        """(n,) bool: robots frozen at `tick`."""
        frozen = np.zeros(n, bool)
        for start, stop, robots in self.freezes:
            if start <= tick < stop:
                frozen[list(robots)] = True
        return frozen

    def outage_at(self, tick: int) -> bool:
        return any(start <= tick < stop for start, stop in self.outages)

    def channel_at(self, tick: int) -> ChannelState:
        """The channel for beacons sent at `tick`."""
        if not self.zones and not self.cuts:
            return self.base
        zones = tuple(z for start, stop, z in self.zones if start <= tick < stop)
        cuts = tuple(c for start, stop, c in self.cuts if start <= tick < stop)
        if not zones and not cuts:
            return self.base
        b = self.base
        return ChannelState(b.loss, b.latency, b.jitter, zones, cuts)
