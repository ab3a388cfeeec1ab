"""The live view's server side (docs/view.md), without a browser: the frame layout and
its strict decoding, the page and the WebSocket, a live run's frames (with the view
attached the trajectory keeps its bits), a record replayed, and bad input: malformed
frames counted and skipped, a slow tab losing frames, a damaged record said, a run that
is not there named within 5 s, `deploy --view` waiting for its run on one session.
tests/test_view_browser.py drives the page itself."""

from __future__ import annotations

import asyncio
import json
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest
import zenoh
from browser import fluidswarm, wait_until_served
from loopback import free_endpoint, free_port
from websockets.asyncio.client import connect

from fluidswarm.common import wire, zenohconf
from fluidswarm.common.errors import EmulationError, RecordError
from fluidswarm.common.scenario import load_scenario
from fluidswarm.common.wire import MalformedMessage
from fluidswarm.orchestrator import cli
from fluidswarm.orchestrator.lab.record import load_trajectory
from fluidswarm.orchestrator.sim.engine import Frames, Tee
from fluidswarm.orchestrator.sim.inproc import inproc_engine
from fluidswarm.orchestrator.view import frame as vf
from fluidswarm.orchestrator.view.live import attached
from fluidswarm.orchestrator.view.server import Tab, ViewServer
from fluidswarm.orchestrator.view.sources import RecordSource

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = ROOT / "scenarios" / "fig3_circle_obstacle.toml"


LINKS = np.array([[0, 1], [1, 0], [4, 2]], np.uint16)  # (receiver, sender)


def a_frame(n: int = 5, m: int = 1, links: np.ndarray = LINKS) -> vf.Frame:
    rng = np.random.default_rng(1)
    return vf.Frame(
        tick=42, t=0.42, x=rng.normal(size=(n, 2)), state=np.arange(n, dtype=np.uint8) % 4,
        movers=np.ones((m, 2)), components=3, in_band=0.5, ticks_per_second=12.5, links=links,
    )  # fmt: skip


def test_a_frame_goes_through_its_bytes_and_back() -> None:
    f = a_frame()
    payload = vf.encode_frame(f)
    assert len(payload) == vf.frame_bytes(5, 1, 3) == 40 + 9 * 5 + 8 + 4 * 3
    g = vf.decode_frame(payload, 5)
    assert (g.tick, g.t, g.components, g.in_band, g.ticks_per_second) == (42, 0.42, 3, 0.5, 12.5)
    assert g.control_age_ms is None  # NaN on the wire: not real time
    assert np.array_equal(g.x, f.x.astype(np.float32)) and np.array_equal(g.state, f.state)
    assert np.array_equal(g.movers, f.movers) and np.array_equal(g.links, LINKS)
    bare = vf.decode_frame(vf.encode_frame(a_frame(links=vf.NO_LINKS)), 5)  # e.g. a replay
    assert bare.links.shape == (0, 2) and np.array_equal(bare.state, f.state)


def _bad_frames() -> dict[str, bytes]:
    good = vf.encode_frame(a_frame())
    head = bytearray(good)
    nan_x = bytearray(good)
    nan_x[40:44] = np.float32(np.nan).tobytes()
    bad_state = bytearray(good)
    bad_state[-1] = 4
    bad_link = bytearray(good)
    at = 40 + 8 * 5 + 8  # the links' receivers
    bad_link[at : at + 2] = np.uint16(5).tobytes()  # robot 5 of 5 (0 to 4)
    head[0:4] = b"FSV1"  # the frame before links: refused, not misread
    return {
        "link": bytes(bad_link),
        "short": good[:20],
        "long": good + b"\0",
        "truncated": good[:-1],
        "magic": bytes(head),
        "not finite": bytes(nan_x),
        "state": bytes(bad_state),
        "robots": vf.encode_frame(a_frame(n=6)),
    }


@pytest.mark.parametrize("kind", list(_bad_frames()))
def test_a_malformed_frame_is_refused_with_a_reason(kind: str) -> None:
    with pytest.raises(MalformedMessage) as err:
        vf.decode_frame(_bad_frames()[kind], 5)
    assert str(err.value)


