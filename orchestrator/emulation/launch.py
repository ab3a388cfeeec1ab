"""Starting an emulation: the run's router (or a client of deployed ones), the field
service and the robot processes, their admission, and the guarantee that every child is
stopped on leaving, whatever happened (also on Ctrl-C and SIGTERM)."""

from __future__ import annotations

import contextlib
import math
import shutil
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import zenoh

from fluidswarm.common import zenohconf
from fluidswarm.common.errors import EmulationError
from fluidswarm.common.scenario import Scenario, ScenarioError
from fluidswarm.orchestrator.emulation.fleet import FIELDSVC, JOIN_TIMEOUT_S, Fleet
from fluidswarm.orchestrator.supervision import (
    Children,
    sigterm_interrupts,
)

SPAWN_WINDOW = 64
"""Robot processes started but not yet joined, at most. Each robot gets its own session,
hence its own scheduler autogroup, and a robot opening its zenoh session is busy: with
1,000 started at once the router inside this process got ~1/1000 of the CPU and the
field service's first answer took more than two minutes (docs/benchmarks.md). Started
in a window, the robots join as fast as the router admits them."""


@contextlib.contextmanager
def fleet_launched(
    scn: Scenario,
    scenario_file: Path,
    out_dir: Path,
    listen: str | None = None,
    log: Callable[[str], None] = print,
    *,
    mode: str = "lockstep",
    time_scale: float = 1.0,
    deadline: float = math.inf,
    connect: Sequence[str] = (),
    spawn_robots: bool = True,
    spawn_fieldsvc: bool = True,
) -> Iterator[Fleet]:
    """The router, the field service and the robot processes of a run, the robots admitted
    in `mode` (with `time_scale` for "realtime"; `deadline` for lock-step), as a Fleet; on
    leaving the robots are told to stop and every child is stopped, whatever happened
    (also on Ctrl-C and SIGTERM).

    Deployments (docker/, orchestrator/deploy/) start some of these elsewhere: with
    `connect` the orchestrator is a client of the router(s) there instead of opening its
    own; without spawn_robots it waits for scn.swarm.count robots to join (anonymous,
    slots given on joining, as always), without spawn_fieldsvc for a field service to
    answer. A robot it did not start is killed by a KILLED stop and is not restarted;
    field outages need the field service and the robots started here."""
    if not (spawn_fieldsvc and spawn_robots) and any(f.kind == "field_outage" for f in scn.faults):
        raise ScenarioError(
            "field_outage faults need the robots and field service started by the run"
        )
    socket_dir = None
    if not (connect or listen):
        # A unix socket in a fresh private folder: ~10% more ticks/s than TCP over
        # loopback with 81 robots (docs/benchmarks.md), and no port to find or collide.
        socket_dir = tempfile.mkdtemp(prefix="fluidswarm-")
        listen = f"unixsock-stream/{socket_dir}/router.sock"
    endpoint = connect[0] if connect else listen
    run = scn.name
    children = Children(out_dir / "processes")
    with contextlib.ExitStack() as stack:
        if socket_dir is not None:
            stack.callback(shutil.rmtree, socket_dir, ignore_errors=True)
        stack.enter_context(sigterm_interrupts())
        stack.callback(children.stop, grace=0.0)
        conf = (
            zenohconf.client_config(list(connect))
            if connect
            else zenohconf.router_config([endpoint])
        )
        session = zenoh.open(conf)
        stack.callback(_close, session, log)
        log(f"processes: {'client of' if connect else 'router on'} {endpoint}, run {run}")
        fleet = Fleet(session, run, scn, children.check, mode, time_scale, deadline)
        spawn_fieldsvc = spawn_fieldsvc and fleet.uses_field  # no field, no service
        argv_connect = ["--connect", endpoint]
        # Faults act on the processes (None: on robots it does not own, see above).
        fleet.processes.children = children if spawn_robots else None
        fleet.processes.agent_argv = ["agent", *argv_connect, "--run", run]
        t0 = time.perf_counter()  # from the first spawn: starting N interpreters is most of it
        if spawn_fieldsvc:
            children.start(
                FIELDSVC,
                # No polling after a query: with N robots on 2 cores it steals their CPU.
                ["fieldsvc", str(scenario_file), *argv_connect, "--run", run, "--spin-us", "0"],
                stops_itself=False,
            )
        for i in range(fleet.n if spawn_robots else 0):
            _wait_for_window(fleet, i)
            children.start(f"agent-{i:04d}", fleet.processes.agent_argv)
        if fleet.uses_field:
            fleet.wait_field()
        fleet.admit()
        children.tolerated.update(n for n in children.procs if n != FIELDSVC)
        what = "field service and " if fleet.uses_field else ""
        log(f"processes: {what}{fleet.n} robots up in {time.perf_counter() - t0:.1f} s")
        try:
            yield fleet
        finally:
            fleet.stop("run over")
            children.stop()


def _wait_for_window(fleet: Fleet, started: int) -> None:
    """Block until fewer than SPAWN_WINDOW of the `started` robots are still joining."""
    progress, last = fleet.ready(), time.monotonic()
    while started - progress >= SPAWN_WINDOW:
        fleet.check()
        time.sleep(0.02)
        if (now := fleet.ready()) > progress:
            progress, last = now, time.monotonic()
        elif time.monotonic() - last > JOIN_TIMEOUT_S:
            raise EmulationError(
                f"{started - progress} robot processes started, none joined within "
                f"{JOIN_TIMEOUT_S:g} s ({progress} of {fleet.n} joined so far)"
            )


def _close(session: zenoh.Session, log: Callable[[str], None]) -> None:
    """Close the run's session; a close that times out (zenoh gives it a few seconds, a
    swarm of sessions may take longer) is said, and never hides why the run ended."""
    try:
        session.close()
    except zenoh.ZError as err:
        log(f"processes: closing the zenoh session: {err}")
