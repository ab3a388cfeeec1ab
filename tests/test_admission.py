"""Starting a swarm without starving it (orchestrator/emulation/launch.py): robots are
started in a window of SPAWN_WINDOW still joining, a window that never moves is an error
that says how far the join got, and a zenoh session that will not close never hides why
the run ended. No process is started: a stand-in fleet counts the joins."""

from __future__ import annotations

import pytest
import zenoh

from fluidswarm.common.errors import EmulationError
from fluidswarm.orchestrator.emulation import launch


class CountingFleet:
    """One more robot joined every `looks` times the launcher looks, up to `cap`."""

    def __init__(self, n: int, looks: int, cap: int) -> None:
        self.n, self.looks, self.cap = n, looks, cap
        self.joined = self.seen = 0
        self.checks = 0

    def ready(self) -> int:
        self.seen += 1
        if self.seen % self.looks == 0:
            self.joined = min(self.joined + 1, self.cap)
        return self.joined

    def check(self) -> None:
        self.checks += 1


def test_a_robot_is_started_only_while_fewer_than_the_window_are_joining(monkeypatch) -> None:
    monkeypatch.setattr(launch, "SPAWN_WINDOW", 4)
    fleet = CountingFleet(n=20, looks=3, cap=20)
    for started in range(20):
        launch._wait_for_window(fleet, started)
        # On return the robot about to start has fewer than 4 ahead of it still joining.
        assert started - fleet.joined < 4
    assert fleet.checks > 0  # it waited, and looked at the children while waiting


def test_the_first_robots_start_without_waiting(monkeypatch) -> None:
    monkeypatch.setattr(launch, "SPAWN_WINDOW", 64)
    fleet = CountingFleet(n=100, looks=1, cap=0)
    for started in range(64):
        launch._wait_for_window(fleet, started)
    assert fleet.checks == 0


def test_a_window_that_never_moves_says_how_far_the_join_got(monkeypatch) -> None:
    monkeypatch.setattr(launch, "SPAWN_WINDOW", 4)
    monkeypatch.setattr(launch, "JOIN_TIMEOUT_S", 0.2)
    fleet = CountingFleet(n=10, looks=1, cap=3)
    with pytest.raises(
        EmulationError, match=r"4 robot processes started, none joined .* 0.2 s \(3 of 10 joined"
    ):
        launch._wait_for_window(fleet, 7)


class StuckSession:
    def close(self) -> None:
        raise zenoh.ZError("close operation timed out!")


def test_a_session_that_will_not_close_is_said_and_hides_nothing() -> None:
    said: list[str] = []
    launch._close(StuckSession(), said.append)  # no exception: the run's own error stands
    assert said == ["processes: closing the zenoh session: close operation timed out!"]
