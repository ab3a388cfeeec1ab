"""The receiving radio of one robot in plain Python: what a lock-step robot process runs.

The radio model of agent/radio.py (keyed loss, Gilbert-Elliott bursts, latency and
jitter, the release rule, the latest beacon per sender, forgetting after max_age ticks)
for one receiver, without numpy: the same keyed draws (common.streams, one at a time),
the same channel rules (common.channel), the same products (agent.law.int_power), so
its decisions are those of its row of a `Radio` batch (tests/test_radio.py).
"""

from __future__ import annotations

from fluidswarm.agent.law import int_power
from fluidswarm.common import streams
from fluidswarm.common.channel import ChannelState
from fluidswarm.common.robotconfig import RadioModel

_PERFECT = ChannelState(0.0, 0, 0)
"""Every beacon in range is heard at the next tick: no draws needed (with no burst)."""


class RobotRadio:
    """The receiving radio of one robot (slot `slot`) in plain Python: what a lock-step
    robot process runs. The same decisions as `Radio` serving that robot as one row of a
    batch (the same keyed draws, release rule and beacon store; tests/test_radio.py
    compares them), without numpy's per-call cost on a handful of beacons.

    hear() takes the beacons of one send tick from senders already cut by range; inbox()
    releases what is due and gives the held beacons, one per sender (its latest by send
    tick), in ascending sender slot.
    """

    def __init__(self, model: RadioModel, slot: int) -> None:
        self.model = model
        self.slot = slot
        self.heard = 0  # beacons released so far
        self._pending: list[tuple[int, int, int, tuple[float, ...]]] = []  # release, sent, sender
        self._held: dict[int, tuple[int, tuple[float, ...]]] = {}  # sender -> sent, beacon
        self._burst: dict[int, tuple[int, bool]] = {}  # sender -> tick last seen, bad then

    def hear(
        self,
        tick: int,
        senders: list[int],
        beacons: list[tuple[float, ...]],
        channel: ChannelState,
        sender_x: list[tuple[float, float]],
        receiver_x: tuple[float, float],
    ) -> list[bool]:
        """Receive the beacons sent at `tick` by `senders` (ascending, each once, all in
        range): which were delivered. channel: the channel of `tick`; sender_x and
        receiver_x the true positions at `tick` (m), read for its zones and cuts."""
        m, me = self.model, self.slot
        if m.burst is None and channel == _PERFECT:
            for s, b in zip(senders, beacons, strict=True):
                self._pending.append((tick + 1, tick, s, b))
            return [True] * len(senders)
        plain = channel.plain
        base = (channel.loss, channel.latency, channel.jitter, False)
        delivered = []
        for s, b, at in zip(senders, beacons, sender_x, strict=True):
            p_loss, delay, j, cut = base if plain else channel.link(at, receiver_x)
            if m.burst is not None:
                p_loss = m.burst.loss_bad if self._burst_state(tick, s) else p_loss
            ok = streams.uniform_one(m.seed, "radio/loss", tick, s, me) >= p_loss and not cut
            delivered.append(ok)
            if not ok:
                continue
            if j:
                z = streams.hash64_one(m.seed, "radio/jitter", tick, s, me)
                delay = max(delay + z % (2 * j + 1) - j, 0)
            self._pending.append((tick + 1 + delay, tick, s, b))
        return delivered

    def _burst_state(self, tick: int, sender: int) -> bool:
        """The Gilbert-Elliott state of the link from `sender` at `tick` (remembered)."""
        burst = self.model.burst
        assert burst is not None
        pi = burst.p_bad_stationary
        last = self._burst.get(sender)
        if last is None:
            p_bad = pi
        else:
            s0 = 1.0 if last[1] else 0.0
            p_bad = pi + (s0 - pi) * int_power(burst.decay, tick - last[0])
        bad = streams.uniform_one(self.model.seed, "radio/burst", tick, sender, self.slot) < p_bad
        self._burst[sender] = (tick, bad)
        return bad

    def inbox(self, tick: int) -> list[tuple[float, ...]]:
        """Release the beacons due at `tick`, forget stale ones (sent more than max_age
        ticks ago), give the held ones in ascending sender slot."""
        if self._pending:
            due = [e for e in self._pending if e[0] <= tick]
            if due:
                self._pending = [e for e in self._pending if e[0] > tick]
                self.heard += len(due)
                held = self._held
                for _, sent, s, b in due:
                    old = held.get(s)
                    if old is None or sent >= old[0]:
                        held[s] = (sent, b)
        oldest = tick - self.model.max_age
        if any(sent < oldest for sent, _ in self._held.values()):
            self._held = {s: e for s, e in self._held.items() if e[0] >= oldest}
        return [self._held[s][1] for s in sorted(self._held)]
