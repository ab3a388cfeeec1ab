"""The engine factory: how `fluidswarm run`, `sweep` and `deploy` choose and build the
engine of a run (orchestrator.sim.engine with its Robots and Clock plugged in).

- engine "inproc": every robot in this process (orchestrator.sim.inproc), ticks back to
  back;
- engine "processes", timing "lockstep": one OS process per robot and one field
  service over zenoh (orchestrator.emulation.lockstep_robots), the in-process trajectory bits;
- engine "processes", timing "realtime": the same processes on their own loops, the
  physics on the wall clock (orchestrator.emulation.realtime_robots, orchestrator.sim.clock).

This module imports the engines only when one is opened, so that what only needs the
names and the options (a sweep passing --engine on, `fluidswarm deploy --help`) loads
neither numpy's engine nor zenoh.
"""

from __future__ import annotations

import argparse
import contextlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from fluidswarm.common.errors import ScenarioError

if TYPE_CHECKING:
    from fluidswarm.agent.controller import Controller
    from fluidswarm.common.scenario import Scenario
    from fluidswarm.fieldsvc.fieldset import FieldSet
    from fluidswarm.orchestrator.sim.engine import Engine

ENGINES = ("inproc", "processes")
"""How the robots run: all in this process, or one process each."""
TIMINGS = ("lockstep", "realtime")
"""What drives an emulation's ticks: the robots' answers, or the wall clock."""
DEFAULT_TIME_SCALE = 0.1
"""Real time: simulated seconds per wall second. With dt = 0.01 s a 100 ms loop, which 81
robot processes on 2 cores keep (a robot iteration costs ~2 ms of CPU, most of it zenoh
and the kernel); at 0.15 they saturate the machine (docs/architecture.md, "Real-time
mode")."""
DEFAULT_DEADLINE_S = 10.0
"""Lock-step: a robot whose control has not come this long after its state is held at
zero acceleration for the tick and counted (a deadline miss); the run goes on."""


@dataclass(frozen=True)
class EngineSpec:
    """Which engine a run uses and how its processes are found (deployments start some
    elsewhere: connect to their routers, spawn no robots or no field service)."""

    engine: str = "inproc"
    timing: str = "lockstep"
    time_scale: float | str = DEFAULT_TIME_SCALE  # or "auto"
    deadline: float = DEFAULT_DEADLINE_S
    listen: str | None = None
    connect: tuple[str, ...] = ()
    spawn_robots: bool = True
    spawn_fieldsvc: bool = True

    def __post_init__(self) -> None:
        if self.engine not in ENGINES:
            raise ScenarioError(
                f"--engine must be one of {', '.join(ENGINES)}, not {self.engine!r}"
            )
        if self.timing not in TIMINGS:
            raise ScenarioError(f"timing must be one of {', '.join(TIMINGS)}, not {self.timing!r}")
        if self.timing == "realtime" and self.engine != "processes":
            raise ScenarioError("--realtime needs --engine processes")

    def argv(self) -> list[str]:
        """The `fluidswarm run` options that choose this engine (sweep cells, the
        orchestrator container of a deployment)."""
        out = ["--engine", self.engine]
        if self.engine == "processes":
            out += ["--realtime", "--time-scale", str(self.time_scale)] if self.realtime else []
            out += (
                [] if self.deadline == DEFAULT_DEADLINE_S else ["--deadline", repr(self.deadline)]
            )
            out += ["--listen", self.listen] if self.listen else []
            out += [a for e in self.connect for a in ("--connect", e)]
            out += [] if self.spawn_robots else ["--external-robots"]
            out += [] if self.spawn_fieldsvc else ["--external-fieldsvc"]
        return out

    @property
    def realtime(self) -> bool:
        return self.timing == "realtime"


