"""The test tiers' machinery (tests/conftest.py hooks it in; README.md, "Test tiers").

- `no_processes`: while a test not marked `processes` runs, `subprocess.Popen` refuses.
- `docker_missing`: why the docker tier cannot run on this machine, with how to fix it.
- `skip_or_fail`: a docker test that cannot run is skipped, or fails under
  FLUIDSWARM_REQUIRE_DOCKER=1 (.ci/run).
- `browser_missing`, `skip_or_fail_browser`: the same for the browser tests (chromium),
  failed under FLUIDSWARM_REQUIRE_BROWSER=1 (.ci/run).
- `DockerTally`: what became of each docker test; its `line()` ends pytest's summary.
"""

from __future__ import annotations

import contextlib
import functools
import os
import shutil
import subprocess
from collections.abc import Iterator
from typing import Protocol

import pytest

REQUIRE_DOCKER_ENV = "FLUIDSWARM_REQUIRE_DOCKER"
REQUIRE_BROWSER_ENV = "FLUIDSWARM_REQUIRE_BROWSER"
HOW_TO_GET_BROWSER = (
    "`sudo apt-get install chromium chromium-driver` and `pip install -e '.[test]'` "
    "(selenium), or run `bash .ci/run`"
)
HOW_TO_GET_DOCKER = "`sudo bash docker/setup-host.sh` installs and starts it, or run `bash .ci/run`"


@contextlib.contextmanager
def no_processes(nodeid: str) -> Iterator[None]:
    """Inside, starting a process fails the test `nodeid`, saying to mark it."""
    real = subprocess.Popen._execute_child  # type: ignore[attr-defined]

    def refuse(self: subprocess.Popen, args: object, *rest: object, **kw: object) -> None:
        pytest.fail(
            f"{nodeid} starts a process ({args!r}): mark it @pytest.mark.processes",
            pytrace=False,
        )

    subprocess.Popen._execute_child = refuse  # type: ignore[attr-defined]
    try:
        yield
    finally:
        subprocess.Popen._execute_child = real  # type: ignore[attr-defined]


def _answers(argv: list[str]) -> bool:
    try:
        return subprocess.run(argv, capture_output=True, timeout=60).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


@functools.cache
def docker_missing() -> str | None:
    """Why the docker tier cannot run here, None if it can: what docker/setup-host.sh
    provides (docker, a daemon, compose, debootstrap for the base image) and is missing."""
    from fluidswarm.orchestrator.deploy.image import LOCAL_BASE

    if shutil.which("docker") is None:
        return f"needs docker (not on PATH): {HOW_TO_GET_DOCKER}"
    if not _answers(["docker", "info"]):
        return f"needs a running docker daemon (`docker info` fails): {HOW_TO_GET_DOCKER}"
    if not (_answers(["docker", "compose", "version"]) or shutil.which("docker-compose")):
        return f"needs docker compose or docker-compose: {HOW_TO_GET_DOCKER}"
    if not (shutil.which("debootstrap") or _answers(["docker", "image", "inspect", LOCAL_BASE])):
        return f"needs debootstrap to build the base image {LOCAL_BASE}: {HOW_TO_GET_DOCKER}"
    return None


@functools.cache
def browser_missing() -> str | None:
    """Why the browser tests cannot run here, None if they can: selenium (the test
    extra), Debian's chromium and its chromedriver."""
    try:
        import selenium  # noqa: F401
    except ImportError:
        return f"needs selenium: {HOW_TO_GET_BROWSER}"
    for program in ("chromium", "chromedriver"):
        if shutil.which(program) is None:
            return f"needs {program} (not on PATH): {HOW_TO_GET_BROWSER}"
    return None


def skip_or_fail_browser(reason: str) -> None:
    """A browser test that cannot run: skipped, or failed where a browser is required."""
    if os.environ.get(REQUIRE_BROWSER_ENV, "") not in ("", "0"):
        pytest.fail(f"{REQUIRE_BROWSER_ENV}=1 and the browser test {reason}", pytrace=False)
    pytest.skip(reason)


def docker_required() -> bool:
    return os.environ.get(REQUIRE_DOCKER_ENV, "") not in ("", "0")


def skip_or_fail(reason: str) -> None:
    """A docker test that cannot run: skipped, or failed where docker is required."""
    if docker_required():
        pytest.fail(f"{REQUIRE_DOCKER_ENV}=1 and the docker tier {reason}", pytrace=False)
    pytest.skip(reason)


class Report(Protocol):
    """The parts of a pytest.TestReport the tally reads."""

    nodeid: str
    when: str
    keywords: object
    skipped: bool
    failed: bool


class DockerTally:
    """What became of each docker test of a session."""

    def __init__(self) -> None:
        self.outcomes: dict[str, str] = {}  # nodeid: passed, failed, error or skipped
        self.called: set[str] = set()  # the nodeids whose test function ran

    def add(self, report: Report) -> None:
        if "docker" not in report.keywords:  # type: ignore[operator]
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
        """Where docker is required: some docker test did not run, or none did."""
        ran = len(self.called)
        return docker_required() and (ran < len(self.outcomes) or ran == 0)

    def line(self) -> str:
        counts = ", ".join(f"{self.count(o)} {o}" for o in ("passed", "failed", "error"))
        skipped = self.count("skipped")
        return f"docker tier: {len(self.called)} docker tests ran ({counts}), {skipped} skipped"
