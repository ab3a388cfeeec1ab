"""The test tiers themselves (tests/support/tiers.py): an unmarked test cannot start a process,
a docker test that cannot run says why and how to fix it (skipped, or failed where
docker is required), and the docker tally is the line .ci/run checks."""

from __future__ import annotations

import re
import stat
import subprocess
from pathlib import Path
from types import SimpleNamespace

import pytest
import tiers
from procscan import live_children

ROOT = Path(__file__).resolve().parent.parent


def test_an_unmarked_test_cannot_start_a_process() -> None:
    with pytest.raises(pytest.fail.Exception, match=r"mark it @pytest\.mark\.processes"):
        subprocess.run(["true"], check=True)
    assert live_children() == []


def fake_commands(directory: Path, scripts: dict[str, str]) -> None:
    for name, body in scripts.items():
        path = directory / name
        path.write_text(f"#!/bin/sh\n{body}\n")
        path.chmod(path.stat().st_mode | stat.S_IXUSR)


ANSWERS_INFO = 'case "$1" in info) exit 0;; *) exit 1;; esac'
ANSWERS_COMPOSE = 'case "$1 $2" in "info "|"compose version") exit 0;; *) exit 1;; esac'


@pytest.mark.processes
@pytest.mark.parametrize(
    ("scripts", "missing"),
    [
        ({}, "needs docker (not on PATH)"),
        ({"docker": "exit 1"}, "needs a running docker daemon (`docker info` fails)"),
        ({"docker": ANSWERS_INFO}, "needs docker compose or docker-compose"),
        ({"docker": ANSWERS_COMPOSE}, "needs debootstrap to build the base image"),
        ({"docker": ANSWERS_COMPOSE, "debootstrap": "exit 0"}, None),
    ],
    ids=["no-docker", "no-daemon", "no-compose", "no-debootstrap", "ready"],
)
def test_what_the_docker_tier_misses_and_how_to_get_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, scripts: dict[str, str], missing: str | None
) -> None:
    fake_commands(tmp_path, scripts)
    monkeypatch.setenv("PATH", str(tmp_path))
    reason = tiers.docker_missing.__wrapped__()  # not the session's cached answer
    if missing is None:
        assert reason is None
    else:
        assert reason is not None and reason.startswith(missing), reason
        assert "`sudo bash docker/setup-host.sh`" in reason and "`bash .ci/run`" in reason


def test_a_docker_test_that_cannot_run_is_skipped_or_where_required_fails(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.delenv(tiers.REQUIRE_DOCKER_ENV, raising=False)
    with pytest.raises(pytest.skip.Exception, match=r"^needs a daemon$"):
        tiers.skip_or_fail("needs a daemon")
    monkeypatch.setenv(tiers.REQUIRE_DOCKER_ENV, "1")
    with pytest.raises(pytest.fail.Exception, match="FLUIDSWARM_REQUIRE_DOCKER=1 and the"):
        tiers.skip_or_fail("needs a daemon")


def report(nodeid: str, when: str, outcome: str, docker: bool = True) -> SimpleNamespace:
    return SimpleNamespace(
        nodeid=nodeid,
        when=when,
        keywords={"docker": 1} if docker else {},
        skipped=outcome == "skipped",
        failed=outcome == "failed",
    )


def test_the_docker_tally_counts_each_test_once(monkeypatch: pytest.MonkeyPatch) -> None:
    tally = tiers.DockerTally()
    for r in [
        *(report("a", when, "passed") for when in ("setup", "call", "teardown")),
        report("b", "setup", "skipped"),
        report("c", "setup", "passed"),
        report("c", "call", "failed"),
        report("c", "teardown", "failed"),
        report("d", "setup", "failed"),
        report("e", "call", "passed", docker=False),
    ]:
        tally.add(r)
    assert (
        tally.line() == "docker tier: 2 docker tests ran (1 passed, 1 failed, 1 error), 1 skipped"
    )
    monkeypatch.delenv(tiers.REQUIRE_DOCKER_ENV, raising=False)
    assert not tally.refused()
    monkeypatch.setenv(tiers.REQUIRE_DOCKER_ENV, "1")
    assert tally.refused()
    assert tiers.DockerTally().refused()  # none ran


def ci_pattern() -> str:
    """The bash regular expression .ci/run checks the tally line with, as Python's."""
    found = re.search(r"\[\[ \$tally =~ (.+?) \]\]", (ROOT / ".ci" / "run").read_text())
    assert found, ".ci/run does not check the docker tally"
    return found.group(1).replace("\\ ", " ")


def test_ci_accepts_the_tally_only_when_every_docker_test_ran(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv(tiers.REQUIRE_DOCKER_ENV, "1")
    ok, skipped, none = tiers.DockerTally(), tiers.DockerTally(), tiers.DockerTally()
    for name in ("a", "b"):
        ok.add(report(name, "call", "passed"))
        skipped.add(report(name, "call", "passed"))
    skipped.add(report("c", "setup", "skipped"))
    assert not ok.refused() and skipped.refused() and none.refused()
    assert re.fullmatch(ci_pattern(), ok.line())
    assert not re.fullmatch(ci_pattern(), skipped.line())
    assert not re.fullmatch(ci_pattern(), none.line())
