"""One run, from a resolved scenario to its result: the field (if the controller uses
one), the engine with every process it needs, the frames (into a run record on disk, or
in memory), the metrics, the figures. `fluidswarm run` and `fluidswarm.run` both go
through `run`.

A controller that fails stops the run with a ControllerError naming the controller, the
slot, the tick and the problem; the record is then marked failed with its frames so far
(and the error carries them as `partial`).
"""

from __future__ import annotations

import contextlib
import shutil
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from fluidswarm.common.errors import ControllerError, ScenarioError
from fluidswarm.common.runresult import RunResult
from fluidswarm.orchestrator.checks import scenario_warnings
from fluidswarm.orchestrator.engine_factory import EngineSpec, open_engine
from fluidswarm.orchestrator.lab.metrics import compute_metrics
from fluidswarm.orchestrator.lab.record import SCENARIO_TOML, RunRecorder
from fluidswarm.orchestrator.loading import controller_of
from fluidswarm.orchestrator.sim.engine import Engine, RunSummary
from fluidswarm.orchestrator.sim.frames import Frames, FrameSink, Tee

if TYPE_CHECKING:
    from fluidswarm.agent.controller import Controller
    from fluidswarm.common.scenario import Scenario
    from fluidswarm.fieldsvc.electrostatic import Field
    from fluidswarm.fieldsvc.fieldset import FieldSet

View = Callable[["Engine", "Field | None"], "contextlib.AbstractContextManager[FrameSink | None]"]
"""What watches a run's frames besides its record (the live view), given the engine."""


def field_of(scn: Scenario, cls: type[Controller], log: Callable[[str], None]) -> FieldSet | None:
    """The run's fields (one, or one per mover version: fieldsvc/fieldset.py), solved or
    read from the cache; None if the controller uses none."""
    if not cls.uses_field:
        log("field: none (the controller does not use the field)")
        return None
    from fluidswarm.fieldsvc.fieldset import FieldSet

    t0 = time.perf_counter()
    try:
        fields = FieldSet.from_scenario(scn, log)
    except ValueError as err:  # a mover version that cannot be solved: the scenario's
        raise ScenarioError(f"{scn.name}: {err}") from None
    log(f"field: {fields.base.info.source} in {time.perf_counter() - t0:.2f} s")
    return fields


def run(
    scn: Scenario,
    spec: EngineSpec | None = None,
    out: Path | None = None,
    *,
    controller: type[Controller] | None = None,
    record_every: int = 10,
    log: Callable[[str], None] = lambda line: None,
    progress: Callable[[int], None] | None = None,
    view: View | None = None,
    figures: bool = True,
    gif: bool = False,
) -> tuple[RunResult, RunSummary]:
    """Run `scn` (resolved: orchestrator/loading.py) with the engine of `spec` (default
    in process): its result and the engine's summary. With `out` the run record is
    written there as it goes (and, with `figures`, its figures); without, nothing is
    written (emulation logs go to a temporary folder, kept only if the run fails).

    controller: the class the in-process robots run, given directly (default the
    scenario's); log(line) gets the run's log lines; progress(n) the ticks done."""
    spec = spec or EngineSpec()
    cls = controller or controller_of(scn)
    n = scn.swarm.count
    with contextlib.ExitStack() as stack:
        if out is None:
            work = Path(tempfile.mkdtemp(prefix="fluidswarm-run-"))
            stack.callback(shutil.rmtree, work, ignore_errors=True)
            (work / SCENARIO_TOML).write_text(scn.to_toml())
            frames = Frames(record_every)
            recorder = None
        else:
            work = Path(out)
            recorder = stack.enter_context(
                RunRecorder(work, scn, n, record_every, telemetry=tuple(cls.telemetry))
            )
            frames = None
            say = log

            def log(line: str) -> None:
                recorder.write_log(line)
                say(line)

        log(f"scenario {scn.name}, seed {scn.seed}, {n} robots, controller {cls.name}")
        for caution in scenario_warnings(scn, spec.realtime):
            log(f"warning: {caution.text}")
        field = field_of(scn, cls, log)
        sink: FrameSink = recorder if recorder is not None else frames
        try:
            with (
                open_engine(spec, scn, field, work, work / SCENARIO_TOML, log, cls) as engine,
                _watched(view, engine, field) as watcher,
            ):
                summary = engine.run(sink=sink if watcher is None else Tee(sink, watcher),
                                     progress=progress)  # fmt: skip
        except ControllerError as err:
            log(f"error: {err}")
            if err.detail:
                log(err.detail.rstrip())
            if out is None:
                stack.pop_all()  # keep the emulation's logs: the error names them
                err.partial = _partial(scn, cls, frames)
            raise
        log(
            f"{summary.ticks} ticks in {summary.wall_seconds:.2f} s "
            f"({summary.ticks_per_second:.0f} ticks/s)"
        )
        for line in fault_report(summary.ledger):
            log(line)
        if (lag := behind(summary.ledger)) is not None:
            log(f"warning: {lag}")
        traj = recorder.close_trajectory() if recorder is not None else frames.arrays(scn.time.dt)
        summary.ledger["adversaries"] = adversary_record(scn)
        result = _result(scn, cls, traj, summary.ledger, out)
        metrics = compute_metrics(result, events(summary), cls)
        result = RunResult(**{**result.__dict__, "metrics": metrics})
        if recorder is not None:
            recorder.finish(metrics, summary.ledger)
    if out is not None and figures:
        from fluidswarm.orchestrator.lab.figures import render_figures
        from fluidswarm.orchestrator.lab.states import robot_states

        states = robot_states(scn, summary.ledger, result.tick, result.x)
        base = None if field is None else field.base  # the figures draw the start's field
        render_figures(
            out, scn, base, result.t, result.x, result.metrics, gif, states, result.telemetry
        )
    return result, summary


