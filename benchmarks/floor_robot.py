"""The floor of a lock-step robot: the same zenoh messages as `fluidswarm agent`, nothing else.

Two roles in one file:

    python benchmarks/floor_robot.py drive SCENARIO [--ticks 400] [--trajectory T.npz] [--field]
    python benchmarks/floor_robot.py robot --connect EP --run NAME --slot I --x0 X Y ...

`drive` is a minimal orchestrator: it opens the run's zenoh router in its own process (as
`fluidswarm run --engine processes` does, same configuration), starts one `robot`
process per robot of SCENARIO (and with --field the real `fluidswarm fieldsvc`, as a run
starts it), then per tick k publishes state_k to every robot (a real state payload:
messages.encode_state, the same keys and sizes) and polls for every control_k as
orchestrator/emulation/fleet.py does (FifoChannel, try_recv, the same back-off). True
positions come from a run's trajectory (`--trajectory`, a run record's trajectory.npz
recorded every tick; tick k uses frame k, the last one after its end) or stay at the
scenario's start slots. It prints `tick K` after each tick, and at the end
`floor: T ticks in S s (R ticks/s)`.

With FLUIDSWARM_PROFILE set, each robot reports its loop's CPU per part as agent/node.py
does (agent/profile.py; radio and controller stay 0).

`robot` does what a lock-step robot does to the network and only that: block for its
state (msgpack-decoded for the true position: nothing else is read), take every sample
waiting in its beacon cells (bytes only: no decoding), ask the field service once when
--field is given (the same request, reply bytes taken), keep its beacon cells (the same
cells, chosen again only after the same move: agent.node), then publish a beacon of the
same layout on its cell key and a control of the same layout on its control key, both
reliable and blocking. No radio layer, no controller, no strict validation.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import msgpack
import numpy as np
import zenoh

from fluidswarm.agent import profile
from fluidswarm.common import messages, wire, zenohconf

# A robot imports only zenoh, numpy, msgpack and common/wire+messages (~0.25 s of CPU, not
# agent.node's ~0.65 s): the beacon-cell rules come from the driver, which takes them from
# agent.node and checks `cells_near` below against agent.node's on start.
QUEUE = 4096
BLOCK = {
    "congestion_control": zenoh.CongestionControl.BLOCK,
    "reliability": zenoh.Reliability.RELIABLE,
}
FIELD_TIMEOUT_S = 5.0
READY = -1
"""The tick of the control a robot sends once it is subscribed (messages.READY_TICK)."""
JOIN_TIMEOUT_S = 120.0
IDLE_S, IDLE_MAX_S = 0.0001, 0.001
"""The orchestrator's back-off while its control queue is empty (emulation/fleet.py)."""
RUN = "floor"


# ---------------------------------------------------------------- the robot


def cells_near(xy: list[float], reach: float, size: float) -> set[tuple[int, int]]:
    """agent.node.cells_near (the same cells; `drive` checks it on start)."""
    x, y = float(xy[0]), float(xy[1])
    x0, y0 = math.floor((x - reach) / size), math.floor((y - reach) / size)
    x1, y1 = math.floor((x + reach) / size), math.floor((y + reach) / size)
    limit = (reach * (1.0 + 1e-9)) ** 2
    cells = set()
    for cx in range(x0, x1 + 1):
        dx = max(cx * size - x, 0.0, x - (cx + 1) * size)
        for cy in range(y0, y1 + 1):
            dy = max(cy * size - y, 0.0, y - (cy + 1) * size)
            if dx * dx + dy * dy <= limit:
                cells.add((cx, cy))
    return cells