def test_rate_requests_are_checked_and_clipped() -> None:
    assert vf.decode_rate(vf.encode_rate(10)) == 10.0
    assert vf.decode_rate(vf.encode_rate(1000)) == vf.MAX_HZ
    for bad in (wire.encode({"hz": True}), wire.encode({"hz": -1.0}), b"\xc1", b""):
        with pytest.raises(MalformedMessage):
            vf.decode_rate(bad)


class FakeSocket:
    def __init__(self) -> None:
        self.sent: list[bytes | str] = []

    async def send(self, message: bytes | str) -> None:
        self.sent.append(message)


def test_a_slow_tab_loses_frames_and_keeps_every_status() -> None:
    async def go() -> FakeSocket:
        ws = FakeSocket()
        tab = Tab(ws)  # type: ignore[arg-type]
        for k in range(5):  # five frames before the tab's pump runs: only the newest goes
            tab.offer(bytes([k]))
        tab.say({"type": "status", "state": "running"})
        tab.hear('{"type": "rate", "hz": 25}')
        tab.hear("not json")
        pump = asyncio.create_task(tab.pump())
        await asyncio.sleep(0.05)
        pump.cancel()
        assert (tab.dropped, tab.hz, tab.malformed) == (4, 25.0, 1)
        return ws

    sent = asyncio.run(go()).sent
    assert sent == ['{"type": "status", "state": "running"}', bytes([4])]


@pytest.fixture
def record(killed_record: Path) -> Path:
    return killed_record


async def _receive(url: str, until: float, stop_after: int | None = None) -> list[bytes | str]:
    got: list[bytes | str] = []
    async with connect(url) as ws:
        await ws.send(json.dumps({"type": "rate", "hz": 30}))
        while time.monotonic() < until and (stop_after is None or len(got) < stop_after):
            try:
                got.append(await asyncio.wait_for(ws.recv(), until - time.monotonic()))
            except (TimeoutError, Exception):
                break
    return got


def test_a_record_replays_every_frame_with_the_states_of_the_figures(record: Path) -> None:
    server = ViewServer(RecordSource(record), port=0)
    url = server.start()
    try:
        assert server.host == "127.0.0.1"  # loopback unless --host
        page = urllib.request.urlopen(url, timeout=10).read().decode()
        assert "view.js" in page
        assert b"WebSocket" in urllib.request.urlopen(url + "view.js", timeout=10).read()
        with pytest.raises(urllib.error.HTTPError) as missing:
            urllib.request.urlopen(url + "nothing", timeout=10)
        assert missing.value.code == 404
        got = asyncio.run(_receive(url.replace("http", "ws") + "ws", time.monotonic() + 30, 43))
    finally:
        server.stop()
    scene = json.loads(got[0])
    traj = load_trajectory(record)
    assert (scene["type"], scene["mode"], scene["n"], scene["frames"]) == (
        "scene", "replay", 20, len(traj["t"]),
    )  # fmt: skip
    frames = [vf.decode_frame(b, 20) for b in got[1:-1]]
    assert [f.tick for f in frames] == traj["tick"].tolist()
    assert np.array_equal(frames[-1].x, traj["x"][-1].astype(np.float32))
    assert frames[0].state[3] != 2 and frames[-1].state[3] == 2 == frames[-1].state[7]  # killed
    assert json.loads(got[-1])["state"] == "loaded"


def test_a_damaged_record_says_what_is_missing_and_shows_what_it_can(
    record: Path, tmp_path: Path
) -> None:
    with pytest.raises(RecordError, match=r"scenario\.toml is missing"):
        RecordSource(tmp_path)
    damaged = tmp_path / "damaged"
    damaged.mkdir()
    for name in ("scenario.toml", "status.json"):
        (damaged / name).write_bytes((record / name).read_bytes())
    (damaged / "trajectory.npz").write_bytes((record / "trajectory.npz").read_bytes()[:300])
    source = RecordSource(damaged)
    notes = " ".join(source.scene["notes"])
    assert "trajectory could not be read" in notes and "ledger.json is missing" in notes
    assert source.frames == [] and source.scene["n"] == 20 and source.scene["domain"]


