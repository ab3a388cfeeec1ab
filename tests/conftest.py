"""Shared fixtures, and the test tiers (README.md, "Test tiers"; the machinery is
tests/tiers.py).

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
