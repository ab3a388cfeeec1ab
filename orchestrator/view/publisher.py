"""The orchestrator's side of the live view (docs/view.md, "How frames travel").

`ViewPublisher` is a FrameSink: at each recorded tick it looks whether a viewer has asked
for frames in the last RATE_LEASE_S and whether the next one is due at the largest rate
asked for; only then does it compute the frame (robot states, in-band fraction when the
run has a pattern, components, the controller's telemetry as it holds it) and put it with
congestion control DROP at low priority, so a viewer costs the physics next to nothing
and can never make it wait. It answers the scene on its
queryable and says on `view/status` when the run starts and ends.
"""

from __future__ import annotations

import json
import threading
import time
from typing import TYPE_CHECKING, Any

import numpy as np
import zenoh

from fluidswarm.common import wire
from fluidswarm.common.band import in_band
from fluidswarm.common.graph import components
from fluidswarm.common.groups import adversaries
from fluidswarm.common.movers import MoverPath
from fluidswarm.common.scenario import Scenario
from fluidswarm.orchestrator.lab.states import alive_in_band, frame_states
from fluidswarm.orchestrator.view.frame import NO_LINKS, Frame, decode_rate, encode_frame
from fluidswarm.orchestrator.view.scene import mover_offsets

if TYPE_CHECKING:
    from fluidswarm.orchestrator.sim.engine import Engine

RATE_LEASE_S = 2.5
"""A rate request holds this long; a viewer repeats it every second (so a lower rate
asked for takes effect within 2.5 s, and a lost request or two changes nothing)."""
PUT = {"congestion_control": zenoh.CongestionControl.DROP, "priority": zenoh.Priority.DATA_LOW}


def encode_status(state: str, message: str = "") -> bytes:
    return wire.encode({"state": state, "message": message})


class ViewPublisher:
    """Frames of `engine`'s run on `session`, for whoever asks (a FrameSink)."""

    def __init__(
        self, session: zenoh.Session, scn: Scenario, scene: dict[str, Any], engine: Engine
    ) -> None:
        self.session, self.scn, self.engine = session, scn, engine
        self.run = scn.name
        self._scene = json.dumps(scene).encode()
        self._asked: dict[float, float] = {}  # Hz -> monotonic time the request ends
        self._lock = threading.Lock()
        self._due = 0.0
        self._seen: tuple[int, float, np.ndarray, np.ndarray] | None = None  # the newest tick
        self._sent = -1  # and the newest published
        self._last: tuple[int, float] | None = None  # tick, monotonic time of the last frame
        self._ages: np.ndarray | None = None
        self.rate_requests = wire.MessageCounts()
        self.published = 0
        self._movers = [MoverPath(m) for m in scn.domain.movers]
        self.liars = adversaries(scn) if scn.controller.groups else None
        self.compromised = any(f.kind == "compromise" for f in scn.faults)
        self._queryable = session.declare_queryable(
            wire.view_key(self.run, "scene"), self._answer_scene
        )
        self._rates = session.declare_subscriber(wire.view_key(self.run, "rate"), self._rate)
        self._frames = session.declare_publisher(wire.view_key(self.run, "frame"), **PUT)
        self.status("running")

    def _answer_scene(self, query: zenoh.Query) -> None:
        query.reply(wire.view_key(self.run, "scene"), self._scene)

    def _rate(self, sample: zenoh.Sample) -> None:
        hz = self.rate_requests.take(decode_rate, bytes(sample.payload))
        if hz is not None:
            with self._lock:
                self._asked[hz] = time.monotonic() + RATE_LEASE_S

    def rate(self, now: float) -> float:
        """The largest rate a viewer asks for now (Hz; 0: nobody is watching)."""
        with self._lock:
            self._asked = {hz: end for hz, end in self._asked.items() if end > now}
            return max(self._asked, default=0.0)

    def status(self, state: str, message: str = "") -> None:
        self.session.put(wire.view_key(self.run, "status"), encode_status(state, message), **PUT)

    def append(
        self, tick: int, t: float, x: np.ndarray, v: np.ndarray, telemetry: np.ndarray
    ) -> None:
        now = time.monotonic()
        self._seen = (tick, t, x, telemetry)  # the engine's arrays: the newest until the next
        if now < self._due:
            return
        hz = self.rate(now)
        if hz == 0.0:
            self._due = now + 0.2  # look again soon, not on every tick
            return
        self._due = now + 1.0 / hz
        self._publish(tick, t, x, telemetry, now)

    def _publish(
        self, tick: int, t: float, x: np.ndarray, telemetry: np.ndarray, now: float
    ) -> None:
        self._frames.put(encode_frame(self.frame(tick, t, x, telemetry, now)))
        self._sent = tick
        self.published += 1

    def frame(self, tick: int, t: float, x: np.ndarray, telemetry: np.ndarray, now: float) -> Frame:
        """The frame of `tick`; `telemetry` (N, M) as the engine holds it (NaN: a robot
        has not computed it yet). No in-band fraction without a pattern (no band)."""
        scn, engine = self.scn, self.engine
        liars = self.liars
        if self.compromised:
            now = engine.schedule.compromised_at(tick, len(x))
            liars = now if liars is None else liars | now
        state = frame_states(in_band(scn, x), engine.schedule, tick, ~engine.alive, liars)
        count, _ = components(x, scn.control.comm_range)
        tps = None
        if self._last is not None and now > self._last[1]:
            tps = (tick - self._last[0]) / (now - self._last[1])
        self._last = (tick, now)
        return Frame(
            tick=tick, t=t, x=x, state=state, movers=mover_offsets(self._movers, t),
            components=count, in_band=alive_in_band(state) if scn.pattern is not None else None,
            ticks_per_second=tps, control_age_ms=self._control_age(), links=self._links(),
            telemetry=telemetry,
        )  # fmt: skip

    def _links(self) -> np.ndarray:
        """(receiver, sender) of every beacon the robots' controls used at the last control
        step: in process and in lock-step the orchestrator's radio makes the robots' own
        keyed decisions; real time has none (each robot's radio is on its own clock)."""
        radio = self.engine.robots.radio
        if radio is None:
            return NO_LINKS
        receiver, sender = radio.held_links()
        return np.column_stack([receiver, sender]).astype(np.uint16)

    def _control_age(self) -> float | None:
        """Real time: p95 of the controls' ages held since the previous frame (ms)."""
        robots = self.engine.robots
        ages = getattr(robots, "ages", None)
        if ages is None:
            return None
        fresh = ages - self._ages if self._ages is not None else ages.copy()
        self._ages = ages.copy()
        total = int(fresh.sum())
        if total == 0:
            return None
        p95 = int(np.searchsorted(np.cumsum(fresh), 0.95 * total))
        return p95 * robots.tick_s * 1e3

    def close(self, message: str = "run over") -> None:
        """Publish the final frame (if a viewer is there and it has not gone yet), say the
        run ended, and let go of the keys."""
        now = time.monotonic()
        if self._seen is not None and self._seen[0] != self._sent and self.rate(now) > 0:
            self._publish(*self._seen, now)
        self.status("ended", message)
        for entity in (self._frames, self._rates, self._queryable):
            entity.undeclare()