def adversary_record(scn: Scenario) -> list[dict[str, Any]]:
    """Who lied, and when: each adversary group's name, controller and slots, from tick
    0 to the end of the run, and each compromise fault's from its switch to its restore
    (ticks; the ledger's `adversaries`)."""
    from fluidswarm.common.faults import Schedule
    from fluidswarm.common.groups import label
    from fluidswarm.orchestrator.lab.metrics import group_records

    flags = [g.adversary for g in scn.controller.groups]
    out = [
        g | {"from_tick": 0, "to_tick": scn.ticks}
        for g, liar in zip(group_records(scn), flags, strict=True)
        if liar
    ]
    events = Schedule.from_scenario(scn).events
    for e in events:
        if e.kind == "compromise":
            restore = [r.tick for r in events if r.kind == "restore" and r.fault == e.fault]
            out.append({
                "name": f"faults[{e.fault}]",
                "controller": label(scn.faults[e.fault]),
                "slots": list(e.robots),
                "from_tick": e.tick,
                "to_tick": restore[0] if restore else scn.ticks,
            })  # fmt: skip
    return out


@contextlib.contextmanager
def _watched(view: View | None, engine: Engine, field: FieldSet | None) -> Iterator[Any]:
    if view is None:
        yield None
        return
    with view(engine, None if field is None else field.base) as watcher:
        yield watcher


def _result(
    scn: Scenario,
    cls: type[Controller],
    traj: dict[str, Any],
    ledger: dict[str, Any],
    out: Path | None,
    status: str = "complete",
) -> RunResult:
    alive = ledger.get("faults", {}).get("robots", {}).get("alive_at_end")
    n = traj["x"].shape[1]
    telemetry = traj["telemetry"]
    return RunResult(
        scenario=scn,
        tick=traj["tick"],
        t=traj["t"],
        x=traj["x"],
        v=traj["v"],
        telemetry={name: telemetry[..., k] for k, name in enumerate(cls.telemetry)},
        alive=np.ones(n, bool) if alive is None else np.asarray(alive, bool),
        ledger=ledger,
        status=status,
        out=out,
    )


def _partial(scn: Scenario, cls: type[Controller], frames: Frames | None) -> RunResult | None:
    """The frames a failed in-memory run got so far (None: not one)."""
    if frames is None or not frames.tick:
        return None
    return _result(scn, cls, frames.arrays(scn.time.dt), {}, None, "failed")


def fault_report(ledger: dict[str, Any]) -> list[str]:
    """What went wrong during the run, in a few lines (empty if nothing did)."""
    lines = []
    faults = ledger.get("faults", {})
    for e in faults.get("events", []):
        robots = f" robots {e['robots']}" if e["robots"] else ""
        lines.append(f"  tick {e['tick']}: {e['kind']}{robots}")
    totals = faults.get("totals", {})
    if totals.get("frozen_ticks") or totals.get("field_failures"):
        lines.append(
            f"  frozen robot-ticks {totals['frozen_ticks']}, robot-ticks without a field "
            f"answer {totals['field_failures']}"
        )
    m = ledger.get("messages", {})
    bad = m.get("controls_malformed", 0) + sum(m.get("robots_malformed", []))
    misses, late = m.get("deadline_misses", 0), m.get("controls_unexpected", 0)
    refused = m.get("controls_refused", 0) + m.get("hellos_refused", 0)
    if misses or bad or late or refused:
        lines.append(
            f"  deadline misses {misses}, malformed messages dropped {bad}, "
            f"late controls {late}, refused controls and hellos {refused}"
        )
    switches = m.get("switches_refused", 0)
    if switches:
        who = [i for i, k in enumerate(m.get("robots_switches_refused", [])) if k]
        lines.append(
            f"  switches refused by the robots {switches} (robots {who}): not authentic, or "
            "for a program they do not have; they ran on as before (their logs say which)"
        )
    if lines:
        lines.insert(0, f"faults: {totals.get('alive_at_end', '?')} robots alive at the end")
    return lines


def behind(ledger: dict[str, Any]) -> str | None:
    """What to warn of when real-time robots did not keep up with the world (None if they
    did, or the run was not real time)."""
    k = ledger.get("keeping_up")
    if k is None or k["ok"]:
        return None
    return (
        f"the robots did not keep up with the world: {k['reason']}; the run is not what "
        "the scenario describes (try a smaller --time-scale, or --time-scale auto)"
    )


def events(summary: RunSummary) -> dict[str, Any]:
    """What the engine counted on every tick, for compute_metrics (they take precedence)."""
    keeping_up = summary.ledger.get("keeping_up")
    if keeping_up is not None:
        realtime = {
            "realtime_kept_up": keeping_up["ok"],
            "control_age_p95_periods": keeping_up["control_age_p95_periods"],
        }
    else:
        realtime = {}
    return (
        summary.events
        | realtime
        | {
            "ticks": summary.ticks,
            "wall_seconds": summary.wall_seconds,
            "ticks_per_second": summary.ticks_per_second,
        }
    )
