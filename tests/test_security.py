"""Authentication and access control on `fluidswarm router --users FILE --acl RUN`.

One router subprocess (loopback, credentials from docker/make-credentials.sh) serves the
module. Each refusal is paired with a positive control on the same sessions, so a test
cannot pass because nothing was routed at all.
"""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import ExitStack
from pathlib import Path

import pytest
import zenoh

from common import security, wire, zenohconf
from orchestrator.emulation import free_endpoint

ROOT = Path(__file__).resolve().parents[1]
RUN = "sec"
SETTLE_S = 1.5  # how long a refused message gets to show up anyway
DEADLINE_S = 20.0  # upper bound for an allowed message to arrive (not a timing assertion)


class Router:
    def __init__(self, endpoint: str, passwords: dict[str, str]) -> None:
        self.endpoint = endpoint
        self.passwords = passwords

    def config(self, user: str | None, password: str | None = None, timeout_ms: int = 5000):
        if user is not None and password is None:
            password = self.passwords[user]
        return zenohconf.client_config(
            [self.endpoint], timeout_ms=timeout_ms, user=user, password=password
        )

    def open(self, stack: ExitStack, user: str) -> zenoh.Session:
        return stack.enter_context(zenoh.open(self.config(user)))


@pytest.fixture(scope="module")
def router(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Router]:
    creds = tmp_path_factory.mktemp("creds")
    subprocess.run([str(ROOT / "docker" / "make-credentials.sh"), str(creds)], check=True)
    users = creds / "users.txt"
    passwords = dict(line.split(":", 1) for line in users.read_text().splitlines())
    endpoint = free_endpoint()
    cmd = [sys.executable, "-m", "orchestrator.cli", "router", "--listen", endpoint]
    cmd += ["--users", str(users), "--acl", RUN]
    proc = subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        assert proc.stdout is not None
        banner = proc.stdout.readline() + proc.stdout.readline()
        assert "listening" in banner and f"access control for run {RUN}" in banner, banner
        yield Router(endpoint, passwords)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()


