"""Real-time mode (`run --engine processes --realtime`): the robot's radio layer holds
beacons for latency_ms, cuts by true range and draws loss from the keyed streams (tested
pure, with an injected clock); the physics holds the latest control (tested with a fake
fleet and clock); and a real run of 9 robot processes moves the swarm toward its pattern,
applies the loss, records everything and leaves no process behind."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from procscan import live_children

from fluidswarm.agent import profile
from fluidswarm.agent.controllers.sph import Sph
from fluidswarm.agent.controllers.sph_law import control_one
from fluidswarm.agent.radio import RadioModel
from fluidswarm.agent.realtime import PACE_STATES, Pace, RealtimeRadio, RealtimeRobot
from fluidswarm.agent.receiver import RobotRadio
from fluidswarm.common import messages, streams, wire
from fluidswarm.common.band import curve_distance
from fluidswarm.common.geometry import start_positions
from fluidswarm.common.scenario import Scenario, load_scenario, parse_override
from fluidswarm.orchestrator import cli
from fluidswarm.orchestrator.emulation.realtime_robots import RealtimeRobots
from fluidswarm.orchestrator.lab.record import load_trajectory
from fluidswarm.orchestrator.loading import robot_config
from fluidswarm.orchestrator.sim.clock import WallClock
from fluidswarm.orchestrator.sim.engine import Engine
from fluidswarm.orchestrator.sim.physics import World

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = ROOT / "scenarios" / "fig3_circle_obstacle.toml"
SMALL = ["swarm.count=9", "swarm.start.rows=3", "swarm.start.cols=3", "time.duration=3"]
LOSSY = [*SMALL, "network.loss=0.5", "network.latency_ms=20", "network.jitter_ms=10"]
SEED = 11
SLOT = 0
PERIOD = 0.04  # s


def model(
    loss: float = 0.0,
    burst: object = None,
    max_age: int = 5,
    latency_ms: float = 0.0,
    jitter_ms: float = 0.0,
) -> RadioModel:
    return RadioModel(SEED, 2.0, loss, burst, 0, 0, max_age, latency_ms, jitter_ms)


def radio(**kw: object) -> RealtimeRadio:
    return RealtimeRadio(model(**kw), SLOT)


def beacon(sender: int, seq: int, true_x: tuple[float, float] = (0.5, 0.0)) -> messages.Beacon:
    row = (true_x[0], true_x[1], 0.1 * sender, 0.0, 1000.0 + sender, 3.0)
    return messages.Beacon(seq, sender, row, true_x)


HERE = (0.0, 0.0)


# ------------------------------------------------------------------ the radio layer


def test_a_beacon_is_held_for_latency_ms_then_released() -> None:
    r = radio(latency_ms=50.0)
    r.receive([beacon(1, 0)], 10.0, HERE)
    assert r.inbox(10.0, 0) == []
    assert r.inbox(10.0499, 0) == []
    assert r.counts["heard"] == 0 and r.in_flight == 1
    got = r.inbox(10.05, 0)
    assert len(got) == 1 and got[0].values[4] == 1001.0 and got[0].sender == 1
    assert r.counts["heard"] == 1 and r.in_flight == 0


def test_jitter_is_keyed_and_stays_within_its_bounds() -> None:
    seqs = range(200)

    def release_times() -> np.ndarray:
        r = radio(latency_ms=30.0, jitter_ms=10.0)
        out = []
        for q in seqs:
            r.receive([beacon(2, q)], 0.0, HERE)
            out.append(r._flight[-1].release)
        return np.array(out)

    a, b = release_times(), release_times()
    assert np.array_equal(a, b)  # keyed draws: the same beacons, the same delays
    assert a.min() >= 0.020 and a.max() <= 0.040
    assert a.max() - a.min() > 0.015  # jitter is applied
    u = streams.uniform(SEED, "radio/jitter_ms", np.arange(200), 2, SLOT)
    assert np.allclose(a, 0.030 + (2 * u - 1) * 0.010)


def test_range_cut_uses_both_true_positions() -> None:
    r = radio()
    r.receive([beacon(1, 0, (1.9, 0.0)), beacon(2, 0, (2.1, 0.0))], 0.0, HERE)
    assert r.counts["out_of_range"] == 1
    assert len(r.inbox(0.0, 0)) == 1
    r.receive([beacon(2, 1, (2.1, 0.0))], 0.1, (0.5, 0.0))  # receiver moved
    assert r.counts["out_of_range"] == 1 and len(r.inbox(0.1, 0)) == 2


def test_loss_is_the_keyed_lockstep_stream_by_sequence_number() -> None:
    senders, seqs = np.repeat([1, 2, 3], 400), np.tile(np.arange(400), 3)
    expected = streams.uniform(SEED, "radio/loss", seqs, senders, SLOT) < 0.5
    at_once, one_by_one = radio(loss=0.5), radio(loss=0.5)
    at_once.receive([beacon(s, q) for s, q in zip(senders, seqs, strict=True)], 0.0, HERE)
    for q in range(400):  # interleaved senders, one beacon per call: the same decisions
        for s in (3, 1, 2):
            one_by_one.receive([beacon(s, q)], 0.0, HERE)
    for r in (at_once, one_by_one):
        assert r.counts["received"] == len(seqs)
        assert r.counts["lost"] == int(expected.sum())
        r.inbox(0.0, 0)
        assert r.counts["heard"] == len(seqs) - int(expected.sum())
    assert 0.45 < expected.mean() < 0.55


def test_burst_states_at_the_extremes() -> None:
    from fluidswarm.agent.radio import Burst

    always_bad = radio(burst=Burst(1.0, 0.0, 1.0))
    never_bad = radio(burst=Burst(0.0, 1.0, 1.0))
    for q in range(50):
        always_bad.receive([beacon(1, q)], 0.0, HERE)
        never_bad.receive([beacon(1, q)], 0.0, HERE)
    assert always_bad.counts["lost"] == 50
    assert never_bad.counts["lost"] == 0


def test_old_beacons_are_forgotten_and_late_ones_expire() -> None:
    """Ages are in the world's ticks: the receiver's state tick minus the tick of the
    sender's state, both from the world's clock."""
    r = radio(max_age=5)
    r.receive([beacon(1, 10)], 0.0, HERE)
    assert len(r.inbox(0.0, 10)) == 1
    assert len(r.inbox(0.1, 15)) == 1  # exactly max_age ticks old: kept
    assert r.inbox(0.2, 16) == []
    slow = radio(latency_ms=500.0, max_age=5)
    slow.receive([beacon(1, 10)], 0.0, HERE)
    assert slow.inbox(0.4, 12) == []  # not yet due
    assert slow.inbox(0.5, 16) == []  # due, but already too old
    assert slow.counts["expired"] == 1 and slow.counts["heard"] == 0


def test_reordered_and_own_beacons_are_dropped() -> None:
    r = radio()
    r.receive([beacon(SLOT, 0), beacon(1, 5)], 0.0, HERE)
    r.receive([beacon(1, 5), beacon(1, 3)], 0.01, HERE)
    assert r.counts["received"] == 3  # its own beacon is not counted
    assert r.counts["reordered"] == 2
    assert len(r.inbox(0.02, 0)) == 1
    assert r.counts["heard"] == 1


def test_the_radio_gives_the_controller_what_the_lockstep_radio_gives() -> None:
    """The same beacons held: the same rows, hence the same control bits."""
    beacons = [beacon(s, 3, (0.2 * s, 0.2)) for s in (4, 1, 7, 2)]  # all in range
    rt = radio()
    rt.receive(beacons, 1.0, HERE)
    lock = RobotRadio(model(), SLOT)
    order = sorted(beacons, key=lambda b: b.sender)
    lock.hear(
        3,
        [b.sender for b in order],
        [b.beacon for b in order],
        model().channel,
        [b.true_x for b in order],
        HERE,
    )
    a, b = rt.inbox(1.0, 4), lock.inbox(4)
    assert a == b and len(a) == 4
    scn = load_scenario(SCENARIO, dict(parse_override(s) for s in SMALL))
    params = Sph.law(scn)
    own = (0.1, 0.1, 0.2, 0.0)
    values_a, values_b = [h.values for h in a], [h.values for h in b]
    assert control_one(params, own, 1000.0, values_a, (0.6, 0.8)) == control_one(
        params, own, 1000.0, values_b, (0.6, 0.8)
    )


# ------------------------------------------------------------------ the physics clock


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0
        self.stall_at: dict[int, float] = {}  # publish of tick k takes this long (s)

    def __call__(self) -> float:
        return self.t

    def sleep(self, s: float) -> None:
        self.t += s


class FakeFleet:
    """Controls scripted by tick: at tick k, `script[k]` arrives (after the state)."""

    def __init__(self, scn: object, clock: FakeClock, script: dict) -> None:
        self.x0 = start_positions(scn)
        self.n = len(self.x0)
        self.m = 1  # the sph controller's telemetry: rho
        self.time_scale = 0.5
        self.counts = wire.MessageCounts()
        self.clock = clock
        self.script = script
        self.gone: dict[int, float] = {}
        self.polls = 0
        self.published: list[int] = []
        self.slots: list[list[int]] = []  # the robots each state went to
        self.noise: list[float] = []  # largest |sensed x - true x| of each state (m)
        self.bodies: list[object] = []  # the Bodies of each state (None: none sensed)
        self._tick = -1

    def publish_newest(
        self,
        tick: int,
        x: np.ndarray,
        v: np.ndarray,
        true_x: np.ndarray,
        bodies: object,
        field_version: int = 0,
        slots: list[int] | None = None,
    ) -> None:
        assert field_version == 0  # no movers in the field here
        self.slots.append(list(range(len(x))) if slots is None else slots)
        self.published.append(tick)
        self.bodies.append(bodies)
        self.noise.append(float(np.abs(x - true_x).max()))
        self._tick = tick
        self.clock.t += self.clock.stall_at.get(tick, 0.0)

    def poll(self) -> None:
        self.polls += 1

    def dead(self, alive: np.ndarray) -> list[int]:
        return []

    def take_rejoined(self) -> list[int]:
        return []

    def take_newest(self) -> list[messages.RealtimeControl]:
        return self.script.pop(self._tick, [])


def realtime_engine(scn: Scenario, fleet: FakeFleet, clock: FakeClock) -> Engine:
    """The real-time engine around a fake fleet, on a fake clock."""
    robots = RealtimeRobots(scn, fleet, clock=clock)  # type: ignore[arg-type]
    wall = WallClock(scn.time.dt, fleet.time_scale, clock=clock, sleep=clock.sleep)
    return Engine(scn, robots, fleet.x0, fleet.m, wall)


def rt_control(slot: int, loop: int, state_tick: int, u: tuple) -> messages.RealtimeControl:
    counts = dict.fromkeys(messages.REALTIME_COUNTS, 0) | {"lost": 2, "heard": 3}
    return messages.RealtimeControl(loop, state_tick, slot, np.array(u), (999.0,), counts)


@pytest.mark.parametrize("how", ["spread", "together"])
def test_each_robot_gets_its_states_at_its_own_phase_of_the_period(how: str) -> None:
    """A control period of 5 ticks: every robot gets one state per period, at the tick of
    its phase (slot i at floor(5 i / n)), or all at tick 0 of it ("together")."""
    changes = [*SMALL, "control.period=0.05", f"control.phases={how}"]
    scn = load_scenario(SCENARIO, dict(parse_override(s) for s in changes))
    clock = FakeClock()
    fleet = FakeFleet(scn, clock, {})
    realtime_engine(scn, fleet, clock).run(ticks=20)
    n, steps = fleet.n, scn.period_ticks
    assert steps == 5 and n >= steps
    got: dict[int, list[int]] = {i: [] for i in range(n)}
    for tick, slots in zip(fleet.published, fleet.slots, strict=True):
        for i in slots:
            got[i].append(tick)
    for i, ticks in got.items():
        phase = (i * steps) // n if how == "spread" else 0
        assert ticks == list(range(phase, 20, steps)), i
    per_tick = {len(s) for s in fleet.slots}
    assert per_tick == ({n} if how == "together" else {n // steps, -(-n // steps)} - {0})


def test_physics_holds_the_latest_control_and_counts_overruns_and_ages() -> None:
    scn = load_scenario(SCENARIO, dict(parse_override(s) for s in SMALL))
    clock = FakeClock()
    clock.stall_at = {5: 0.105}  # tick 5 takes 0.105 s, more than 5 periods of 0.02 s
    script = {
        2: [rt_control(0, 0, 1, (1.0, 0.0))],
        6: [rt_control(0, 1, 5, (0.0, 2.0)), rt_control(0, 0, 1, (9.0, 9.0))],  # stale 2nd
    }
    fleet = FakeFleet(scn, clock, script)
    engine = realtime_engine(scn, fleet, clock)
    summary = engine.run(ticks=12)
    assert fleet.published == list(range(12))
    assert fleet.slots == [list(range(fleet.n))] * 12  # a control step every tick: one phase
    # The same physics with the held controls: zero, then (1, 0) from tick 2, (0, 2) from 6.
    world = World(scn, fleet.x0)
    for k in range(12):
        u = np.zeros((fleet.n, 2))
        u[0] = (0.0, 0.0) if k < 2 else (1.0, 0.0) if k < 6 else (0.0, 2.0)
        world.step(u)
    assert np.array_equal(engine.world.x, world.x)
    sched = summary.ledger["schedule"]
    assert sched["period_ms"] == pytest.approx(20.0)
    # Tick 5 ends after ticks 6..10 were due; ticks 6..10 run back to back to catch up,
    # 6..9 ending after their successor was due, tick 10 in time.
    assert sched["overruns"] == 5
    assert sched["max_lag_ms"] == pytest.approx(85.0)
    age = summary.ledger["control_age"]
    assert age["samples"] + age["zero_held"] == fleet.n * 12
    assert age["samples"] == 12 - 2  # robot 0 from tick 2
    # ages: ticks 2-5 from state 1 (1, 2, 3, 4), ticks 6-11 from state 5 (1..6)
    assert age["ticks"]["max"] == 6
    assert summary.ledger["messages"]["controls_superseded"] == 1
    assert summary.ledger["robots"]["lost"][0] == 2
    assert summary.ledger["totals"]["heard"] == 3
    assert max(fleet.noise) == 0.0  # no [sensing] noise: sensed = true
    assert fleet.polls == 1  # the children are checked once a wall second (tick 0 here)
    assert summary.ledger["departed"] == []


def test_states_carry_the_sensing_noise_and_the_true_position() -> None:
    scn = load_scenario(
        SCENARIO, dict(parse_override(s) for s in [*SMALL, "sensing.position_noise=0.05"])
    )
    clock = FakeClock()
    fleet = FakeFleet(scn, clock, {})
    realtime_engine(scn, fleet, clock).run(ticks=3)
    assert len(fleet.noise) == 3 and 0.0 < min(fleet.noise) and max(fleet.noise) < 0.5


def test_states_carry_the_sensed_bodies_and_the_robot_reacts_to_them() -> None:
    scn = load_scenario(SCENARIO, dict(parse_override(s) for s in [*SMALL, "sensing.range=1.5"]))
    clock = FakeClock()
    fleet = FakeFleet(scn, clock, {})
    realtime_engine(scn, fleet, clock).run(ticks=2)
    first = fleet.bodies[0]
    assert first is not None and first.robot(4)  # the middle robot senses its neighbours
    # The robot process's side: a state with bodies within r0 gives another control.
    config = robot_config(scn)
    robot = RealtimeRobot(config, 4, (5.0, 5.0), Sph)
    state = messages.State(0, -1, (5.0, 5.0), (0.0, 0.0), (5.0, 5.0), (5.0, 5.0),
                           config.radio.channel, ((5.5, 5.0),))  # fmt: skip
    robot.take(messages.decode_state(messages.encode_state(*state)))
    robot.steer((1.0, 0.0))
    rho = robot.runtime.controller.rho  # the sph controller's memory before its step
    u, _, _ = robot.step(0.0)
    law = Sph.law(scn)
    alone = control_one(law, (5.0, 5.0, 0.0, 0.0), rho, [], (1.0, 0.0))
    with_body = control_one(law, (5.0, 5.0, 0.0, 0.0), rho, [], (1.0, 0.0), ((5.5, 5.0),))
    assert u == with_body[0] and u[0] < alone[0][0]  # pushed back from the body ahead


def test_a_robot_times_the_world_period_when_the_time_scale_changes() -> None:
    """`--time-scale auto` changes the scale under the running robots: each judges its
    overruns against the period of the states it is given, skipped ones included."""
    pace = Pace(assigned=0.5, steps=5)
    assert pace.period == 0.5  # nothing seen: the assigned one
    now, tick = 100.0, 0
    for _ in range(PACE_STATES):
        pace.saw(tick, now)
        tick, now = tick + 5, now + 0.5
    assert pace.period == pytest.approx(0.5)
    for k in range(PACE_STATES):  # the scale goes up 10x; every other state skipped
        step = 2 if k % 2 else 1
        tick, now = tick + 5 * step, now + 0.05 * step
        pace.saw(tick, now)
    assert pace.period == pytest.approx(0.05)


def test_realtime_refuses_what_it_does_not_apply(tmp_path: Path) -> None:
    scenario = tmp_path / "frozen.toml"
    scenario.write_text(
        SCENARIO.read_text() + '\n[[faults]]\nkind = "freeze"\nat = 1.0\nrobots = [0]\n'
    )
    argv = ["run", str(scenario), "--out", str(tmp_path / "out"), "--engine", "processes"]
    argv += ["--realtime", "--quiet", *[a for s in SMALL for a in ("--set", s)]]
    assert cli.main(argv) == 2
    assert live_children() == []
    assert not (tmp_path / "out" / "processes").exists()  # refused before anything started


@pytest.mark.processes
def test_realtime_kills_robots_for_real_and_they_stop_where_they_die(tmp_path: Path) -> None:
    argv = ["run", str(SCENARIO), "--out", str(tmp_path), "--engine", "processes", "--realtime"]
    argv += ["--time-scale", "0.25", "--record-every", "1", "--quiet"]
    settings = [*SMALL, "failure.fraction=0.34", "failure.at=1.0"]
    argv += [a for s in settings for a in ("--set", s)]
    assert cli.main(argv) == 0
    faults = json.loads((tmp_path / "ledger.json").read_text())["faults"]
    kills = [e for e in faults["events"] if e["kind"] == "kill"]
    assert len(kills) == 1 and kills[0]["tick"] == 100 and len(kills[0]["robots"]) == 3
    assert faults["totals"]["alive_at_end"] == 6
    dead = kills[0]["robots"]
    traj = load_trajectory(tmp_path)
    assert np.array_equal(
        traj["x"][100:, dead], np.broadcast_to(traj["x"][100, dead], traj["x"][100:, dead].shape)
    )
    assert np.abs(traj["x"][-1] - traj["x"][100]).max() > 0.05  # the survivors moved on
    logs = sorted((tmp_path / "processes").glob("agent-*.log"))
    said_goodbye = [p for p in logs if "stopped (run over)" in p.read_text()]
    assert len(logs) == 9 and len(said_goodbye) == 6  # the killed ones died without a word
    assert json.loads((tmp_path / "metrics.json").read_text())["n_alive"] == 6
    assert live_children() == []


# ------------------------------------------------------------------ a real run


@pytest.fixture(scope="module")
def lossy_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("realtime")
    argv = ["run", str(SCENARIO), "--out", str(out), "--engine", "processes", "--realtime"]
    argv += ["--time-scale", "0.25", "--seed", str(SEED), "--record-every", "1", "--quiet"]
    argv += [a for s in LOSSY for a in ("--set", s)]
    # Timed as benchmarks/realtime_breakdown.py times a run (the robots inherit it).
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv(profile.ENV, str(out / "profile.jsonl"))
        assert cli.main(argv) == 0
    return out


@pytest.mark.processes
def test_realtime_run_moves_the_swarm_and_records_everything(lossy_run: Path) -> None:
    assert json.loads((lossy_run / "status.json").read_text())["state"] == "complete"
    traj = load_trajectory(lossy_run)
    assert traj["x"].shape == (301, 9, 2)
    assert np.array_equal(traj["tick"], np.arange(301))
    assert np.isfinite(traj["x"]).all()
    scn = load_scenario(lossy_run / "scenario.toml", {})
    d0 = curve_distance(scn, traj["x"][0]).mean()
    d1 = curve_distance(scn, traj["x"][-1]).mean()
    assert d1 < d0 - 0.5  # toward the circle
    metrics = json.loads((lossy_run / "metrics.json").read_text())
    assert metrics["n_robots"] == 9 and metrics["ticks"] == 300
    assert (lossy_run / "snapshots.png").stat().st_size > 0


@pytest.mark.processes
def test_realtime_run_applies_loss_and_reports_counts(lossy_run: Path) -> None:
    ledger = json.loads((lossy_run / "ledger.json").read_text())
    assert ledger["mode"] == "realtime"
    totals = ledger["totals"]
    assert totals["heard"] > 0  # latency holds beacons, it does not lose them
    assert 0.35 < totals["loss_fraction"] < 0.65
    assert totals["malformed"] == 0
    robots = ledger["robots"]
    assert min(robots["loops"]) > 0 and min(robots["controls"]) > 0
    age = ledger["control_age"]
    assert age["samples"] + age["zero_held"] == 9 * 300
    assert age["samples"] > 0
    assert ledger["schedule"]["ticks"] == 300 and ledger["schedule"]["overruns"] >= 0


@pytest.mark.processes
def test_a_timed_run_records_when_each_state_went_out_and_each_step_ran(
    lossy_run: Path,
) -> None:
    """The world's publications and takes, each robot's parts and step times, on one
    monotonic clock: what benchmarks/realtime_breakdown.py joins."""
    rows = [json.loads(s) for s in (lossy_run / "profile.jsonl").read_text().splitlines()]
    world = [r for r in rows if r.get("role") == "world"]
    robots = sorted((r for r in rows if "slot" in r), key=lambda r: r["slot"])
    assert len(world) == 1 and [r["slot"] for r in robots] == list(range(9))
    published = {k: (t0, t1) for k, t0, t1 in world[0]["published"]}
    assert published and all(t0 <= t1 for t0, t1 in published.values())
    steps = 0
    for r in robots:
        assert set(r["wall_ns"]) == set(profile.REALTIME_PARTS)
        assert len(r["steps"]) == r["ticks"] > 0
        for tick, waited, started, done in r["steps"]:
            assert waited <= started <= done
            assert published[tick][0] <= started  # never before its state went out
        steps += r["ticks"]
    taken = world[0]["taken"]
    assert 0 < len(taken) <= steps
    for slot, tick, t in taken:
        assert 0 <= slot < 9 and published[tick][0] < t  # a control of a state sent


@pytest.mark.processes
def test_no_child_outlives_a_realtime_run(lossy_run: Path) -> None:
    assert live_children() == []
    logs = sorted((lossy_run / "processes").glob("agent-*.log"))
    assert len(logs) == 9
    for p in logs:
        text = p.read_text()
        assert "stopped (run over); realtime" in text, text[-500:]


def test_realtime_needs_the_processes_engine(tmp_path: Path) -> None:
    argv = ["run", str(SCENARIO), "--out", str(tmp_path), "--realtime", "--quiet"]
    assert cli.main(argv) == 2


def test_the_ledger_says_when_the_robots_fall_behind() -> None:
    scn = load_scenario(SCENARIO, dict(parse_override(s) for s in SMALL))
    n = 9
    prompt = {k: [rt_control(i, k, k, (0.0, 0.0)) for i in range(n)] for k in range(20)}
    late = {2: [rt_control(i, 0, 1, (0.0, 0.0)) for i in range(n)]}  # then nothing
    verdicts = {}
    for name, script in (("prompt", prompt), ("late", late)):
        clock = FakeClock()
        summary = realtime_engine(scn, FakeFleet(scn, clock, script), clock).run(ticks=20)
        verdicts[name] = summary.ledger["keeping_up"]
    assert verdicts["prompt"]["ok"] and verdicts["prompt"]["reason"] == ""
    assert verdicts["prompt"]["control_age_p95_periods"] <= 1.0
    assert not verdicts["late"]["ok"]
    assert "control age p95" in verdicts["late"]["reason"]
    assert verdicts["late"]["control_age_p95_periods"] > 2.0


def test_auto_tries_the_scales_up_to_its_maximum_and_refuses_a_bad_one() -> None:
    from fluidswarm.orchestrator.emulation.realtime_robots import auto_scales

    assert auto_scales("auto") == (0.1, 0.2, 0.3, 0.5, 0.7, 1.0)
    assert auto_scales("auto:2") == (0.1, 0.2, 0.3, 0.5, 0.7, 1.0, 1.5, 2.0)
    assert auto_scales("auto:0.4") == (0.1, 0.2, 0.3, 0.4)
    for bad, says in (
        ("auto:0.05", "the maximum 0.05 is below the smallest scale auto tries, 0.1"),
        ("auto:x", "MAX must be a number"),
        ("auto:-1", "MAX must be a finite number > 0"),
        ("automatic", "expected a number > 0, auto or auto:MAX"),
    ):
        with pytest.raises(ValueError, match=re.escape(f"--time-scale {bad}: {says}")):
            auto_scales(bad)


@pytest.mark.processes
def test_auto_chooses_a_scale_that_the_whole_run_then_keeps_up_with(tmp_path: Path) -> None:
    """Nine robots at a control period of 5 ticks: the warm-up waits for every robot's
    tile and neighbours, says what each scale measured, and the run at the scale it
    chose ends keeping up."""
    out = tmp_path / "auto"
    argv = ["run", str(SCENARIO), "--out", str(out), "--engine", "processes", "--realtime"]
    # Up to 0.5: nine robots keep up there with room to spare, so the test asks whether
    # the choice is confirmed, not how fast this machine is this minute (at 1.0 a busy
    # machine decides it).
    argv += ["--time-scale", "auto:0.5", "--quiet", "--allow-unstable"]
    argv += [a for s in [*SMALL, "control.period=0.05"] for a in ("--set", s)]
    assert cli.main(argv) == 0
    log = (out / "log.txt").read_text()
    assert "warm-up: every robot computed 3 steps" in log
    tried = re.findall(r"warm-up at time scale ([\d.]+): (keeps up|falls behind)", log)
    assert tried and tried[0] == ("0.1", "keeps up")
    assert all(
        "measured control age p95" in line for line in log.splitlines() if "warm-up at" in line
    )
    chosen = float(re.search(r"--time-scale auto:0.5 chose ([\d.]+)", log).group(1))
    assert chosen == max(float(s) for s, verdict in tried if verdict == "keeps up")
    assert chosen >= 0.5  # nine robots: far from the machine's limit
    ledger = json.loads((out / "ledger.json").read_text())
    assert ledger["schedule"]["time_scale"] == chosen
    assert ledger["keeping_up"]["ok"], ledger["keeping_up"]