def robot(args: argparse.Namespace) -> int:
    slot, size, reach, slack = args.slot, args.cell_size, args.reach, args.slack
    secret = os.urandom(messages.SECRET_BYTES)
    with zenoh.open(zenohconf.client_config(args.connect)) as session:
        states = session.declare_subscriber(
            wire.state_key(args.run, slot), zenoh.handlers.FifoChannel(QUEUE)
        )
        control = session.declare_publisher(wire.control_key(args.run, slot), **BLOCK)
        querier = (
            session.declare_querier(wire.field_key(args.run), timeout=FIELD_TIMEOUT_S)
            if args.field
            else None
        )
        cells: dict[tuple[int, int], zenoh.Subscriber] = {}
        pubs: dict[tuple[int, int], zenoh.Publisher] = {}
        around: list[float] | None = None

        def subscribe_around(x: list[float]) -> None:
            nonlocal around
            if around is not None:
                dx, dy = x[0] - around[0], x[1] - around[1]
                if dx * dx + dy * dy <= slack * slack:
                    return
            around = list(x)
            wanted = cells_near(x, reach + slack, size)
            for cell in set(cells) - wanted:
                cells.pop(cell).undeclare()
            for cell in wanted - set(cells):
                cells[cell] = session.declare_subscriber(
                    wire.beacon_cell_pattern(args.run, *cell), zenoh.handlers.FifoChannel(QUEUE)
                )

        def send_control(tick: int) -> None:
            # The layout of messages.encode_control: the same keys, the same sizes.
            c = {
                "tick": tick,
                "slot": slot,
                "u": [0.0, 0.0],
                "rho": 0.0,
                "malformed": 0,
                "pid": os.getpid(),
                "field_failures": 0,
                "late": 0,
                "secret": secret,
                "late_from": [],
            }
            control.put(msgpack.packb(c, use_bin_type=True))

        subscribe_around(list(args.x0))
        send_control(READY)
        beacons = 0
        prof = profile.from_env()  # the same parts as agent/node.py's (radio, controller: 0)
        if prof is not None:
            prof.start()
        while True:
            m = msgpack.unpackb(states.handler.recv().payload.to_bytes())
            if prof is not None:
                prof.lap("state")
            if "stop" in m:
                break
            tick, true_x = m["tick"], m["true_x"]
            for sub in cells.values():
                while (sample := sub.handler.try_recv()) is not None:
                    sample.payload.to_bytes()
                    beacons += 1
            if prof is not None:
                prof.lap("beacons")
            if querier is not None:
                request = wire.encode({"x": m["x"][0], "y": m["x"][1]})  # as the robot's
                for reply in querier.get(payload=request):
                    if reply.ok is not None:
                        reply.ok.payload.to_bytes()
                if prof is not None:
                    prof.lap("field")
            subscribe_around(true_x)
            if prof is not None:
                prof.lap("other")
            cell = math.floor(true_x[0] / size), math.floor(true_x[1] / size)
            pub = pubs.get(cell)
            if pub is None:
                key = wire.beacon_key(args.run, *cell, slot)
                pub = pubs[cell] = session.declare_publisher(key, **BLOCK)
            b = {"tick": tick, "sender": slot, "beacon": [0.0] * 6, "true_x": true_x}
            pub.put(msgpack.packb(b, use_bin_type=True))
            send_control(tick)
            if prof is not None:
                prof.lap("publish")
                prof.tick()
        if prof is not None:
            prof.write(slot=slot, pid=os.getpid())
    cpu = os.times()
    print(f"floor robot {slot}: {beacons} beacons; cpu {cpu.user + cpu.system:.2f} s", flush=True)
    return 0


# ---------------------------------------------------------------- the driver


