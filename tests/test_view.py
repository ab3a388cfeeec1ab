"""The live view's server side (docs/view.md), without a browser: the frame layout (with
the controller's telemetry) and its strict decoding, the page and the WebSocket, a live
run's frames (with the view attached the trajectory keeps its bits), a run without a
pattern (no band, no curve, no in-band fraction; its telemetry live and replayed), a
record replayed, and bad input: malformed frames counted and skipped, a slow tab losing
frames, a damaged record said, a run that is not there named within 5 s, `deploy --view`
waiting for its run on one session. tests/test_view_browser.py drives the page itself."""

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
from fluidswarm.orchestrator.sim.frames import Frames, Tee
from fluidswarm.orchestrator.sim.inproc import inproc_engine
from fluidswarm.orchestrator.view import frame as vf
from fluidswarm.orchestrator.view.live import attached
from fluidswarm.orchestrator.view.scene import build_scene
from fluidswarm.orchestrator.view.server import Tab, ViewServer
from fluidswarm.orchestrator.view.sources import LiveSource, RecordSource

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = ROOT / "scenarios" / "fig3_circle_obstacle.toml"
CONSENSUS = ROOT / "scenarios" / "consensus_grid.toml"


LINKS = np.array([[0, 1], [1, 0], [4, 2]], np.uint16)  # (receiver, sender)
TELEMETRY = np.array(
    [[1.5, -2.0], [np.nan, 0.25], [3.0, np.nan], [1e39, -1e39], [0.0, 7.0]]
)  # (n, k): NaN not computed yet; 1e39 is beyond float32's range


def a_frame(
    n: int = 5, m: int = 1, links: np.ndarray = LINKS, telemetry: np.ndarray | None = None
) -> vf.Frame:
    rng = np.random.default_rng(1)
    tele = TELEMETRY[:n] if telemetry is None else telemetry
    return vf.Frame(
        tick=42, t=0.42, x=rng.normal(size=(n, 2)), state=np.arange(n, dtype=np.uint8) % 4,
        movers=np.ones((m, 2)), components=3, in_band=0.5, ticks_per_second=12.5, links=links,
        telemetry=tele,
    )  # fmt: skip


def test_a_frame_goes_through_its_bytes_and_back() -> None:
    f = a_frame()
    payload = vf.encode_frame(f)
    assert payload[:4] == b"FSV3"
    assert len(payload) == vf.frame_bytes(5, 1, 3, 2) == 44 + 9 * 5 + 8 + 4 * 3 + 4 * 2 * 5
    g = vf.decode_frame(payload, 5, 2)
    assert (g.tick, g.t, g.components, g.in_band, g.ticks_per_second) == (42, 0.42, 3, 0.5, 12.5)
    assert g.control_age_ms is None  # NaN on the wire: not real time
    assert np.array_equal(g.x, f.x.astype(np.float32)) and np.array_equal(g.state, f.state)
    assert np.array_equal(g.movers, f.movers) and np.array_equal(g.links, LINKS)
    # The telemetry: (n, k) float32, NaN kept (not computed yet), a value beyond float32's
    # range sent as the largest float32 of its sign (an infinity would be malformed).
    big = np.finfo(np.float32).max
    want = np.where(np.abs(TELEMETRY) > big, np.sign(TELEMETRY) * big, TELEMETRY)
    assert g.telemetry.shape == (5, 2) and g.telemetry.dtype == np.float32
    assert np.array_equal(g.telemetry, want.astype(np.float32), equal_nan=True)
    # Column by column after the mover offsets: the page reads each as a Float32Array.
    at = 44 + 8 * 5 + 8
    column = np.frombuffer(payload, "<f4", count=5, offset=at + 4 * 5)
    assert np.array_equal(column, g.telemetry[:, 1], equal_nan=True) and at % 4 == 0
    bare = vf.decode_frame(vf.encode_frame(a_frame(links=vf.NO_LINKS)), 5)  # e.g. a replay
    assert bare.links.shape == (0, 2) and np.array_equal(bare.state, f.state)
    none = vf.decode_frame(vf.encode_frame(a_frame(telemetry=vf.NO_TELEMETRY)), 5, 0)
    assert none.telemetry.shape == (5, 0)  # a controller that reports nothing


