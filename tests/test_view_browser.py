"""The live view in a real browser (Debian's chromium, headless, through selenium): the
page replays a record (sleeping between frames when slower than the screen), and follows
a lock-step emulation while it runs, with the links its robots heard, which keeps the
in-process trajectory's bits with the view attached. docs/view.md."""

from __future__ import annotations

import signal
from pathlib import Path

import numpy as np
import pytest
from browser import chromium, fluidswarm, wait_for, wait_until_served
from loopback import free_port

from fluidswarm.orchestrator import cli
from fluidswarm.orchestrator.lab.record import load_trajectory

pytestmark = [pytest.mark.processes, pytest.mark.browser]

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = ROOT / "scenarios" / "fig3_circle_obstacle.toml"
SMALL = ["swarm.count=20", "swarm.start.rows=5", "swarm.start.cols=4", "time.duration=3"]
KILL = 'faults=[{kind="kill", at=1.0, robots=[3, 7]}]'
SIX = ["swarm.count=6", "swarm.start.rows=2", "swarm.start.cols=3", "time.duration=8"]


def sets(overrides: list[str]) -> list[str]:
    return [a for s in overrides for a in ("--set", s)]


def test_the_page_replays_a_record(tmp_path: Path) -> None:
    record = tmp_path / "record"
    argv = ["run", str(SCENARIO), "--out", str(record), "--quiet", "--record-every", "5"]
    assert cli.main(argv + sets([*SMALL, KILL])) == 0
    port = free_port()
    server = fluidswarm("view", str(record), "--port", str(port), "--for", "300")
    try:
        url = f"http://127.0.0.1:{port}/"
        wait_until_served(url, server)
        with chromium() as driver:
            driver.get(url + "?autoplay=1&speed=4&links=1")
            state = wait_for(driver, lambda s: s["loaded"] and s["framesDrawn"] >= 10, 60)
            assert state["mode"] == "replay" and state["n"] == 20
            assert state["drawnRobots"] == 20 and state["malformed"] == 0
            assert state["drawnLinks"] == 0  # a record keeps no links: the box is off
            assert state["framesReceived"] == len(load_trajectory(record)["t"])
            assert any("dead" in e for e in state["events"]), state["events"]
            end = wait_for(driver, lambda s: not s["playing"], 60)  # stops at the end
            assert end["tick"] == 300 and end["frameIndex"] == end["framesReceived"] - 1
            shot = tmp_path / "replay.png"
            driver.save_screenshot(str(shot))
            assert shot.stat().st_size > 20_000  # a drawn page, not a blank one
            # Slower than the screen (a frame every 0.2 s): the page sleeps between
            # frames instead of turning its loop at every refresh (12 turns a frame).
            driver.get(url + "?autoplay=1&speed=0.25")
            a = wait_for(driver, lambda s: s["loaded"] and s["framesDrawn"] >= 2, 60)
            b = wait_for(driver, lambda s: s["framesDrawn"] >= a["framesDrawn"] + 12, 60)
            turns, drawn = b["loopTurns"] - a["loopTurns"], b["framesDrawn"] - a["framesDrawn"]
            assert turns <= 5 * drawn, (a, b)
        server.send_signal(signal.SIGTERM)
        assert server.wait(timeout=30) == 0
    finally:
        if server.poll() is None:
            server.kill()
            server.wait()


def test_the_page_follows_a_lock_step_run_which_keeps_its_bits(tmp_path: Path) -> None:
    port = free_port()
    out = tmp_path / "lockstep"
    run = fluidswarm(
        "run", str(SCENARIO), "--out", str(out), "--quiet", "--engine", "processes",
        "--view", str(port), "--view-wait", "120", *sets(SIX),
    )  # fmt: skip
    try:
        url = f"http://127.0.0.1:{port}/"
        wait_until_served(url, run)
        with chromium() as driver:
            driver.get(url + "?links=1")
            first = wait_for(driver, lambda s: s["drawnRobots"] == 6 and s["tick"], 120)
            assert first["mode"] == "live"
            later = wait_for(driver, lambda s: s["tick"] > first["tick"] + 20, 60)
            assert later["framesDrawn"] > first["framesDrawn"]  # it advances as the run does
            assert 0 < later["drawnLinks"] <= 6 * 5  # who heard whom, drawn
            output, _ = run.communicate(timeout=300)
            assert run.returncode == 0, output
            ended = wait_for(driver, lambda s: (s["status"] or {}).get("state") == "ended", 10)
            assert ended["serverMalformed"] == 0 and ended["malformed"] == 0
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
    ref = tmp_path / "inproc"
    assert cli.main(["run", str(SCENARIO), "--out", str(ref), "--quiet", *sets(SIX)]) == 0
    a, b = load_trajectory(out), load_trajectory(ref)
    assert a["complete"] and np.array_equal(a["x"], b["x"]) and np.array_equal(a["v"], b["v"])
