"""The live view's costs (issue 13), in headless chromium (tests/support/browser.py):

1. overhead (`windows`, the default): one long lock-step emulation of fig3 (81 robot
   processes) with a browser tab on its view (`fluidswarm run --view`, --hz frames/s)
   and without, in alternate windows, ticks/s compared; (`overhead`) whole runs with and
   without, alternated, the engine loop's wall time (metrics.json `wall_seconds`);
2. replay: a 1,000-robot record (scenarios/swarm1000.toml, in process) replayed with
   `fluidswarm view RECORD` at ?speed=32&loop=1: the distinct frames drawn per second,
   counted in the page;
3. the screenshots of docs/view.md: the live view of an in-process fig3 run, and of one
   with 30% loss and the links each robot heard;
4. cost: the browser's CPU per frame drawn (the live view of an in-process fig3 run at
   --hz frames/s), for chromium settings compared side by side.

    python benchmarks/view_bench.py --only windows --windows 6 --hz 4
    python benchmarks/view_bench.py --only overhead --ticks 400 --pairs 4 --hz 4
    python benchmarks/view_bench.py --only replay
    python benchmarks/view_bench.py --only cost --setting default --setting="--window-size=640,480"

Needs chromium, chromedriver and selenium (like the browser tests). Prints JSON lines.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests" / "support"))

from browser import chromium, fluidswarm, view_state, wait_for, wait_until_served  # noqa: E402
from loopback import free_port  # noqa: E402
from websockets.asyncio.client import connect  # noqa: E402

from fluidswarm.orchestrator.view.frame import decode_frame  # noqa: E402

FIG3 = ROOT / "scenarios" / "fig3_circle_obstacle.toml"
SWARM1000 = ROOT / "scenarios" / "swarm1000.toml"
SCREENSHOT = ROOT / "docs" / "img" / "view_fig3.png"
SCREENSHOT_LINKS = ROOT / "docs" / "img" / "view_links.png"


def lockstep(out: Path, ticks: int, view: bool, hz: int) -> float:
    """The engine loop's wall seconds of a fig3 lock-step emulation of `ticks` ticks."""
    argv = ["run", str(FIG3), "--out", str(out), "--quiet", "--engine", "processes"]
    argv += ["--set", f"time.duration={ticks / 100:g}"]
    if not view:
        proc = fluidswarm(*argv)
        output, _ = proc.communicate()
    else:
        port = free_port()
        proc = fluidswarm(*argv, "--view", str(port), "--view-wait", "300")
        wait_until_served(f"http://127.0.0.1:{port}/", proc)
        with chromium() as driver:
            driver.get(f"http://127.0.0.1:{port}/?hz={hz}")
            output, _ = proc.communicate()
            state = view_state(driver)
            print(json.dumps({"view_frames_drawn": state["framesDrawn"]}), flush=True)
    if proc.returncode != 0:
        raise SystemExit(output)
    return json.loads((out / "metrics.json").read_text())["wall_seconds"]


def overhead(ticks: int, pairs: int, hz: int) -> None:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(pairs):
            order = (False, True) if k % 2 == 0 else (True, False)
            wall = {v: lockstep(Path(tmp) / f"r{k}{v}", ticks, v, hz) for v in order}
            rows.append(wall[True] / wall[False])
            print(json.dumps({"pair": k, "plain_s": wall[False], "viewed_s": wall[True],
                              "ratio": rows[-1]}), flush=True)  # fmt: skip
    print(json.dumps({"hz": hz, "overhead_median": statistics.median(rows) - 1.0, "pairs": pairs}))


