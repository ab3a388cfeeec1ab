"""agent/profile.py: off, a null profile reads no clock and writes nothing; on, laps
partition the time."""

from __future__ import annotations

import itertools
import json
import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from fluidswarm.agent import profile


def _never() -> int:
    raise AssertionError("a clock was read while profiling is off")


def _clock(*readings: int) -> Callable[[], int]:
    """A fake clock: the given readings in turn."""
    it = iter(readings)
    return lambda: next(it)


def test_off_without_the_variable_and_reads_no_clock(capsys: pytest.CaptureFixture[str]) -> None:
    for env in ({}, {profile.ENV: ""}, {"OTHER": "1"}):
        off = profile.from_env(env, cpu_clock=_never, wall_clock=_never)
        assert off is profile.OFF
        off.start()  # what the robot's loop calls, as on a Profile: nothing happens
        off.lap("state")
        off.tick()
        off.write(slot=0)
    assert capsys.readouterr() == ("", "")


def test_the_null_profile_offers_what_the_loop_calls() -> None:
    """Profile and NullProfile both are a Profiler: the same methods, the same signatures."""
    import inspect

    for name in ("start", "lap", "tick", "write"):
        want = inspect.signature(getattr(profile.Profiler, name))
        assert inspect.signature(getattr(profile.Profile, name)) == want, name
        assert inspect.signature(getattr(profile.NullProfile, name)) == want, name


@pytest.mark.processes
def test_the_robot_loop_is_off_unless_asked() -> None:
    # In a fresh interpreter without the variable, whatever this one's environment holds.
    env = {k: v for k, v in os.environ.items() if k != profile.ENV}
    code = "from fluidswarm.agent import lockstep, profile; print(lockstep.PROFILE is profile.OFF)"
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == "True"


def test_laps_charge_each_part_and_sum_to_the_loop() -> None:
    # readings: at creation, start, then one per lap
    cpu = _clock(0, 100, 130, 180, 200, 1200, 1210)
    wall = _clock(0, 1000, 1500, 1600, 1700, 9700, 9750)
    p = profile.from_env({profile.ENV: "stderr"}, cpu_clock=cpu, wall_clock=wall)
    assert isinstance(p, profile.Profile)
    p.start()  # 100 / 1000: what came before is not charged
    for part in ("state", "beacons", "field"):
        p.lap(part)
    p.tick()
    p.lap("field")  # a part charged twice adds up
    p.lap("publish")
    p.tick()
    assert p.cpu_ns == {
        "state": 30,
        "beacons": 50,
        "radio": 0,
        "controller": 0,
        "field": 20 + 1000,
        "publish": 10,
        "other": 0,
    }
    assert sum(p.cpu_ns.values()) == 1210 - 100
    assert sum(p.wall_ns.values()) == 9750 - 1000
    assert p.wall_ns["field"] == 100 + 8000
    report = p.report(slot=3)
    assert report["slot"] == 3 and report["ticks"] == 2
    assert report["cpu_ns"] == p.cpu_ns and set(report["wall_ns"]) == set(profile.PARTS)


def test_unknown_part_is_an_error() -> None:
    p = profile.Profile(cpu_clock=itertools.count().__next__, wall_clock=itertools.count().__next__)
    with pytest.raises(KeyError):
        p.lap("nonsense")


def test_reports_go_to_stderr_or_are_appended_to_a_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    ticking = itertools.count().__next__
    profile.Profile("stderr", ticking, ticking).write(slot=0)
    line = capsys.readouterr().err
    assert line.startswith("profile ") and json.loads(line.split(" ", 1)[1])["slot"] == 0
    target = tmp_path / "profile.jsonl"
    for slot in (1, 2):
        p = profile.from_env({profile.ENV: str(target)}, cpu_clock=ticking, wall_clock=ticking)
        assert isinstance(p, profile.Profile)
        p.write(slot=slot)
    rows = [json.loads(s) for s in target.read_text().splitlines()]
    assert [r["slot"] for r in rows] == [1, 2]
