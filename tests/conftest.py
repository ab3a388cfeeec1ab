"""Shared fixtures, and the test tiers (CONTRIBUTING.md, "Test tiers"; the machinery is
tests/support/tiers.py).

Tiers are markers, registered in pyproject.toml:
- `processes`: the test starts OS processes (robot processes, the field service, routers,
  fluidswarm or python subprocesses). A test without the marker that starts one fails,
  so `-m "not processes and not docker"` really starts none.
- `docker`: the test needs a docker daemon. Without one (or without compose, or without
  debootstrap to build the base image) it is skipped, with the reason and how to get one;
  nothing is ever installed from here. Under FLUIDSWARM_REQUIRE_DOCKER=1 (.ci/run) that
  skip is a failure, and so is a session in which no docker test ran.
- `browser`: the test drives Debian's chromium through selenium; skipped without them,
  a failure under FLUIDSWARM_REQUIRE_BROWSER=1 (.ci/run).

pytest's summary ends with a line counting the docker tests that ran (.ci/run reads it).
"""

from __future__ import annotations

from collections.abc import Generator
from pathlib import Path

import pytest
import tiers
from field_helpers import SCENARIOS, ShippedField

from fluidswarm.fieldsvc import Field

# ------------------------------------------------------------------ field cache


@pytest.fixture(scope="session")
def field_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The field cache of this test session (a field is solved once, then loaded); give
    it to child processes as FLUIDSWARM_CACHE."""
    return tmp_path_factory.mktemp("field-cache", numbered=False)


@pytest.fixture(scope="session")
def shipped_field(field_cache: Path) -> ShippedField:
    """Loads the field of a shipped scenario by name (e.g. "fig2_field") via `field_cache`."""

    def load(name: str) -> Field:
        return Field.from_scenario(SCENARIOS / f"{name}.toml", cache_dir=field_cache)

    return load


# ------------------------------------------------------------------ a small record


@pytest.fixture(scope="session")
def killed_record(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The record of an in-process fig3 run of 20 robots, 2 s, every 5th tick, robots 3
    and 7 killed at 1 s (tests/test_render.py, tests/test_view.py)."""
    from fluidswarm.orchestrator import cli

    out = tmp_path_factory.mktemp("record")
    scenario = SCENARIOS / "fig3_circle_obstacle.toml"
    argv = ["run", str(scenario), "--out", str(out), "--quiet", "--record-every", "5"]
    small = ["swarm.count=20", "swarm.start.rows=5", "swarm.start.cols=4", "time.duration=2"]
    kill = 'faults=[{kind="kill", at=1.0, robots=[3, 7]}]'
    assert cli.main(argv + [a for s in (*small, kill) for a in ("--set", s)]) == 0
    return out


# ------------------------------------------------------------------ the tiers


def marked(item: pytest.Item, *names: str) -> bool:
    return any(item.get_closest_marker(name) is not None for name in names)


@pytest.hookimpl(wrapper=True)
def pytest_runtest_protocol(
    item: pytest.Item, nextitem: pytest.Item | None
) -> Generator[None, object, object]:
    """A test not marked `processes` (or `docker`) may not start a process, in its own
    body or in a fixture it is the first to use."""
    if marked(item, "processes", "docker"):
        return (yield)
    with tiers.no_processes(item.nodeid):
        return (yield)


def pytest_runtest_setup(item: pytest.Item) -> None:
    if marked(item, "docker") and (reason := tiers.docker_missing()) is not None:
        tiers.skip_or_fail(reason)
    if marked(item, "browser") and (reason := tiers.browser_missing()) is not None:
        tiers.skip_or_fail_browser(reason)


TALLY = tiers.DockerTally()


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    TALLY.add(report)


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    if TALLY.refused() and exitstatus == pytest.ExitCode.OK:
        session.exitstatus = pytest.ExitCode.TESTS_FAILED


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter) -> None:
    if not (TALLY.outcomes or tiers.docker_required()):
        return
    terminalreporter.write_line(TALLY.line())
    if TALLY.refused():
        terminalreporter.write_line(
            f"{tiers.REQUIRE_DOCKER_ENV}=1: every docker test must run, and at least one must"
        )