def _die_with_parent() -> None:
    """In a child before exec: SIGKILL when the driver dies (PR_SET_PDEATHSIG = 1)."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)


def _free_endpoint() -> str:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


class _Stop(Exception):
    """SIGTERM, turned into an exception so that the children are stopped in order."""


def _raise_stop(signum: int, frame: object) -> None:
    raise _Stop


def drive(args: argparse.Namespace) -> int:
    from fluidswarm.agent import node
    from fluidswarm.common.faults import Schedule
    from fluidswarm.common.geometry import start_positions
    from fluidswarm.common.scenario import load_scenario, parse_override

    scn = load_scenario(args.scenario, dict(parse_override(s) for s in args.overrides))
    x0 = start_positions(scn)
    n = len(x0)
    if args.trajectory:
        with np.load(args.trajectory) as t:
            xs, vs = t["x"], t["v"]
        if xs.shape[1] != n:
            raise SystemExit(f"{args.trajectory}: {xs.shape[1]} robots, the scenario has {n}")
    else:
        xs, vs = x0[None], np.zeros((1, n, 2))
    channel = Schedule.from_scenario(scn).base
    comm = scn.control.comm_range
    size, reach = node.cell_size(comm), comm * (1.0 + node.MOVE_MARGIN)
    slack = node.SUBSCRIBE_SLACK * reach
    check_cells(node.cells_near, size, reach + slack, xs)
    if (node.QUEUE, node.BLOCK) != (QUEUE, BLOCK):
        raise SystemExit("floor: QUEUE or BLOCK differ from agent.node's")
    endpoint = args.listen or _free_endpoint()
    log_dir = Path(args.logs) if args.logs else None
    if log_dir:
        log_dir.mkdir(parents=True, exist_ok=True)
    children: list[subprocess.Popen] = []
    logs = []

    def start(name: str, argv: list[str]) -> None:
        out = open(log_dir / f"{name}.log", "ab") if log_dir else subprocess.DEVNULL
        if log_dir:
            logs.append(out)
        children.append(
            subprocess.Popen(
                [sys.executable, *argv],
                stdin=subprocess.DEVNULL,
                stdout=out,
                stderr=subprocess.STDOUT,
                preexec_fn=_die_with_parent,
            )
        )

    signal.signal(signal.SIGTERM, _raise_stop)
    try:
        with zenoh.open(zenohconf.router_config([endpoint])) as session:
            states = [session.declare_publisher(wire.state_key(RUN, i), **BLOCK) for i in range(n)]
            controls = session.declare_subscriber(
                wire.control_pattern(RUN), zenoh.handlers.FifoChannel(1 << 16)
            )
            t0 = time.perf_counter()
            if args.field:
                cli = ["-m", "fluidswarm.orchestrator.cli", "fieldsvc", str(args.scenario)]
                start("fieldsvc", [*cli, "--connect", endpoint, "--run", RUN, "--spin-us", "0"])
            me = str(Path(__file__).resolve())
            cells = ["--cell-size", repr(size), "--reach", repr(reach), "--slack", repr(slack)]
            for i in range(n):
                argv = [me, "robot", "--connect", endpoint, "--run", RUN, "--slot", str(i)]
                argv += [*cells, "--x0", *(repr(float(c)) for c in xs[0, i])]
                start(f"robot-{i:04d}", argv + (["--field"] if args.field else []))
            if args.field:
                wait_field(session, xs[0, 0])
            collect(controls, n, JOIN_TIMEOUT_S, children)
            print(f"floor: {n} robots up in {time.perf_counter() - t0:.1f} s", flush=True)
            t0 = time.perf_counter()
            for k in range(args.ticks):
                x, v = xs[min(k, len(xs) - 1)], vs[min(k, len(vs) - 1)]
                heard = xs[min(max(k - 1, 0), len(xs) - 1)]
                for i in range(n):
                    states[i].put(messages.encode_state(k, x[i], v[i], x[i], heard[i], channel))
                collect(controls, n, args.deadline, children)
                print(f"tick {k + 1}", flush=True)
            wall = time.perf_counter() - t0
            print(
                f"floor: {args.ticks} ticks in {wall:.2f} s ({args.ticks / wall:.2f} ticks/s)",
                flush=True,
            )
            for pub in states:
                pub.put(messages.encode_stop("run over"))
            if args.field:  # a service: it does not stop by itself
                children[0].terminate()
            stop(children, grace=5.0)
    except (KeyboardInterrupt, _Stop):
        return 130
    finally:
        stop(children, grace=0.0)
        for f in logs:
            f.close()
    return 0


def check_cells(
    reference: Callable[[np.ndarray, float, float], set[tuple[int, int]]],
    size: float,
    reach: float,
    xs: np.ndarray,
) -> None:
    """SystemExit unless cells_near gives agent.node's cells at the trajectory's points."""
    for xy in xs[:: max(1, len(xs) // 20)].reshape(-1, 2):
        if cells_near(xy.tolist(), reach, size) != reference(xy, reach, size):
            raise SystemExit(f"floor: cells_near differs from agent.node's at {xy.tolist()}")


def wait_field(session: zenoh.Session, xy: np.ndarray) -> None:
    request = wire.encode_field_request(xy, batch=False)
    deadline = time.monotonic() + JOIN_TIMEOUT_S
    while time.monotonic() < deadline:
        if any(r.ok is not None for r in session.get(wire.field_key(RUN), payload=request)):
            return
        time.sleep(0.1)
    raise SystemExit("floor: no field service answered")


def collect(
    controls: zenoh.Subscriber, n: int, timeout: float, children: list[subprocess.Popen]
) -> None:
    """Wait for n controls (one per robot: only one tick is ever in flight), polling with
    the orchestrator's back-off; exit if a child died or `timeout` s passed."""
    got, idle = 0, IDLE_S
    deadline = time.monotonic() + timeout
    check = time.monotonic() + 0.5
    while got < n:
        sample = controls.handler.try_recv()
        if sample is None:
            now = time.monotonic()
            if now > check:
                check = now + 0.5
                if dead := [p.args for p in children if p.poll() is not None]:
                    raise SystemExit(f"floor: a child exited: {dead[0]}")
                if now > deadline:
                    raise SystemExit(f"floor: {n - got} of {n} controls missing after {timeout} s")
            time.sleep(idle)
            idle = min(2.0 * idle, IDLE_MAX_S)
            continue
        sample.payload.to_bytes()
        got += 1
        idle = IDLE_S


