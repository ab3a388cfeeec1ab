"""Shared fixtures and the test tiers (README.md, "Test tiers").

Tiers are markers, registered in pyproject.toml:
- `processes`: the test starts OS processes (robot processes, the field service, routers,
  fluidswarm or python subprocesses). A test without the marker that starts one fails
  (`subprocess.Popen` refuses), so `-m "not processes and not docker"` really starts none.
- `docker`: the test needs a docker daemon. Without one (or without compose, or without
  debootstrap to build the base image) it is skipped, with the reason and how to get one;
  nothing is ever installed from here. Under FLUIDSWARM_REQUIRE_DOCKER=1 (.ci/run) that
  skip is a failure, and so is a session in which no docker test ran.

The terminal summary ends with a line counting the docker tests that ran.
"""

from __future__ import annotations

import functools
import os
import shutil
import subprocess
from collections.abc import Generator
from pathlib import Path

import pytest
from field_helpers import SCENARIOS, ShippedField

from fluidswarm.fieldsvc import Field

REQUIRE_DOCKER_ENV = "FLUIDSWARM_REQUIRE_DOCKER"
HOW_TO_GET_DOCKER = "`sudo bash docker/setup-host.sh` installs and starts it, or run `bash .ci/run`"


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


# ------------------------------------------------------------------ the processes tier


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
    real = subprocess.Popen._execute_child  # type: ignore[attr-defined]

    def refuse(self: subprocess.Popen, args: object, *rest: object, **kw: object) -> None:
        pytest.fail(
            f"{item.nodeid} starts a process ({args!r}): mark it @pytest.mark.processes",
            pytrace=False,
        )

    subprocess.Popen._execute_child = refuse  # type: ignore[attr-defined]
    try:
        return (yield)
    finally:
        subprocess.Popen._execute_child = real  # type: ignore[attr-defined]


# ------------------------------------------------------------------ the docker tier


def _answers(argv: list[str]) -> bool:
    try:
        return subprocess.run(argv, capture_output=True, timeout=60).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


@functools.cache
def docker_missing() -> str | None:
    """Why the docker tier cannot run here (None if it can): what docker/setup-host.sh
    would provide and is not there."""
    from fluidswarm.orchestrator.deploy.compose import LOCAL_BASE

    if shutil.which("docker") is None:
        return f"needs docker (not on PATH): {HOW_TO_GET_DOCKER}"
    if not _answers(["docker", "info"]):
        return f"needs a running docker daemon (`docker info` fails): {HOW_TO_GET_DOCKER}"
    if not (_answers(["docker", "compose", "version"]) or shutil.which("docker-compose")):
        return f"needs docker compose or docker-compose: {HOW_TO_GET_DOCKER}"
    if not (shutil.which("debootstrap") or _answers(["docker", "image", "inspect", LOCAL_BASE])):
        return f"needs debootstrap to build the base image {LOCAL_BASE}: {HOW_TO_GET_DOCKER}"
    return None


def docker_required() -> bool:
    return os.environ.get(REQUIRE_DOCKER_ENV, "") not in ("", "0")


def pytest_runtest_setup(item: pytest.Item) -> None:
    if not marked(item, "docker") or (reason := docker_missing()) is None:
        return
    if docker_required():
        pytest.fail(f"{REQUIRE_DOCKER_ENV}=1 and the docker tier {reason}", pytrace=False)
    pytest.skip(reason)


class DockerTally:
    """What became of each docker test of this session."""

    def __init__(self) -> None:
        self.outcomes: dict[str, str] = {}  # nodeid: passed, failed, error or skipped
        self.called: set[str] = set()  # the nodeids whose test function ran

    def add(self, report: pytest.TestReport) -> None:
        if "docker" not in report.keywords:
            return
        if report.when == "call":
            self.called.add(report.nodeid)
        if report.skipped:
            now = "skipped"
        elif report.failed:
            now = "failed" if report.when == "call" else "error"
        elif report.when == "call":
            now = "passed"
        else:
            return
        if self.outcomes.get(report.nodeid, "passed") == "passed":
            self.outcomes[report.nodeid] = now

    def count(self, outcome: str) -> int:
        return sum(o == outcome for o in self.outcomes.values())

    def refused(self) -> bool:
        """Under FLUIDSWARM_REQUIRE_DOCKER: some docker test did not run, or none did."""
        ran = len(self.called)
        return docker_required() and (ran < len(self.outcomes) or ran == 0)

    def line(self) -> str:
        counts = ", ".join(f"{self.count(o)} {o}" for o in ("passed", "failed", "error"))
        skipped = self.count("skipped")
        return f"docker tier: {len(self.called)} docker tests ran ({counts}), {skipped} skipped"


TALLY = DockerTally()


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    TALLY.add(report)


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    if TALLY.refused() and exitstatus == pytest.ExitCode.OK:
        session.exitstatus = pytest.ExitCode.TESTS_FAILED


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter) -> None:
    if not (TALLY.outcomes or docker_required()):
        return
    terminalreporter.write_line(TALLY.line())
    if TALLY.refused():
        terminalreporter.write_line(
            f"{REQUIRE_DOCKER_ENV}=1: every docker test must run, and at least one must"
        )
