"""The channel state of one tick: the [network] values, the active channel zones and the
partition cuts (faults `channel` and `partition`, common/faults.py).

What the radio model (agent/radio.py, agent/receiver.py) needs of it, in plain Python: a
robot process hears its beacons through it with no numpy loaded. common/faults.py has
the same rules over arrays of links (`link_values`), for the in-process engine; tests
compare the two.

Units: metres (world frame), loss probabilities, latency and jitter in ticks.
"""

from __future__ import annotations

from typing import NamedTuple

Segment = tuple[tuple[float, float], tuple[float, float]]
Rect = tuple[tuple[float, float], tuple[float, float]]


class Zone(NamedTuple):
    """A channel change for the links with an end in `rect` (None: every link)."""

    rect: Rect | None
    loss: float | None
    latency: int | None
    jitter: int | None


class ChannelState(NamedTuple):
    """The channel for beacons sent at one tick: the [network] base values, then every
    active zone in schedule order (a later one wins where zones overlap), and the
    partition segments no beacon crosses."""

    loss: float
    latency: int
    jitter: int
    zones: tuple[Zone, ...] = ()
    cuts: tuple[Segment, ...] = ()

    @property
    def plain(self) -> bool:
        """No zone and no cut: every link sees the base values."""
        return not self.zones and not self.cuts

    def link(
        self, sender: tuple[float, float], receiver: tuple[float, float]
    ) -> tuple[float, int, int, bool]:
        """One link's loss probability, latency, jitter (ticks) and whether a cut
        separates its ends; true positions at the send tick (m)."""
        loss, latency, jitter = self.loss, self.latency, self.jitter
        for z in self.zones:
            if z.rect is None or in_rect(sender, z.rect) or in_rect(receiver, z.rect):
                loss = loss if z.loss is None else z.loss
                latency = latency if z.latency is None else z.latency
                jitter = jitter if z.jitter is None else z.jitter
        cut = any(crosses(sender, receiver, segment) for segment in self.cuts)
        return loss, latency, jitter, cut


def in_rect(p: tuple[float, float], rect: Rect) -> bool:
    """Whether the point is inside the closed axis-aligned rectangle [[x0, y0], [x1, y1]]."""
    (x0, y0), (x1, y1) = rect
    return x0 <= p[0] <= x1 and y0 <= p[1] <= y1


def orientation(x1: float, y1: float, x2: float, y2: float, x3: float, y3: float) -> float:
    """The sign (-1, 0 or 1) of the turn 1 -> 2 -> 3: the cross product's, in plain float
    arithmetic (the same operations as common.faults.crosses over arrays)."""
    d = (x2 - x1) * (y3 - y1) - (y2 - y1) * (x3 - x1)
    return 1.0 if d > 0.0 else (-1.0 if d < 0.0 else 0.0)


def crosses(a: tuple[float, float], b: tuple[float, float], segment: Segment) -> bool:
    """Whether the segment a-b properly crosses or touches `segment` (collinear
    segments never count)."""
    (px, py), (qx, qy) = segment
    o1 = orientation(px, py, qx, qy, a[0], a[1])
    o2 = orientation(px, py, qx, qy, b[0], b[1])
    o3 = orientation(a[0], a[1], b[0], b[1], px, py)
    o4 = orientation(a[0], a[1], b[0], b[1], qx, qy)
    return o1 * o2 <= 0 and o3 * o4 <= 0 and not (o1 == o2 == o3 == o4 == 0)