def stop(children: list[subprocess.Popen], grace: float) -> None:
    """Wait `grace` s for the children, then SIGTERM, then SIGKILL after 5 s; reap all."""
    for sig, wait in ((None, grace), (signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
        live = [p for p in children if p.poll() is None]
        if not live:
            return
        if sig is not None:
            for p in live:
                with contextlib.suppress(ProcessLookupError):
                    p.send_signal(sig)
        end = time.monotonic() + wait
        for p in live:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(timeout=max(0.0, end - time.monotonic()))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="role", required=True)
    d = sub.add_parser("drive", help="a minimal orchestrator with its robots (see above)")
    d.add_argument("scenario", type=Path, help="scenario TOML (robot count, comm range, start)")
    d.add_argument("--ticks", type=int, default=400, help="lock-step ticks (default 400)")
    d.add_argument("--trajectory", type=Path, help="trajectory.npz giving the true positions")
    d.add_argument("--field", action="store_true", help="start fieldsvc; robots query it")
    d.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    d.add_argument("--listen", metavar="ENDPOINT", help="router endpoint (default: free port)")
    d.add_argument("--deadline", type=float, default=30.0, help="s to wait for a tick (30)")
    d.add_argument("--logs", metavar="DIR", help="write each child's output to DIR/NAME.log")
    r = sub.add_parser("robot", help="one floor robot (drive starts them)")
    r.add_argument("--connect", action="append", required=True, metavar="ENDPOINT")
    r.add_argument("--run", default=RUN)
    r.add_argument("--slot", type=int, required=True)
    r.add_argument("--cell-size", type=float, required=True, help="agent.node.cell_size")
    r.add_argument("--reach", type=float, required=True, help="comm_range (1 + MOVE_MARGIN)")
    r.add_argument("--slack", type=float, required=True, help="SUBSCRIBE_SLACK reach")
    r.add_argument("--x0", type=float, nargs=2, required=True, metavar=("X", "Y"))
    r.add_argument("--field", action="store_true", help="query the field service every tick")
    args = parser.parse_args(argv)
    return drive(args) if args.role == "drive" else robot(args)


if __name__ == "__main__":
    sys.exit(main())