def _bad_frames() -> dict[str, bytes]:
    good = vf.encode_frame(a_frame())
    head = bytearray(good)
    nan_x = bytearray(good)
    nan_x[44:48] = np.float32(np.nan).tobytes()
    bad_state = bytearray(good)
    bad_state[-1] = vf.STATES  # one past the last code (adversary)
    telemetry = 44 + 8 * 5 + 8  # the telemetry columns
    inf_tele = bytearray(good)
    inf_tele[telemetry + 4 : telemetry + 8] = np.float32(np.inf).tobytes()
    minus_inf_tele = bytearray(good)
    minus_inf_tele[telemetry + 36 : telemetry + 40] = np.float32(-np.inf).tobytes()
    bad_link = bytearray(good)
    at = telemetry + 4 * 2 * 5  # the links' receivers
    bad_link[at : at + 2] = np.uint16(5).tobytes()  # robot 5 of 5 (0 to 4)
    head[0:4] = b"FSV2"  # the frame before telemetry: refused, not misread
    too_many = bytearray(vf.encode_frame(a_frame(telemetry=np.zeros((5, 33)))))
    return {
        "link": bytes(bad_link),
        "short": good[:20],
        "long": good + b"\0",
        "truncated": good[:-1],
        "magic": bytes(head),
        "not finite": bytes(nan_x),
        "state": bytes(bad_state),
        "robots": vf.encode_frame(a_frame(n=6, telemetry=np.zeros((6, 2)))),
        "telemetry infinite": bytes(inf_tele),
        "telemetry minus infinite": bytes(minus_inf_tele),
        "telemetry columns": vf.encode_frame(a_frame(telemetry=np.zeros((5, 3)))),
        "telemetry out of range": bytes(too_many),
    }


@pytest.mark.parametrize("kind", list(_bad_frames()))
def test_a_malformed_frame_is_refused_with_a_reason(kind: str) -> None:
    with pytest.raises(MalformedMessage) as err:
        vf.decode_frame(_bad_frames()[kind], 5, 2)
    assert str(err.value)


def test_the_telemetry_columns_are_checked_only_when_expected() -> None:
    assert vf.decode_frame(_bad_frames()["telemetry columns"], 5).telemetry.shape == (5, 3)
    with pytest.raises(MalformedMessage, match="3 telemetry values in a run of 2"):
        vf.decode_frame(_bad_frames()["telemetry columns"], 5, 2)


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
    from fluidswarm.fieldsvc.electrostatic import Field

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
    assert json.loads(got[0])["telemetry"] == ["rho"]  # the sph controller's density
    assert np.array_equal(frames[-1].telemetry, engine.telemetry.astype(np.float32))
    assert max(s["malformed"] for s in statuses) == 1
    assert statuses[-1]["state"] == "ended"


def test_the_scene_of_a_run_without_a_pattern_has_no_band_and_names_its_telemetry() -> None:
    scn = load_scenario(CONSENSUS)
    assert scn.pattern is None
    scene = json.loads(json.dumps(build_scene(scn, "live", telemetry=("value",))))
    assert (scene["band"], scene["curve"], scene["arrows"]) == ([], None, [])
    assert scene["states"] == ["alive", "off_band", "dead", "frozen", "adversary"]
    assert scene["telemetry"] == ["value"] and scene["n"] == 81
    assert scene["comm_range"] == 1.5 and scene["bounds"] == [0, 0, 10, 10]
    with_pattern = build_scene(load_scenario(SCENARIO), "replay", frames=3)
    assert with_pattern["band"] and with_pattern["curve"]["points"]
    assert with_pattern["telemetry"] == [] and with_pattern["states"][0] == "in_band"


SHORT_CONSENSUS = {"time.duration": 3}


