"""Admission: the hellos of a run and the secrets they bind, and which robot process
each slot went to.

The first hello of a zid binds its secret (a rogue cannot know a zid before its
assignment is published, and a later hello cannot rebind it); a slot takes the secret of
the zid it is assigned to, and every control of the slot must carry it (docs/security.md).
A robot may also say hello with a refusal of its assignment (believed once it is gone).
"""

from __future__ import annotations

import hmac

import zenoh

from fluidswarm.common import messages, wire

HELLO_QUEUE = 1 << 16


class Admission:
    """Zid secrets (`secrets`, from the hellos), slot secrets and zids by slot (from the
    assignments), refusals by zid, and the hellos' counts."""

    def __init__(self, session: zenoh.Session, run: str, n: int) -> None:
        self.secrets: dict[str, bytes] = {}
        self.slot_secrets: list[bytes | None] = [None] * n
        self.zids: list[str] = []  # by slot
        self.counts = wire.MessageCounts()
        self.refused = 0  # a second, different secret for a zid already known
        self.refusals: dict[str, str] = {}  # zid -> why it refused its assignment
        self._hellos = session.declare_subscriber(
            wire.hello_pattern(run), zenoh.handlers.FifoChannel(HELLO_QUEUE)
        )

    def notice(self) -> None:
        """Take the hellos that arrived: the first secret of a zid is its secret."""
        while (sample := self._hellos.handler.try_recv()) is not None:
            zid = str(sample.key_expr).rsplit("/", 1)[1]
            if not wire.is_key_chunk(zid):
                self.counts.count_malformed(wire.MalformedMessage(f"zenoh id {zid!r}"))
                continue  # no key can be made for it: it can never be assigned
            try:
                hello = messages.decode_hello(sample.payload.to_bytes())
            except wire.MalformedMessage as err:
                self.counts.count_malformed(err)
                continue
            self.counts.count_ok()
            if isinstance(hello, messages.Refusal):
                self.refusals[zid] = hello.reason  # believed once its token is gone too
                continue
            known = self.secrets.setdefault(zid, hello.secret)
            if not hmac.compare_digest(known, hello.secret):
                self.refused += 1

    def ready(self, joined: set[str]) -> list[str]:
        """The zids of `joined` (with a join token) that said hello, sorted: those a slot
        can go to."""
        return sorted(z for z in joined if z in self.secrets)

    def assign(self, zids: list[str]) -> None:
        """Slot i goes to zids[i] and takes its secret (all bound before any assignment,
        which names its zid, is published)."""
        self.zids = zids
        self.slot_secrets = [self.secrets[zid] for zid in zids]

    def reassign(self, slot: int, zid: str) -> None:
        """The slot goes to a new process (a restart): the old process's controls are
        refused from now on."""
        self.zids[slot] = zid
        self.slot_secrets[slot] = self.secrets[zid]

    def slot_of(self, zid: str) -> int | None:
        return self.zids.index(zid) if zid in self.zids else None

    def matches(self, slot: int, secret: bytes) -> bool:
        """True if `secret` is the slot's."""
        expected = self.slot_secrets[slot]
        return expected is not None and hmac.compare_digest(expected, secret)