@pytest.fixture(autouse=True)
def no_env_credentials(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(zenohconf.USER_ENV, raising=False)
    monkeypatch.delenv(zenohconf.PASSWORD_ENV, raising=False)


def drain(sub: zenoh.Subscriber, into: list[tuple[str, bytes]]) -> None:
    while (s := sub.handler.try_recv()) is not None:
        into.append((str(s.key_expr), s.payload.to_bytes()))


def until(cond: Callable[[], bool], tick: Callable[[], None]) -> bool:
    deadline = time.monotonic() + DEADLINE_S
    while time.monotonic() < deadline:
        tick()
        if cond():
            return True
        time.sleep(0.05)
    return False


# ------------------------------------------------------------------ authentication


def test_a_client_without_credentials_is_refused(router: Router) -> None:
    with zenoh.open(router.config("robot")) as ok:  # positive control: the router is up
        assert list(ok.info.routers_zid())
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        zenoh.open(router.config(None, timeout_ms=1500))


@pytest.mark.parametrize("user", ["robot", "orchestrator", "nobody"])
def test_a_wrong_password_or_unknown_user_is_refused(router: Router, user: str) -> None:
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        zenoh.open(router.config(user, password="wrong", timeout_ms=1500))


def test_credentials_come_from_the_environment(
    router: Router, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(zenohconf.USER_ENV, "fieldsvc")
    monkeypatch.setenv(zenohconf.PASSWORD_ENV, router.passwords["fieldsvc"])
    with zenoh.open(zenohconf.client_config([router.endpoint], timeout_ms=5000)) as s:
        assert list(s.info.routers_zid())
    monkeypatch.setenv(zenohconf.PASSWORD_ENV, "wrong")
    with pytest.raises(zenoh.ZError):
        zenoh.open(zenohconf.client_config([router.endpoint], timeout_ms=1500))


def test_credentials_are_refused_by_a_router_without_authentication() -> None:
    # A documented trap (docs/security.md): FLUIDSWARM_USER left set for a run whose router
    # has no users file makes every client fail to connect.
    at = free_endpoint()
    with zenoh.open(zenohconf.router_config([at])):
        with zenoh.open(zenohconf.client_config([at], timeout_ms=5000)) as plain:
            assert list(plain.info.routers_zid())
        with pytest.raises(zenoh.ZError, match="Unable to connect"):
            zenoh.open(zenohconf.client_config([at], timeout_ms=1500, user="u", password="p"))


# ------------------------------------------------------------------ access control


def test_a_robot_cannot_publish_states_or_assignments_but_beacons_and_controls_arrive(
    router: Router,
) -> None:
    with ExitStack() as stack:
        orch = router.open(stack, "orchestrator")
        robot = router.open(stack, "robot")
        other = router.open(stack, "robot")  # a second robot container, listening
        fifo = zenoh.handlers.FifoChannel
        # The orchestrator may subscribe to controls only; states and assignments are
        # watched by another robot, which may subscribe to them (as every robot does).
        orch_subs = [orch.declare_subscriber(wire.control_pattern(RUN), fifo(256))]
        watched = (wire.state_key(RUN, 3), wire.assign_key(RUN, "x"))
        other_subs = [
            other.declare_subscriber(k, fifo(256))
            for k in (*watched, wire.beacon_cell_pattern(RUN, 0, 0))
        ]
        at_orch: list[tuple[str, bytes]] = []
        at_other: list[tuple[str, bytes]] = []

        def tick() -> None:
            for key in (
                wire.state_key(RUN, 3),
                wire.assign_key(RUN, "x"),
                wire.control_key(RUN, 3),
                wire.control_key(RUN, 7),  # another robot's control: allowed (shared role)
                wire.beacon_key(RUN, 0, 0, 3),
            ):
                robot.put(key, b"from robot")
            orch.put(wire.state_key(RUN, 3), b"from orchestrator")
            orch.put(wire.assign_key(RUN, "x"), b"from orchestrator")
            for sub in orch_subs:
                drain(sub, at_orch)
            for sub in other_subs:
                drain(sub, at_other)

        def allowed_arrived() -> bool:
            return (
                (wire.control_key(RUN, 3), b"from robot") in at_orch
                and (wire.control_key(RUN, 7), b"from robot") in at_orch
                and (wire.beacon_key(RUN, 0, 0, 3), b"from robot") in at_other
                and all((k, b"from orchestrator") in at_other for k in watched)
            )

        assert until(allowed_arrived, tick), (at_orch, at_other)
        end = time.monotonic() + SETTLE_S
        while time.monotonic() < end:
            tick()
            time.sleep(0.05)
        leaked = [(k, p) for k, p in at_other if k in watched and p == b"from robot"]
        assert leaked == []
        # the orchestrator receives controls only (nothing on its control pattern is forged
        # as a state), and a robot's own put is never echoed back through the router
        assert {k for k, _ in at_orch} == {wire.control_key(RUN, 3), wire.control_key(RUN, 7)}


def field_replies(session: zenoh.Session) -> list[bytes]:
    return [
        r.ok.payload.to_bytes()
        for r in session.get(wire.field_key(RUN), payload=b"q", timeout=1.0)
        if r.ok is not None
    ]


def test_a_robot_cannot_answer_field_queries_but_the_field_service_can(router: Router) -> None:
    with ExitStack() as stack:
        orch = router.open(stack, "orchestrator")
        robot = router.open(stack, "robot")
        fieldsvc = router.open(stack, "fieldsvc")
        orch_sub = orch.declare_subscriber(wire.control_key(RUN, 1), zenoh.handlers.FifoChannel(64))
        fake = robot.declare_queryable(
            wire.field_key(RUN), lambda q: q.reply(wire.field_key(RUN), b"forged"), complete=True
        )
        # the robot's session is routed (its control arrives) before the query is asked
        seen: list[tuple[str, bytes]] = []
        assert until(
            lambda: bool(seen),
            lambda: (robot.put(wire.control_key(RUN, 1), b"c"), drain(orch_sub, seen)),
        )
        time.sleep(SETTLE_S)
        assert field_replies(orch) == []
        fake.undeclare()

        real = fieldsvc.declare_queryable(
            wire.field_key(RUN), lambda q: q.reply(wire.field_key(RUN), b"field"), complete=True
        )
        got: list[bytes] = []
        assert until(
            lambda: got == [b"field"], lambda: got.__setitem__(slice(None), field_replies(orch))
        )
        assert field_replies(robot) == [b"field"]  # robots may ask
        real.undeclare()


def test_a_robot_joins_with_a_liveliness_token_the_orchestrator_sees(router: Router) -> None:
    with ExitStack() as stack:
        orch = router.open(stack, "orchestrator")
        robot = router.open(stack, "robot")
        token = robot.liveliness().declare_token(wire.join_key(RUN, "r0"))

        def joined() -> list[str]:
            replies = orch.liveliness().get(wire.join_pattern(RUN), timeout=1.0)
            return [str(r.ok.key_expr) for r in replies if r.ok is not None]

        got: list[str] = []
        assert until(
            lambda: got == [wire.join_key(RUN, "r0")],
            lambda: got.__setitem__(slice(None), joined()),
        )
        token.undeclare()


# ------------------------------------------------------------------ pure parts


def test_acl_rules_name_only_the_run_keys_and_deny_by_default() -> None:
    acl = security.acl_rules(RUN)
    assert acl == security.acl_rules(RUN)
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    rules = {r["id"]: r for r in acl["rules"]}
    for rule in rules.values():
        assert rule["permission"] == "allow"
        assert all(k.startswith(f"fluidswarm/{RUN}/") for k in rule["key_exprs"])
    robot = next(p for p in acl["policies"] if p["subjects"] == ["robot"])
    robot_puts = [
        k
        for rid in robot["rules"]
        for k in rules[rid]["key_exprs"]
        if rules[rid]["messages"] == ["put"] and rules[rid]["flows"] == ["ingress"]
    ]
    assert sorted(robot_puts) == [f"fluidswarm/{RUN}/beacon/**", f"fluidswarm/{RUN}/control/*"]
    robot_msgs = {
        m
        for rid in robot["rules"]
        for m in rules[rid]["messages"]
        if "ingress" in rules[rid]["flows"]
    }
    assert "reply" not in robot_msgs and "declare_queryable" not in robot_msgs
    with pytest.raises(ValueError):
        security.acl_rules("bad/run")


def test_users_file_is_private_and_rejects_bad_names(tmp_path: Path) -> None:
    creds = security.make_credentials()
    assert set(creds) == set(security.ROLES) and len(set(creds.values())) == 3
    path = security.write_users_file(tmp_path / "users.txt", creds)
    assert path.stat().st_mode & 0o777 == 0o600
    assert path.read_text().splitlines() == [f"{u}:{p}" for u, p in creds.items()]
    with pytest.raises(ValueError):
        security.users_file_text({"a:b": "x"})
    with pytest.raises(ValueError):
        security.users_file_text({"robot": ""})


def test_a_user_without_a_password_is_an_error() -> None:
    with pytest.raises(ValueError, match="without a password"):
        zenohconf.client_config(user="robot")
    conf = zenohconf.client_config()
    assert '"user":null' in conf.get_json("transport/auth/usrpwd")