def overhead_windows(windows: int, window_s: float, hz: int, nice: int, client: str) -> None:
    """One long lock-step fig3 emulation; a chromium tab on its view for `window_s`, then
    on about:blank for as long, `windows` times: the run's ticks/s in the windows with the
    tab against those without (a probe asking 1 frame/s reads the tick throughout; its
    cost is in both). Windows side by side in one run cancel the machine's drift."""
    port = free_port()
    url = f"http://127.0.0.1:{port}/"
    with tempfile.TemporaryDirectory() as tmp:
        run = fluidswarm("run", str(FIG3), "--out", str(Path(tmp) / "fig3"), "--quiet",
                         "--engine", "processes", "--set", "time.duration=10000",
                         "--view", str(port), "--view-wait", "600")  # fmt: skip
        samples: list[tuple[float, int]] = []
        try:
            wait_until_served(url, run)
            probe = threading.Thread(target=_probe, args=(url, samples), daemon=True)
            probe.start()
            while len(samples) < 3:
                time.sleep(0.5)
            spans: dict[bool, list[tuple[float, float]]] = {True: [], False: []}
            cores: dict[bool, list[float]] = {True: [], False: []}  # the browser's CPU
            with contextlib.ExitStack() as stack:
                driver = stack.enter_context(chromium(nice)) if client == "chromium" else None
                for k in range(2 * windows):
                    viewed = k % 2 == 0
                    start, cpu0 = time.monotonic(), browser_cpu()
                    if driver is not None:
                        driver.get(f"{url}?hz={hz}" if viewed else "about:blank")
                        time.sleep(window_s)
                    elif viewed:  # a tab that only receives: the server's and publisher's side
                        _probe(url, [], hz, window_s)
                    else:
                        time.sleep(window_s)
                    spans[viewed].append((start + 2.0, time.monotonic()))  # 2 s to settle
                    cores[viewed].append((browser_cpu() - cpu0) / (time.monotonic() - start))
        finally:
            run.send_signal(signal.SIGINT)
            try:
                run.communicate(timeout=120)
            except subprocess.TimeoutExpired:
                run.kill()
                run.communicate()
    rate = {v: [_rate(samples, a, b) for a, b in spans[v]] for v in spans}
    print(
        json.dumps(
            {
                "hz": hz,
                "windows": windows,
                "window_s": window_s,
                "ticks_per_s_viewed": rate[True],
                "ticks_per_s_plain": rate[False],
                "browser_cores_viewed": cores[True],
                "browser_cores_plain": cores[False],
            }
        )
    )
    slowdown = statistics.median(rate[False]) / statistics.median(rate[True]) - 1.0
    paired = paired_overheads(rate[True], rate[False])
    print(json.dumps({"hz": hz, "client": client, "overhead_windows_median": slowdown,
                      "overhead_paired_median": statistics.median(paired),
                      "overhead_paired_mean": statistics.fmean(paired),
                      "overhead_paired_sem": statistics.stdev(paired) / math.sqrt(len(paired)),
                      "overhead_paired": paired}))  # fmt: skip


def paired_overheads(viewed: list[float], plain: list[float]) -> list[float]:
    """Each viewed window's slowdown against the mean of the plain windows on either side
    of it (windows alternate viewed, plain, viewed, ...): the machine's drift over minutes
    cancels within a pair, which a median over all windows does not do."""
    out = []
    for k, v in enumerate(viewed):
        around = plain[max(0, k - 1) : k + 1]  # plain k-1 ran just before, plain k just after
        out.append(statistics.fmean(around) / v - 1.0)
    return out


def _probe(
    url: str, samples: list[tuple[float, int]], hz: float = 1.0, seconds: float = math.inf
) -> None:
    """(monotonic time, tick) of every frame a tab asking `hz` gets, for `seconds` or until
    the run ends."""

    async def watch() -> None:
        end = time.monotonic() + seconds
        async with connect(url.replace("http", "ws") + "ws") as ws:
            await ws.send(json.dumps({"type": "rate", "hz": hz}))
            last = time.monotonic()
            while (left := end - time.monotonic()) > 0:
                message = await asyncio.wait_for(ws.recv(), min(left, 2.0))
                if isinstance(message, bytes):
                    samples.append((time.monotonic(), decode_frame(message).tick))
                if time.monotonic() - last > 1.0:  # the request lasts 5 s: renew it
                    await ws.send(json.dumps({"type": "rate", "hz": hz}))
                    last = time.monotonic()

    with contextlib.suppress(Exception):
        asyncio.run(watch())


def browser_cpu() -> float:
    """CPU seconds (user + system) of every chromium process so far."""
    total = 0
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            # NUL-separated, or one string with spaces where chromium rewrote its title
            program = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")[0].split(b" ")[0]
            if not program.rsplit(b"/", 1)[-1].startswith(b"chromium"):
                continue  # chromedriver is not the browser
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        total += int(fields[11]) + int(fields[12])
    return total / os.sysconf("SC_CLK_TCK")


def _rate(samples: list[tuple[float, int]], a: float, b: float) -> float:
    """Ticks per second between the first and last sample inside [a, b]."""
    inside = [(t, k) for t, k in samples if a <= t <= b]
    (t0, k0), (t1, k1) = inside[0], inside[-1]
    return (k1 - k0) / (t1 - t0)


def replay(seconds: float) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        record = Path(tmp) / "swarm1000"
        run = fluidswarm("run", str(SWARM1000), "--out", str(record), "--quiet",
                         "--set", "time.duration=10")  # fmt: skip
        output, _ = run.communicate()
        if run.returncode != 0:
            raise SystemExit(output)
        port = free_port()
        server = fluidswarm("view", str(record), "--port", str(port), "--no-arrows")
        try:
            wait_until_served(f"http://127.0.0.1:{port}/", server)
            with chromium() as driver:
                driver.get(f"http://127.0.0.1:{port}/?autoplay=1&speed=32&loop=1")
                wait_for(driver, lambda s: s["loaded"] and s["framesDrawn"] > 10, 120)
                fps = []
                for _ in range(int(seconds)):
                    time.sleep(1.0)
                    fps.append(view_state(driver)["fps"])
                state = view_state(driver)
        finally:
            server.terminate()
            server.wait()
    print(json.dumps({"replay_robots": state["drawnRobots"], "frames": state["framesReceived"],
                      "fps_median": statistics.median(fps), "fps_min": min(fps)}))  # fmt: skip