def test_a_live_run_streams_frames_and_keeps_its_bits() -> None:
    """The in-process engine with a viewer attached asking 30 frames/s: the frames come,
    a malformed one put on the frame key is counted and never reaches the tab, the run
    says it ended; the trajectory is that of the run without a view, bit for bit."""
    scn = load_scenario(SCENARIO, {"swarm.count": 20, "swarm.start.rows": 5,
                                   "swarm.start.cols": 4, "time.duration": 6})  # fmt: skip
    from fluidswarm.fieldsvc.field import Field

    field = Field.from_scenario(scn)
    plain, alone = Frames(every=10), inproc_engine(scn, field)
    for _ in range(6):  # the same run() calls as below, so the same frames are kept
        alone.run(ticks=100, sink=plain)

    viewed = Frames(every=10)
    engine = inproc_engine(scn, field)
    got: list[bytes | str] = []
    with attached(engine, scn, field, "127.0.0.1", 0, log=lambda line: None) as (publisher, srv):
        url = f"ws://127.0.0.1:{srv.port}/ws"
        client = threading.Thread(
            target=lambda: got.extend(asyncio.run(_receive(url, time.monotonic() + 60)))
        )
        client.start()
        while publisher.rate(time.monotonic()) < 30.0:  # the tab's request came
            time.sleep(0.02)
        publisher.session.put(wire.view_key(scn.name, "frame"), b"FSV1 not a frame")
        for _ in range(6):
            engine.run(ticks=100, sink=Tee(viewed, publisher))
            time.sleep(0.1)  # frames go at most 30 a second
    client.join(timeout=60)
    assert np.array_equal(viewed.arrays(0.01)["x"], plain.arrays(0.01)["x"])
    frames = [vf.decode_frame(m, 20) for m in got if isinstance(m, bytes)]
    statuses = [json.loads(m) for m in got[1:] if isinstance(m, str)]
    assert len(frames) >= 5 and all(f.x.shape == (20, 2) for f in frames)
    ticks = [f.tick for f in frames]
    assert ticks == sorted(ticks) and ticks[-1] == 600  # the last state goes at the end
    assert all(f.components is not None and 0 <= f.in_band <= 1 for f in frames)
    assert max(s["malformed"] for s in statuses) == 1
    assert statuses[-1]["state"] == "ended"


@pytest.mark.processes
def test_a_lock_step_run_shows_the_links_the_in_process_robots_hear(tmp_path: Path) -> None:
    """The links in the frames (who heard whom at the last control step) come from the
    orchestrator's replay of the robots' keyed radio decisions: a lock-step emulation's
    final frame holds exactly the links of the in-process run at that tick, under loss."""
    overrides = {"swarm.count": 6, "swarm.start.rows": 2, "swarm.start.cols": 3,
                 "time.duration": 2, "network.loss": 0.3}  # fmt: skip
    port = free_port()
    run = fluidswarm(
        "run", str(SCENARIO), "--out", str(tmp_path / "lockstep"), "--quiet",
        "--engine", "processes", "--view", str(port), "--view-wait", "120",
        *[a for k, v in overrides.items() for a in ("--set", f"{k}={v}")],
    )  # fmt: skip
    try:
        wait_until_served(f"http://127.0.0.1:{port}/", run)
        got = asyncio.run(_receive(f"ws://127.0.0.1:{port}/ws", time.monotonic() + 120))
        output, _ = run.communicate(timeout=120)
        assert run.returncode == 0, output
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
    scene = json.loads(got[0])
    assert scene["type"] == "scene" and scene["links"] is True
    frames = [vf.decode_frame(m, 6) for m in got if isinstance(m, bytes)]
    assert all(len(f.links) for f in frames if f.tick >= 10), [len(f.links) for f in frames]
    last = frames[-1]
    scn = load_scenario(SCENARIO, overrides)
    from fluidswarm.fieldsvc.field import Field

    engine = inproc_engine(scn, Field.from_scenario(scn))
    engine.run()
    assert last.tick == scn.ticks
    receiver, sender = engine.robots.radio.held_links()
    assert np.array_equal(last.links, np.column_stack([receiver, sender]))
    assert (last.links[:, 0] != last.links[:, 1]).all()  # nobody hears itself


