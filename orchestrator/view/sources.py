"""Where a view server's frames come from (docs/view.md): a run, over zenoh, or a record.

A source has a `scene` (the JSON of docs/view.md) and `feed(client)`, which sends a
browser tab what it should get: a live source hands every tab the newest frame as it
comes (the tab's slot may drop frames, the source never waits), a record source sends a
tab every frame of the record in order.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import threading
import time
import zipfile
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import zenoh

from fluidswarm.common import wire
from fluidswarm.common.errors import EmulationError
from fluidswarm.common.graph import component_series
from fluidswarm.common.movers import MoverPath
from fluidswarm.common.scenario import Scenario
from fluidswarm.orchestrator.lab.record import (
    LEDGER_JSON,
    load_trajectory,
    read_json,
    record_scenario,
)
from fluidswarm.orchestrator.lab.states import alive_in_band, robot_states
from fluidswarm.orchestrator.view.frame import (
    DEFAULT_HZ,
    Frame,
    decode_frame,
    encode_frame,
    encode_rate,
)
from fluidswarm.orchestrator.view.scene import build_scene, mover_offsets

SCENE_TIMEOUT_S = 5.0
"""How long `fluidswarm view --connect` waits for the run's scene."""
MAX_SCENE_BYTES = 8 * 1024 * 1024
MAX_STATUS_BYTES = 4096


class Client(Protocol):
    """One browser tab, as the server keeps it."""

    hz: float
    rate_changed: asyncio.Event

    def offer(self, frame: bytes) -> None:
        """The newest frame: replaces one the tab has not taken yet."""

    def say(self, message: dict[str, Any]) -> None:
        """A JSON message, queued (never dropped)."""

    async def send_now(self, message: bytes | str) -> None:
        """Send a frame (or a JSON text) and wait until it is written, in order (replay:
        every frame counts)."""


class Source(Protocol):
    scene: dict[str, Any]

    async def feed(self, client: Client) -> None:
        """Serve `client` until it goes (or, for a record, until all is sent)."""


class LiveSource:
    """Frames of run `run` on a zenoh session: validated, counted, fanned out to tabs.

    `scene` None: asked of the run's orchestrator (EmulationError "no run ..." if it does
    not answer within SCENE_TIMEOUT_S)."""

    def __init__(
        self,
        session: zenoh.Session,
        run: str,
        scene: dict[str, Any] | None = None,
        where: str = "this session",
    ) -> None:
        self.session, self.run = session, run
        self.scene = scene if scene is not None else fetch_scene(session, run, where)
        self.n = int(self.scene["n"])
        names = self.scene.get("telemetry")
        self.telemetry = len(names) if isinstance(names, list) else None  # None: any
        self.frames = wire.MessageCounts()
        self.statuses = wire.MessageCounts()
        self.state: dict[str, Any] = {"state": "waiting", "message": "no frame yet"}
        self._clients: set[Client] = set()
        self._lock = threading.Lock()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._subs = [
            session.declare_subscriber(wire.view_key(run, "frame"), self._frame),
            session.declare_subscriber(wire.view_key(run, "status"), self._status),
        ]

    def _frame(self, sample: zenoh.Sample) -> None:
        """zenoh's thread: a frame is checked here, so no tab ever gets a malformed one."""
        payload = bytes(sample.payload)
        if self.frames.take(lambda p: decode_frame(p, self.n, self.telemetry), payload) is None:
            return
        if self.state["state"] == "waiting":
            self.state = {"state": "running", "message": ""}
        self._post(lambda: [c.offer(payload) for c in self._clients])

    def _status(self, sample: zenoh.Sample) -> None:
        message = self.statuses.take(decode_status, bytes(sample.payload))
        if message is not None:
            self.state = message
            self._post(self._tell_all)

    def _post(self, job: Any) -> None:
        loop = self._loop
        if loop is not None and not loop.is_closed():
            try:
                loop.call_soon_threadsafe(job)
            except RuntimeError:  # the loop closed in between: the server is stopping
                pass

    def status(self) -> dict[str, Any]:
        return {
            "type": "status",
            **self.state,
            "malformed": self.frames.malformed,
            "frames": self.frames.ok,
        }

    def _tell_all(self) -> None:
        for c in self._clients:
            c.say(self.status())

    async def feed(self, client: Client) -> None:
        self._loop = asyncio.get_running_loop()
        self._clients.add(client)
        try:
            client.say(self.status())
            while True:  # the rate request and the counts: every second, and at a new rate
                hz = max((c.hz for c in self._clients), default=DEFAULT_HZ)
                self.session.put(wire.view_key(self.run, "rate"), encode_rate(hz))
                client.say(self.status())
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(client.rate_changed.wait(), 1.0)
                client.rate_changed.clear()
        finally:
            self._clients.discard(client)

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()


