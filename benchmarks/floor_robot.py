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

With FLUIDSWARM_PROFILE set, each robot reports its loop's CPU per part as agent/lockstep.py
does (agent/profile.py; radio and controller stay 0).

`robot` does what a lock-step robot does to the network and only that: block for its
state (msgpack-decoded for the true position: nothing else is read), take every sample
waiting in its beacon cells (bytes only: no decoding), ask the field service once when
--field is given (the same request, reply bytes taken), keep its beacon cells (the same
cells, chosen again only after the same move: common/cells.py), then publish a beacon of the
same layout on its cell key and a control of the same layout on its control key, both
reliable and blocking. No radio layer, no controller, no strict validation.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import zenoh

from fluidswarm.agent import profile, transport
from fluidswarm.common import cells, messages, wire, zenohconf
from fluidswarm.common.zenohconf import PUT, Sender

# A floor robot imports what a real robot imports (zenoh, msgpack, common/), minus its
# law, radio, field cache and transport: the same keys, message layouts and beacon cells
# (common/cells.py), no computation.
QUEUE = transport.QUEUE
FIELD_TIMEOUT_S = 5.0
READY = messages.READY_TICK
JOIN_TIMEOUT_S = 120.0
IDLE_S, IDLE_MAX_S = 0.0001, 0.001
"""The orchestrator's back-off while its control queue is empty
(orchestrator/emulation/fleet.py)."""
RUN = "floor"


# ---------------------------------------------------------------- the robot


def robot(args: argparse.Namespace) -> int:
    slot = args.slot
    secret = os.urandom(messages.SECRET_BYTES)
    with zenoh.open(zenohconf.client_config(args.connect)) as session:
        states = session.declare_subscriber(
            wire.state_key(args.run, slot), zenoh.handlers.FifoChannel(QUEUE)
        )
        control = Sender(session, wire.control_key(args.run, slot), PUT)
        field = session.declare_keyexpr(wire.field_key(args.run)) if args.field else None
        choice = cells.CellChoice(args.cell_size, args.reach)
        subs: dict[tuple[int, int], zenoh.Subscriber] = {}
        beacons: dict[tuple[int, int], Sender] = {}

        def subscribe_around(x: float, y: float) -> None:
            wanted = choice.update(x, y)
            if wanted is None:
                return
            for cell in set(subs) - wanted:
                subs.pop(cell).undeclare()
            for cell in wanted - set(subs):
                subs[cell] = session.declare_subscriber(
                    wire.beacon_key(args.run, *cell), zenoh.handlers.FifoChannel(QUEUE)
                )

        def send_control(tick: int) -> None:
            c = messages.Control(tick, slot, (0.0, 0.0), (0.0,), 0, os.getpid(), secret=secret)
            control.put(messages.encode_control(c))

        subscribe_around(*args.x0)
        send_control(READY)
        beacons = 0
        prof = profile.from_env()  # the real robot's parts (radio, controller: 0)
        prof.start()
        while True:
            m = messages.decode_state(states.handler.recv().payload.to_bytes())
            prof.lap("state")
            if isinstance(m, messages.Stop):
                break
            for sub in subs.values():
                while (sample := sub.handler.try_recv()) is not None:
                    sample.payload.to_bytes()
                    beacons += 1
            prof.lap("beacons")
            if field is not None:
                request = wire.encode_point_request(*m.x)  # as the robot's point query
                for reply in session.get(field, payload=request, timeout=FIELD_TIMEOUT_S):
                    if reply.ok is not None:
                        reply.ok.payload.to_bytes()
                prof.lap("field")
            subscribe_around(*m.true_x)
            prof.lap("other")
            cell = cells.cell_of(*m.true_x, args.cell_size)
            sender = beacons.get(cell)
            if sender is None:
                sender = beacons[cell] = Sender(session, wire.beacon_key(args.run, *cell), PUT)
            sender.put(messages.encode_beacon(m.tick, slot, (0.0,) * 6, m.true_x))
            send_control(m.tick)
            prof.lap("publish")
            prof.tick()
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
    size, reach = cells.cell_size(comm), cells.reach(comm)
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
            states = [Sender(session, wire.state_key(RUN, i), PUT) for i in range(n)]
            controls = session.declare_subscriber(
                wire.control_pattern(RUN), zenoh.handlers.FifoChannel(1 << 16)
            )
            t0 = time.perf_counter()
            if args.field:
                cli = ["-m", "fluidswarm.orchestrator.cli", "fieldsvc", str(args.scenario)]
                start("fieldsvc", [*cli, "--connect", endpoint, "--run", RUN, "--spin-us", "0"])
            me = str(Path(__file__).resolve())
            geometry = ["--cell-size", repr(size), "--reach", repr(reach)]
            for i in range(n):
                argv = [me, "robot", "--connect", endpoint, "--run", RUN, "--slot", str(i)]
                argv += [*geometry, "--x0", *(repr(float(c)) for c in xs[0, i])]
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
                    state = messages.encode_state(k, k - 1, x[i], v[i], x[i], heard[i], channel)
                    states[i].put(state)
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
    r.add_argument("--cell-size", type=float, required=True, help="common.cells.cell_size")
    r.add_argument("--reach", type=float, required=True, help="comm_range (1 + MOVE_MARGIN)")
    r.add_argument("--x0", type=float, nargs=2, required=True, metavar=("X", "Y"))
    r.add_argument("--field", action="store_true", help="query the field service every tick")
    args = parser.parse_args(argv)
    return drive(args) if args.role == "drive" else robot(args)


if __name__ == "__main__":
    sys.exit(main())