def test_attaching_to_a_run_that_is_not_there_says_so_within_5_s(capsys) -> None:
    endpoint = free_endpoint()
    router = zenoh.open(zenohconf.router_config([endpoint]))
    try:
        start = time.monotonic()
        code = cli.main(["view", "--connect", endpoint, "--run", "nobody", "--port", "0"])
        took = time.monotonic() - start
    finally:
        router.close()
    assert code == 1
    assert f"no run nobody at {endpoint}" in capsys.readouterr().err
    assert took < 6.5


def test_deploy_view_waits_for_the_run_on_one_session(monkeypatch: pytest.MonkeyPatch) -> None:
    """`deploy --view`: the router comes up after the view starts waiting, the run's
    orchestrator later still; one client session asks for the scene until it comes (not
    a session a try), then the view is served and said."""
    from fluidswarm.orchestrator.view import remote

    monkeypatch.setattr(remote, "ASK_EVERY_S", 1.0)  # tries of 1 s, not 5: a quick test
    opened: list[zenoh.Session] = []
    asked: list[zenoh.Session] = []
    open_client, fetch_scene = remote.open_client, remote.fetch_scene

    def counted_open(*args: object) -> zenoh.Session:
        opened.append(open_client(*args))  # only a session that opened is counted
        return opened[-1]

    def counted_fetch(session: zenoh.Session, *args: object) -> dict:
        asked.append(session)
        return fetch_scene(session, *args)

    monkeypatch.setattr(remote, "open_client", counted_open)
    monkeypatch.setattr(remote, "fetch_scene", counted_fetch)
    endpoint, said = free_endpoint(), []
    view = remote.BackgroundView(endpoint, "later", "127.0.0.1", 0, ("", ""), said.append)
    view.start()
    router = orchestrator = None
    try:
        time.sleep(1.5)  # a try or two without a router
        assert not opened
        router = zenoh.open(zenohconf.router_config([endpoint]))
        deadline = time.monotonic() + 20
        while len(asked) < 3 and time.monotonic() < deadline:  # two tries without a run
            time.sleep(0.05)
        orchestrator = zenoh.open(zenohconf.client_config([endpoint]))
        scene = json.dumps({"n": 3}).encode()
        key = wire.view_key("later", "scene")
        queryable = orchestrator.declare_queryable(key, lambda q: q.reply(key, scene))
        while not said and time.monotonic() < deadline:
            time.sleep(0.05)
        assert said and said[0].startswith("view on http://127.0.0.1:"), said
        assert view.url is not None and said[0].startswith(f"view on {view.url}")
        assert len(opened) == 1 and len(asked) >= 3 and set(asked) == {opened[0]}
        queryable.undeclare()
    finally:
        view.stop()
        for session in (orchestrator, router):
            if session is not None:
                session.close()
    assert not view._thread.is_alive()


def test_view_arguments_are_checked(capsys) -> None:
    assert cli.main(["view"]) == 2
    assert "give a RECORD" in capsys.readouterr().err
    assert cli.main(["view", "--connect", "tcp/127.0.0.1:1"]) == 2
    assert "--connect needs --run" in capsys.readouterr().err


def test_a_port_in_use_is_an_error_that_names_it(record: Path) -> None:
    first = ViewServer(RecordSource(record), port=0)
    first.start()
    try:
        with pytest.raises(EmulationError, match=f"port {first.port}"):
            ViewServer(RecordSource(record), port=first.port).start()
    finally:
        first.stop()


def test_the_page_asks_the_default_rate_of_the_server() -> None:
    page = (ROOT / "orchestrator" / "view" / "page" / "index.html").read_text()
    assert f'<option value="{vf.DEFAULT_HZ:g}" selected>' in page