def test_a_live_run_without_a_pattern_streams_its_telemetry_and_no_in_band_fraction() -> None:
    """consensus_grid in process, a tab asking 30 frames/s: the scene names the telemetry,
    every frame carries it (the robots' values, NaN never: they compute at tick 0) and no
    in-band fraction; frames with an infinite value or the wrong number of columns put on
    the frame key are counted malformed and never reach the tab."""
    scn = load_scenario(CONSENSUS, SHORT_CONSENSUS)
    engine = inproc_engine(scn, None)
    got: list[bytes | str] = []
    with attached(engine, scn, None, "127.0.0.1", 0, log=lambda line: None) as (publisher, srv):
        url = f"ws://127.0.0.1:{srv.port}/ws"
        client = threading.Thread(
            target=lambda: got.extend(asyncio.run(_receive(url, time.monotonic() + 60)))
        )
        client.start()
        while publisher.rate(time.monotonic()) < 30.0:
            time.sleep(0.02)
        good = vf.encode_frame(a_frame(n=81, m=0, links=vf.NO_LINKS, telemetry=np.zeros((81, 1))))
        infinite = bytearray(good)
        infinite[44 + 8 * 81 : 44 + 8 * 81 + 4] = np.float32(np.inf).tobytes()
        two = vf.encode_frame(a_frame(n=81, m=0, links=vf.NO_LINKS, telemetry=np.zeros((81, 2))))
        key = wire.view_key(scn.name, "frame")
        for bad in (bytes(infinite), two):
            publisher.session.put(key, bad)
        for _ in range(3):
            engine.run(ticks=10, sink=publisher)
            time.sleep(0.1)
    client.join(timeout=60)
    scene = json.loads(got[0])
    assert scene["telemetry"] == ["value"] and scene["band"] == [] and scene["curve"] is None
    frames = [vf.decode_frame(m, 81, 1) for m in got if isinstance(m, bytes)]
    statuses = [json.loads(m) for m in got[1:] if isinstance(m, str)]
    assert len(frames) >= 2 and frames[-1].tick == 30
    assert all(f.in_band is None and f.components is not None for f in frames)
    assert all(f.telemetry.shape == (81, 1) and np.isfinite(f.telemetry).all() for f in frames)
    assert np.array_equal(frames[-1].telemetry, engine.telemetry.astype(np.float32))
    assert np.ptp(frames[0].telemetry) > 0.5  # values uniform in [0, 1] at the start
    assert max(s["malformed"] for s in statuses) == 2
    assert statuses[-1]["state"] == "ended"


def test_a_live_source_drops_and_counts_malformed_telemetry() -> None:
    """The server's side alone: a frame with an infinite telemetry value, or with more
    columns than the scene names, is counted and not offered; NaN (not computed) passes."""
    session = zenoh.open(zenohconf.local_config())
    try:
        scene = {"n": 5, "telemetry": ["a", "b"]}
        source = LiveSource(session, "telemetry-check", scene)
        key = wire.view_key("telemetry-check", "frame")
        bad = _bad_frames()
        for payload in (
            bad["telemetry infinite"],
            bad["telemetry columns"],
            vf.encode_frame(a_frame()),
        ):
            session.put(key, payload)
        deadline = time.monotonic() + 10
        while source.frames.ok + source.frames.malformed < 3 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert (source.frames.ok, source.frames.malformed) == (1, 2)
        source.close()
    finally:
        session.close()


@pytest.fixture(scope="module")
def consensus_record(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """consensus_grid in process, 3 s, robots 3 and 7 killed at 0.5 s."""
    out = tmp_path_factory.mktemp("consensus")
    argv = ["run", str(CONSENSUS), "--out", str(out), "--quiet", "--set", "time.duration=3",
            "--set", 'faults=[{kind="kill", at=0.5, robots=[3, 7]}]']  # fmt: skip
    assert cli.main(argv) == 0
    return out


def test_a_consensus_record_replays_with_its_telemetry(consensus_record: Path) -> None:
    source = RecordSource(consensus_record)
    traj = load_trajectory(consensus_record)
    scene = source.scene
    assert scene["telemetry"] == ["value"] and scene["band"] == [] and scene["curve"] is None
    assert scene["notes"] == [] and scene["frames"] == len(traj["t"]) == len(source.frames)
    frames = [vf.decode_frame(b, 81, 1) for b in source.frames]
    want = traj["telemetry"].astype(np.float32)
    assert all(np.array_equal(f.telemetry, want[k]) for k, f in enumerate(frames))
    assert all(f.in_band is None for f in frames)  # no pattern: no in-band fraction
    assert frames[0].state[3] == 0 and frames[-1].state[3] == 2  # alive (code 0), then dead
    assert set(frames[0].state.tolist()) == {0}  # no band: none is "off band"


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
    from fluidswarm.fieldsvc.electrostatic import Field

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
