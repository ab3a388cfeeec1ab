"""The orchestrator's use of the radio model (agent.radio): the range cut on true positions
and the ledger of what happened to every beacon on every directed link.

The model itself (loss, burst, latency draws, release rule, beacon store) is
agent.radio's, shared with the robot processes; this module only decides which radios a
beacon reaches at all, from the ground truth the robots do not see.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from fluidswarm.agent.radio import Radio, within_range
from fluidswarm.common.faults import ChannelState
from fluidswarm.orchestrator.sim.proximity import Pairs


@dataclass(frozen=True)
class Links:
    """The directed links of a candidate pair list, sorted by (receiver, sender): link l
    runs from sender[l] to receiver[l] and belongs to pair[l]."""

    sender: np.ndarray
    receiver: np.ndarray
    pair: np.ndarray
    generation: int

    @classmethod
    def of(cls, pairs: Pairs, n: int) -> Links:
        sender = np.concatenate([pairs.i, pairs.j])
        receiver = np.concatenate([pairs.j, pairs.i])
        pair = np.concatenate([np.arange(len(pairs.i))] * 2)
        order = np.argsort(receiver * n + sender, kind="stable")
        return cls(sender[order], receiver[order], pair[order], pairs.generation)


COUNTS = 3
"""Per-link counters kept: delivered, lost, to an inactive receiver."""


class Ledger:
    """Counts per directed link (sender -> receiver) and per robot.

    A link's `sent` is every beacon its sender broadcast; each one was either out of
    range of the receiver at send time, or in range and then delivered or lost.
    Counters are kept aligned with the current directed link list (cheap per tick) and
    folded into sorted per-link totals whenever that list changes.
    """

    def __init__(self, n: int) -> None:
        self.n = n
        self.sent = np.zeros(n, np.int64)
        self._keys = np.zeros(0, np.int64)  # sender * n + receiver of each current link
        self._delivered = np.zeros(0, np.int64)
        self._lost = np.zeros(0, np.int64)
        self._inactive = np.zeros(0, np.int64)
        self._total_keys = np.zeros(0, np.int64)
        self._total = np.zeros((0, COUNTS), np.int64)  # delivered, lost, to inactive

    def relink(self, links: Links) -> None:
        """Start counting on a new link list (the old counts are kept in the totals)."""
        self._fold()
        self._keys = links.sender * self.n + links.receiver
        for name in ("_delivered", "_lost", "_inactive"):
            setattr(self, name, np.zeros(len(self._keys), np.int64))

    def count(
        self,
        sending: np.ndarray,
        near: np.ndarray,
        heard: np.ndarray,
        delivered: np.ndarray,
    ) -> None:
        """One tick. sending (N,): robots that broadcast; over the current links (L,):
        near (its sender broadcast and the receiver is in range), heard (near and the
        receiver listening); delivered: hear()'s mask over the heard links."""
        self.sent += sending
        if delivered.all():
            self._delivered += heard
        else:
            got = np.zeros(len(near), bool)
            got[heard] = delivered
            self._delivered += got
            self._lost += heard & ~got
        if heard is not near:
            self._inactive += near & ~heard

    def _fold(self) -> None:
        columns = np.column_stack([self._delivered, self._lost, self._inactive])
        used = columns.sum(axis=1) > 0
        if not used.any():
            return
        keys = np.concatenate([self._total_keys, self._keys[used]])
        counts = np.concatenate([self._total, columns[used]])
        self._total_keys, inverse = np.unique(keys, return_inverse=True)
        total = np.zeros((len(self._total_keys), COUNTS), np.int64)
        np.add.at(total, inverse, counts)
        self._total = total
        for name in ("_delivered", "_lost", "_inactive"):
            getattr(self, name)[:] = 0

    def as_dict(
        self, heard: np.ndarray, late: dict[tuple[int, int], int] | None = None
    ) -> dict[str, Any]:
        """The ledger as plain lists (columnar): links ever in range, robots, totals.

        heard (N,): beacons each robot's radio released to it (delivered and due); late:
        per (sender, receiver), beacons that reached the receiver's process after it had
        heard their tick, before any radio decision (robot processes report them; none
        in process).
        """
        self._fold()
        sender, receiver = np.divmod(self._total_keys, self.n)
        delivered, lost, inactive = self._total.T
        sent = self.sent[sender]
        # A link is only tracked while its ends are candidates of the pair list: the
        # beacons sent while it was not are out of range as well.
        out_of_range = sent - delivered - lost - inactive
        late = late or {}
        pairs = zip(sender.tolist(), receiver.tolist(), strict=True)
        late_links = [late.get(pair, 0) for pair in pairs]
        return {
            "links": {
                "sender": sender.tolist(),
                "receiver": receiver.tolist(),
                "sent": sent.tolist(),
                "delivered": delivered.tolist(),
                "lost": lost.tolist(),
                "out_of_range": out_of_range.tolist(),
                "to_inactive": inactive.tolist(),
                "late": late_links,
            },
            "robots": {"sent": self.sent.tolist(), "heard": heard.tolist()},
            "totals": {
                "sent": int(self.sent.sum()),
                "delivered": int(delivered.sum()),
                "lost": int(lost.sum()),
                "to_inactive": int(inactive.sum()),
                "heard": int(heard.sum()),
                "late": sum(late.values()),
            },
            "definitions": (
                "per directed link that was ever in range: sent = beacons its sender "
                "broadcast, out_of_range = sent while the receiver was farther than "
                "comm_range, to_inactive = in range but the receiver was dead or frozen "
                "at the next tick, delivered / lost = in range of a listening receiver "
                "and passed / dropped by the radio model (loss, burst, partition); per "
                "robot: heard = beacons released to it by the end; late = beacons that "
                "reached the receiver's process after it had heard their tick (robot "
                "processes only; the lock-step ordering guarantee makes it 0)"
            ),
        }


class Channel:
    """Delivers each tick's beacons to the radios of the receivers in range."""

    def __init__(self, radio: Radio, n: int) -> None:
        self.radio = radio
        self.n = n
        self.ledger = Ledger(n)
        self._links: Links | None = None

    def broadcast(
        self,
        tick: int,
        pairs: Pairs,
        d2: np.ndarray,
        beacons: np.ndarray,
        *,
        x: np.ndarray,
        sending: np.ndarray,
        listening: np.ndarray,
        channel: ChannelState,
    ) -> None:
        """The beacons (N, 6) sent at `tick` by the `sending` robots reach the radios of
        the `listening` robots in range. d2 (P,): squared true distance of each candidate
        pair at `tick` (one value serves both directions); x (N, 2) true positions at
        `tick`, for the channel's zones and cuts."""
        links = self._links
        if links is None or links.generation != pairs.generation:
            links = self._links = Links.of(pairs, self.n)
            self.ledger.relink(links)
        near = within_range(d2, self.radio.model.comm_range)[links.pair]
        if sending.all() and listening.all():
            heard = near  # no fault active: the common case, without the masks
        else:
            near = near & sending[links.sender]
            heard = near & listening[links.receiver]
        senders, receivers = links.sender[heard], links.receiver[heard]
        positions = {}
        if not channel.plain:
            positions = {
                "sender_x": x.take(senders, axis=0),
                "receiver_x": x.take(receivers, axis=0),
            }
        delivered = self.radio.hear(
            tick, receivers, senders, beacons.take(senders, axis=0), channel, **positions
        )
        self.ledger.count(sending, near, heard, delivered)

    def ledger_dict(self, late: dict[tuple[int, int], int] | None = None) -> dict[str, Any]:
        return self.ledger.as_dict(self.radio.heard, late)
