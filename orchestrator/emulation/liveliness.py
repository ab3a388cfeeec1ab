"""Liveliness: the robots' join tokens, which say who is there.

Tokens are tracked from one subscriber (with the tokens that exist already: robots may
start first), not by repeated liveliness queries, which cost the router O(N) each and
under a 324-robot start-up never all came back within their timeout. No Python callback
either: one that waits for the GIL inside zenoh while the main thread waits inside zenoh
deadlocked a 324-robot start-up.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
import zenoh

from fluidswarm.common import wire

REJOIN_GRACE_S = 5.0
"""A robot whose liveliness token vanished is dead only if the token has not come back
this long after: a router restart withdraws every token at once, and the robots'
sessions re-declare theirs on reconnecting (about 1 s with zenohconf.RETRY). The
lock-step waits (the world does not advance) while a live robot's token is away."""
TOKEN_QUEUE = 1 << 16


class Liveliness:
    """The zids with a token now (`joined`); the slots whose token vanished, with the
    monotonic time it did (`gone`, until it comes back or the slot is dead); tokens that
    came back (`rejoins` per slot, and `rejoined` since the engine last looked)."""

    def __init__(self, session: zenoh.Session, run: str, n: int) -> None:
        self.joined: set[str] = set()
        self.gone: dict[int, float] = {}
        self.rejoins = np.zeros(n, np.int64)  # tokens that came back (reconnects)
        self.rejoined: list[int] = []  # slots back since the engine last looked
        self._tokens = session.liveliness().declare_subscriber(
            wire.join_pattern(run), zenoh.handlers.FifoChannel(TOKEN_QUEUE), history=True
        )

    def notice(self, slot_of: Callable[[str], int | None]) -> None:
        """Take the token changes that arrived; `slot_of` a zid: its slot (None: none)."""
        while (sample := self._tokens.handler.try_recv()) is not None:
            zid = str(sample.key_expr).rsplit("/", 1)[1]
            if not wire.is_key_chunk(zid):
                continue  # its hello was refused too (Admission.notice)
            slot = slot_of(zid)
            if sample.kind != zenoh.SampleKind.DELETE:
                self.joined.add(zid)
                if slot is not None and self.gone.pop(slot, None) is not None:
                    self.rejoins[slot] += 1  # its session reconnected (e.g. router restart)
                    self.rejoined.append(slot)
                continue
            self.joined.discard(zid)
            if slot is not None:
                self.gone.setdefault(slot, time.monotonic())

    def dead(self, alive: np.ndarray, exited: Callable[[int], bool]) -> list[int]:
        """The alive slots whose token has been away REJOIN_GRACE_S, or whose process of
        ours has `exited`, sorted; they leave `gone` (their death is the caller's to act
        on)."""
        now = time.monotonic()
        died = sorted(
            s
            for s, since in self.gone.items()
            if alive[s] and (now - since >= REJOIN_GRACE_S or exited(s))
        )
        for s in died:
            del self.gone[s]
        return died

    def take_rejoined(self) -> list[int]:
        """The slots whose token came back since the last call, sorted."""
        back = sorted(set(self.rejoined))
        self.rejoined.clear()
        return back