def cost(seconds: float, settings: list[str], rounds: int, hz: int) -> None:
    """The browser's CPU per frame drawn: the live view of an in-process fig3 run (it
    publishes at the rate the page asks, --hz); for each setting ("default", or extra
    chromium flags separated by spaces), `rounds` times, settings alternated. CPU
    seconds of chromium's processes from /proc, not wall time: other jobs on the machine
    do not change it much."""
    port = free_port()
    results: dict[str, list[float]] = {name: [] for name in settings}
    with tempfile.TemporaryDirectory() as tmp:
        run = fluidswarm("run", str(FIG3), "--out", str(Path(tmp) / "fig3"), "--quiet",
                         "--set", "time.duration=100000", "--view", str(port),
                         "--view-wait", "600")  # fmt: skip
        try:
            wait_until_served(f"http://127.0.0.1:{port}/", run)
            for _ in range(rounds):
                for name in settings:
                    results[name].append(_cost_once(port, name, seconds, hz))
                    print(json.dumps({"setting": name, "ms_per_frame": results[name][-1]}),
                          flush=True)  # fmt: skip
        finally:
            run.kill()
            run.communicate()
    for name, ms in results.items():
        print(json.dumps({"setting": name, "hz": hz, "ms_per_frame_median": statistics.median(ms),
                          "rounds": ms}))  # fmt: skip


def _cost_once(port: int, setting: str, seconds: float, hz: int) -> float:
    """Milliseconds of chromium CPU per frame drawn over `seconds` of the live view."""
    extra = () if setting == "default" else tuple(setting.split())
    with chromium(extra=extra) as driver:
        driver.get(f"http://127.0.0.1:{port}/?hz={hz}")
        wait_for(driver, lambda s: s["framesDrawn"] > 2 * hz, 120)
        drawn0, cpu0 = view_state(driver)["framesDrawn"], browser_cpu()
        time.sleep(seconds)
        drawn, cpu = view_state(driver)["framesDrawn"] - drawn0, browser_cpu() - cpu0
    return 1000 * cpu / max(drawn, 1)


def screenshot(at_tick: int, shot: Path, query: str = "", overrides: tuple[str, ...] = ()) -> None:
    """The live view of an in-process fig3 run at `at_tick`, saved to `shot`."""
    port = free_port()
    with tempfile.TemporaryDirectory() as tmp:
        run = fluidswarm("run", str(FIG3), "--out", str(Path(tmp) / "fig3"), "--quiet",
                         *[a for o in overrides for a in ("--set", o)],
                         "--view", str(port), "--view-wait", "300")  # fmt: skip
        try:
            wait_until_served(f"http://127.0.0.1:{port}/", run)
            with chromium() as driver:
                driver.set_window_size(1400, 900)
                driver.get(f"http://127.0.0.1:{port}/{query}")
                wait_for(driver, lambda s: (s["tick"] or 0) >= at_tick, 300)
                driver.save_screenshot(str(shot))
            run.communicate()
        finally:
            if run.poll() is None:
                run.kill()
                run.wait()
    print(json.dumps({"screenshot": str(shot.relative_to(ROOT)), "tick": at_tick}))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", choices=("overhead", "windows", "replay", "screenshot", "cost"))
    parser.add_argument(
        "--setting",
        action="append",
        help='cost: "default" or extra chromium flags (--setting="--flag ..."); repeat to '
        "compare (default: default)",
    )
    parser.add_argument("--rounds", type=int, default=3, help="cost: rounds per setting (3)")
    parser.add_argument("--windows", type=int, default=6, help="windows: tab on/off pairs (6)")
    parser.add_argument("--nice", type=int, default=0, help="windows: the browser's niceness")
    parser.add_argument(
        "--client",
        choices=("chromium", "python"),
        default="chromium",
        help="windows: the tab, chromium or a receive-only websocket client",
    )
    parser.add_argument("--window-s", type=float, default=15.0, help="windows: seconds each")
    parser.add_argument("--ticks", type=int, default=400, help="lock-step ticks per run (400)")
    parser.add_argument("--pairs", type=int, default=2, help="runs with and without (2)")
    parser.add_argument("--hz", type=int, default=4, help="overhead: the rate the tab asks (4)")
    parser.add_argument("--seconds", type=float, default=10, help="replay: seconds counted")
    parser.add_argument("--at-tick", type=int, default=3000, help="screenshot: the tick (3000)")
    args = parser.parse_args()
    if args.only in (None, "screenshot"):
        screenshot(args.at_tick, SCREENSHOT)
        screenshot(args.at_tick, SCREENSHOT_LINKS, "?links=1", ("network.loss=0.3",))
    if args.only in (None, "replay"):
        replay(args.seconds)
    if args.only in (None, "windows"):
        overhead_windows(args.windows, args.window_s, args.hz, args.nice, args.client)
    if args.only == "cost":
        cost(args.seconds, args.setting or ["default"], args.rounds, args.hz)
    if args.only == "overhead":
        overhead(args.ticks, args.pairs, args.hz)


if __name__ == "__main__":
    main()