def add_engine_options(parser: argparse.ArgumentParser) -> None:
    """The options of EngineSpec (`spec_from_args` reads them back)."""
    parser.add_argument(
        "--engine", choices=ENGINES, default="inproc", help="how the robots run (default inproc)"
    )
    parser.add_argument(
        "--listen",
        metavar="ENDPOINT",
        help="--engine processes: the run's zenoh router endpoint (default a unix socket "
        "in a fresh temporary folder; e.g. tcp/0.0.0.0:7447 for robots elsewhere)",
    )
    parser.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="--engine processes: be a client of the zenoh router at ENDPOINT (e.g. "
        "`fluidswarm router` in a container) instead of opening one (repeatable)",
    )
    parser.add_argument(
        "--external-robots",
        action="store_true",
        help="--engine processes: start no robot processes; wait for swarm.count robots "
        "(`fluidswarm agent`, e.g. containers) to join",
    )
    parser.add_argument(
        "--external-fieldsvc",
        action="store_true",
        help="--engine processes: start no field service; wait for one to answer",
    )
    timing = parser.add_mutually_exclusive_group()
    timing.add_argument(
        "--lockstep",
        dest="realtime",
        action="store_false",
        default=False,
        help="--engine processes: lock-step ticks, the in-process trajectory bits (default)",
    )
    timing.add_argument(
        "--realtime",
        dest="realtime",
        action="store_true",
        help="--engine processes: physics on the wall clock, zero-order hold on the "
        "latest controls, robots on their own loops, latency in ms (not repeatable)",
    )
    parser.add_argument(
        "--time-scale",
        type=time_scale,
        default=DEFAULT_TIME_SCALE,
        metavar="S|auto[:MAX]",
        help=f"--realtime: simulated seconds per wall second (default {DEFAULT_TIME_SCALE:g}); "
        "auto: the largest up to 1 (auto:MAX: up to MAX) at which the robots keep up, "
        "measured in a warm-up once every robot has its field tile and its neighbours",
    )
    parser.add_argument(
        "--deadline",
        type=float,
        default=DEFAULT_DEADLINE_S,
        metavar="S",
        help="--lockstep: wall seconds a robot has for its control before it is held at "
        f"zero acceleration for the tick and counted (default {DEFAULT_DEADLINE_S:g})",
    )


def time_scale(text: str) -> float | str:
    """A --time-scale value: a finite number > 0, or "auto" / "auto:MAX" (checked)."""
    if text.startswith("auto"):
        from fluidswarm.orchestrator.emulation.realtime_robots import auto_scales

        try:
            auto_scales(text)
        except ValueError as err:
            raise argparse.ArgumentTypeError(str(err)) from None
        return text
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected a number > 0, auto or auto:MAX, got {text!r}"
        ) from None
    if not (value > 0.0 and value != float("inf")):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return value


def spec_from_args(args: argparse.Namespace) -> EngineSpec:
    return EngineSpec(
        engine=args.engine,
        timing="realtime" if args.realtime else "lockstep",
        time_scale=args.time_scale,
        deadline=args.deadline,
        listen=args.listen,
        connect=tuple(args.connect),
        spawn_robots=not args.external_robots,
        spawn_fieldsvc=not args.external_fieldsvc,
    )


@contextlib.contextmanager
def open_engine(
    spec: EngineSpec,
    scn: Scenario,
    field: FieldSet | None,
    out_dir: Path,
    scenario_file: Path,
    log: Callable[[str], None] = print,
    controller: type[Controller] | None = None,
) -> Iterator[Engine]:
    """The engine of `spec`, with every process it needs running; every child is stopped
    on leaving, whatever happened (also on Ctrl-C and SIGTERM).

    field: the run's field (None: its controller does not use one); scenario_file: the
    resolved scenario as TOML (the field service's input); controller: the class the
    in-process robots run (default the scenario's; robot processes load the scenario's)."""
    from fluidswarm.orchestrator.sim.engine import Engine
    from fluidswarm.orchestrator.sim.inproc import inproc_engine

    if spec.engine == "inproc":
        yield inproc_engine(scn, field, controller)
        return
    # Emulation: zenoh and the process machinery, only now.
    from fluidswarm.orchestrator.emulation.launch import fleet_launched
    from fluidswarm.orchestrator.emulation.lockstep_robots import LockstepRobots
    from fluidswarm.orchestrator.emulation.realtime_robots import (
        RealtimeRobots,
        auto_scales,
        check_faults,
    )
    from fluidswarm.orchestrator.sim.clock import WallClock

    scale = spec.time_scale
    auto = auto_scales(scale) if isinstance(scale, str) else None
    if spec.realtime:
        check_faults(scn, auto[0] if auto else float(scale))
    with fleet_launched(
        scn,
        scenario_file,
        out_dir,
        spec.listen,
        log,
        mode=spec.timing,
        # auto: the robots are told the slowest scale (their queries may take longest).
        time_scale=(auto[0] if auto else float(scale)) if spec.realtime else 1.0,
        deadline=spec.deadline,
        connect=spec.connect,
        spawn_robots=spec.spawn_robots,
        spawn_fieldsvc=spec.spawn_fieldsvc,
    ) as fleet:
        if spec.realtime:
            robots = RealtimeRobots(scn, fleet, fields=field)
            if auto:
                scale = robots.calibrate(fleet.x0, log, auto)
                log(f"realtime: --time-scale {spec.time_scale} chose {scale:g}")
            robots.set_time_scale(float(scale))
            clock = WallClock(scn.time.dt, float(scale))
            log(
                f"realtime: time scale {scale:g}, physics tick {clock.period * 1e3:.1f} ms, "
                f"control period {clock.period * scn.period_ticks * 1e3:.1f} ms"
            )
            yield Engine(scn, robots, fleet.x0, fleet.m, clock)
        else:
            yield Engine(scn, LockstepRobots(scn, field, fleet), fleet.x0, fleet.m)
