"""The orchestrator's use of the radio model (agent.radio): the range cut on true positions
and the ledger of what happened to every beacon on every directed link.

The model itself (loss, burst, latency draws, release rule, beacon store) is
agent.radio's, shared with the robot processes; this module only decides which radios a
beacon reaches at all, from the ground truth the robots do not see.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from agent.radio import Radio, in_range
from orchestrator.proximity import Pairs


class Ledger:
    """Counts per directed link (sender -> receiver) and per robot.

    A link's `sent` is every beacon its sender broadcast; each one was either out of
    range of the receiver at send time, or in range and then delivered or lost.
    Counters are kept aligned with the current candidate pair list (cheap per tick) and
    folded into sorted per-link totals whenever that list changes.
    """

    def __init__(self, n: int) -> None:
        self.n = n
        self.sent = np.zeros(n, np.int64)
        self._generation = -1
        self._keys = np.zeros(0, np.int64)  # (P, 2): i -> j, j -> i of each candidate pair
        self._delivered = np.zeros((0, 2), np.int64)
        self._lost = np.zeros((0, 2), np.int64)
        self._total_keys = np.zeros(0, np.int64)
        self._total = np.zeros((0, 2), np.int64)  # delivered, lost

    def count(self, pairs: Pairs, near: np.ndarray, delivered: np.ndarray) -> None:
        """near (P,): pairs in range; delivered: hear() mask, i -> j links then j -> i."""
        if pairs.generation != self._generation:
            self._fold()
            self._generation = pairs.generation
            self._keys = np.column_stack([pairs.i * self.n + pairs.j, pairs.j * self.n + pairs.i])
            self._delivered = np.zeros(self._keys.shape, np.int64)
            self._lost = np.zeros(self._keys.shape, np.int64)
        self.sent += 1
        half = len(delivered) // 2
        got = np.zeros(self._keys.shape, bool)
        got[near, 0] = delivered[:half]
        got[near, 1] = delivered[half:]
        self._delivered += got
        self._lost += near[:, None] & ~got

    def _fold(self) -> None:
        used = (self._delivered + self._lost).ravel() > 0
        if not used.any():
            return
        keys = np.concatenate([self._total_keys, self._keys.ravel()[used]])
        counts = np.concatenate(
            [self._total, np.column_stack([self._delivered.ravel(), self._lost.ravel()])[used]]
        )
        self._total_keys, inverse = np.unique(keys, return_inverse=True)
        total = np.zeros((len(self._total_keys), 2), np.int64)
        np.add.at(total, inverse, counts)
        self._total = total
        self._delivered[:] = 0
        self._lost[:] = 0

    def as_dict(self, heard: np.ndarray) -> dict[str, Any]:
        """The ledger as plain lists (columnar): links ever in range, robots, totals.

        heard (N,): beacons each robot's radio released to it (delivered and due).
        """
        self._fold()
        sender, receiver = np.divmod(self._total_keys, self.n)
        delivered, lost = self._total[:, 0], self._total[:, 1]
        sent = self.sent[sender]
        return {
            "links": {
                "sender": sender.tolist(),
                "receiver": receiver.tolist(),
                "sent": sent.tolist(),
                "delivered": delivered.tolist(),
                "lost": lost.tolist(),
                "out_of_range": (sent - delivered - lost).tolist(),
            },
            "robots": {"sent": self.sent.tolist(), "heard": heard.tolist()},
            "totals": {
                "sent": int(self.sent.sum()),
                "delivered": int(delivered.sum()),
                "lost": int(lost.sum()),
                "heard": int(heard.sum()),
            },
            "definitions": (
                "per directed link that was ever in range: sent = beacons its sender "
                "broadcast, out_of_range = sent while the receiver was farther than "
                "comm_range, delivered / lost = in range and passed / dropped by the "
                "radio model; per robot: heard = beacons released to it by the end"
            ),
        }


class Channel:
    """Delivers each tick's beacons to the radios of the receivers in range."""

    def __init__(self, radio: Radio, n: int) -> None:
        self.radio = radio
        self.ledger = Ledger(n)

    def broadcast(self, tick: int, x_true: np.ndarray, pairs: Pairs, beacons: np.ndarray) -> None:
        """Every robot's beacon (N, 6) sent at `tick`; x_true (N, 2) the true positions."""
        i, j = pairs.i, pairs.j
        # One test per pair serves both directions: in_range is symmetric to the bit.
        near = in_range(x_true[i], x_true[j], self.radio.model.comm_range)
        ni, nj = i[near], j[near]
        senders = np.concatenate([ni, nj])
        receivers = np.concatenate([nj, ni])
        delivered = self.radio.hear(tick, receivers, senders, beacons[senders])
        self.ledger.count(pairs, near, delivered)

    def ledger_dict(self) -> dict[str, Any]:
        return self.ledger.as_dict(self.radio.heard)