def decode_status(payload: bytes) -> dict[str, Any]:
    message = wire.decode_map(payload, MAX_STATUS_BYTES)
    wire.require_keys(message, {"state", "message"})
    if message["state"] not in ("running", "ended") or not isinstance(message["message"], str):
        raise wire.MalformedMessage(f"status {message['state']!r} is not running or ended")
    return {"state": message["state"], "message": message["message"]}


def fetch_scene(
    session: zenoh.Session, run: str, where: str, wait_s: float = SCENE_TIMEOUT_S
) -> dict[str, Any]:
    """The scene run `run`'s orchestrator answers, or EmulationError after wait_s."""
    deadline = time.monotonic() + wait_s
    while time.monotonic() < deadline:
        left = max(0.1, deadline - time.monotonic())
        for reply in session.get(wire.view_key(run, "scene"), timeout=min(1.0, left)):
            if reply.ok is None:
                continue
            payload = bytes(reply.ok.payload)
            if len(payload) <= MAX_SCENE_BYTES:
                try:
                    scene = json.loads(payload)
                except ValueError:
                    continue
                if isinstance(scene, dict) and isinstance(scene.get("n"), int):
                    return scene
        time.sleep(0.1)
    raise EmulationError(
        f"no run {run} at {where} (no orchestrator answered its scene within "
        f"{wait_s:g} s; is the run started with --engine processes, and its name "
        "the scenario's name?)"
    )


class RecordSource:
    """A run record's frames, for replay; what is missing is said in the scene's notes."""

    def __init__(self, record: Path, field: Any = None) -> None:
        scn = record_scenario(record)  # RecordError when there is nothing to show at all
        notes: list[str] = []
        try:
            traj = load_trajectory(record)
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as err:
            notes.append(f"the trajectory could not be read ({err.__class__.__name__}: {err})")
            traj = None
        if traj is not None and not traj["complete"]:
            notes.append(
                f"the run did not complete: showing the {len(traj['t'])} frames it flushed"
            )
        ledger = read_json(record / LEDGER_JSON)
        if ledger is None:
            notes.append(f"{LEDGER_JSON} is missing or unreadable: dead robots are not shown")
        self.frames = [] if traj is None else record_frames(scn, traj, ledger)
        if traj is not None and not self.frames:
            notes.append("the record holds no frame yet")
        names = () if traj is None else _telemetry_names(traj)
        self.scene = build_scene(scn, "replay", field, len(self.frames), notes, telemetry=names)

    async def feed(self, client: Client) -> None:
        for frame in self.frames:
            await client.send_now(frame)
        loaded = {"type": "status", "state": "loaded", "message": "", "malformed": 0}
        await client.send_now(json.dumps(loaded | {"frames": len(self.frames)}))


def _telemetry_names(traj: dict[str, Any]) -> tuple[str, ...]:
    """The names of a trajectory's telemetry columns (by number if they do not match)."""
    names, m = tuple(traj["telemetry_names"]), traj["telemetry"].shape[-1]
    return names if len(names) == m else tuple(f"telemetry {k}" for k in range(m))


def record_frames(scn: Scenario, traj: dict[str, Any], ledger: Any) -> list[bytes]:
    """Every recorded frame of `traj` as view frames, with the states the figures use and
    the recorded telemetry (no in-band fraction without a pattern)."""
    tick, t, x, telemetry = traj["tick"], traj["t"], traj["x"], traj["telemetry"]
    if not len(t):
        return []
    states = robot_states(scn, ledger, tick, x)
    count, _ = component_series(x, scn.control.comm_range)
    paths = [MoverPath(m) for m in scn.domain.movers]
    out = []
    for f in range(len(t)):
        frame = Frame(
            tick=int(tick[f]), t=float(t[f]), x=x[f], state=states[f].astype(np.uint8),
            movers=mover_offsets(paths, float(t[f])), components=int(count[f]),
            in_band=alive_in_band(states[f]) if scn.pattern is not None else None,
            telemetry=telemetry[f],
        )  # fmt: skip
        out.append(encode_frame(frame))
    return out
