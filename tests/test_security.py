"""Authentication and access control on `fluidswarm router --users FILE --acl RUN`, and
the per-slot authentication of controls (a robot's hello secret) in both time modes.

One router subprocess (loopback, credentials from docker/make-credentials.sh) serves the
module's ACL tests; the lock-step run with a rogue robot container gets a router of its
own (the ACL names the run). Each refusal is paired with a positive control on the same
sessions, so a test cannot pass because nothing was routed at all.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import ExitStack
from pathlib import Path

import numpy as np
import pytest
import zenoh
from loopback import free_endpoint
from procscan import live_children

from fluidswarm.common import messages, security, wire, zenohconf
from fluidswarm.common.scenario import load_scenario, parse_override
from fluidswarm.orchestrator import cli
from fluidswarm.orchestrator.lab.record import load_trajectory

ROOT = Path(__file__).resolve().parents[1]
RUN = "sec"
SECRET = bytes(range(1, messages.SECRET_BYTES + 1))
SETTLE_S = 1.5  # how long a refused message gets to show up anyway
DEADLINE_S = 20.0  # upper bound for an allowed message to arrive (not a timing assertion)
SCENARIO = ROOT / "scenarios" / "fig3_circle_obstacle.toml"
SCN_RUN = "fig3_circle_obstacle"  # the run name of SCENARIO (its name)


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
def users(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The users file of docker/make-credentials.sh (its env files lie next to it)."""
    creds = tmp_path_factory.mktemp("creds")
    subprocess.run([str(ROOT / "docker" / "make-credentials.sh"), str(creds)], check=True)
    return creds / "users.txt"


@contextlib.contextmanager
def acl_router(users: Path, run: str, connect: str | None = None) -> Iterator[Router]:
    """`fluidswarm router --users --acl run` on a free loopback port, killed on leaving;
    with `connect`, linked to that router as user `router` (docker/make-credentials.sh)."""
    passwords = dict(line.split(":", 1) for line in users.read_text().splitlines())
    endpoint = free_endpoint()
    cmd = [sys.executable, "-m", "fluidswarm.orchestrator.cli", "router", "--listen", endpoint]
    cmd += ["--users", str(users), "--acl", run]
    env = {k: v for k, v in os.environ.items() if not k.startswith("FLUIDSWARM_")}
    if connect is not None:
        cmd += ["--connect", connect]
        env |= {zenohconf.USER_ENV: "router", zenohconf.PASSWORD_ENV: passwords["router"]}
    proc = subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
    )
    try:
        assert proc.stdout is not None
        banner = "".join(proc.stdout.readline() for _ in range(2 if connect is None else 3))
        assert "listening" in banner and f"access control for run {run}" in banner, banner
        yield Router(endpoint, passwords)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()


@pytest.fixture(scope="module")
def router(users: Path) -> Iterator[Router]:
    with acl_router(users, RUN) as r:
        yield r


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


@pytest.mark.processes
def test_a_client_without_credentials_is_refused(router: Router) -> None:
    with zenoh.open(router.config("robot")) as ok:  # positive control: the router is up
        assert list(ok.info.routers_zid())
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        zenoh.open(router.config(None, timeout_ms=1500))


@pytest.mark.processes
@pytest.mark.parametrize("user", ["robot", "orchestrator", "nobody"])
def test_a_wrong_password_or_unknown_user_is_refused(router: Router, user: str) -> None:
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        zenoh.open(router.config(user, password="wrong", timeout_ms=1500))


@pytest.mark.processes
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


@pytest.mark.processes
def test_credentials_come_from_a_file_as_swarm_secrets_give_them(
    router: Router, monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """$FLUIDSWARM_CREDENTIALS_FILE (deploy --swarm): the role's env file, read at open."""
    monkeypatch.delenv(zenohconf.USER_ENV, raising=False)
    monkeypatch.delenv(zenohconf.PASSWORD_ENV, raising=False)
    secret = tmp_path / "fieldsvc.env"
    secret.write_text(
        f"FLUIDSWARM_USER=fieldsvc\nFLUIDSWARM_PASSWORD={router.passwords['fieldsvc']}\n"
    )
    monkeypatch.setenv(zenohconf.CREDENTIALS_FILE_ENV, str(secret))
    with zenoh.open(zenohconf.client_config([router.endpoint], timeout_ms=5000)) as s:
        assert list(s.info.routers_zid())
    secret.write_text("FLUIDSWARM_USER=fieldsvc\n")
    with pytest.raises(ValueError, match=re.escape(f"{secret}: no FLUIDSWARM_PASSWORD line")):
        zenohconf.client_config([router.endpoint])
    monkeypatch.setenv(zenohconf.CREDENTIALS_FILE_ENV, str(tmp_path / "absent.env"))
    with pytest.raises(ValueError, match=r"absent\.env: No such file"):
        zenohconf.client_config([router.endpoint])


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


FORGED_SWITCH = messages.encode_switch(os.urandom(messages.SECRET_BYTES), 3, 10, 1)
"""A well-formed switch of robot 3 (with a MAC no robot can make): the router refuses
it, so a compromise stays the orchestrator's (tests/test_switching.py: refused even
where no ACL keeps it out)."""


@pytest.mark.processes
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
            other.declare_subscriber(k, fifo(256)) for k in (*watched, wire.beacon_key(RUN, 0, 0))
        ]
        at_orch: list[tuple[str, bytes]] = []
        at_other: list[tuple[str, bytes]] = []

        def tick() -> None:
            for key in (
                wire.state_key(RUN, 3),
                wire.assign_key(RUN, "x"),
                wire.control_key(RUN, 3),
                wire.control_key(RUN, 7),  # another robot's control: allowed (shared role)
                wire.beacon_key(RUN, 0, 0),
            ):
                robot.put(key, b"from robot")
            robot.put(wire.state_key(RUN, 3), FORGED_SWITCH)  # a compromise it would fake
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
                and (wire.beacon_key(RUN, 0, 0), b"from robot") in at_other
                and all((k, b"from orchestrator") in at_other for k in watched)
            )

        assert until(allowed_arrived, tick), (at_orch, at_other)
        end = time.monotonic() + SETTLE_S
        while time.monotonic() < end:
            tick()
            time.sleep(0.05)
        leaked = [(k, p) for k, p in at_other if k in watched and p != b"from orchestrator"]
        assert leaked == []
        # the orchestrator receives controls only (nothing on its control pattern is forged
        # as a state), and a robot's own put is never echoed back through the router
        assert {k for k, _ in at_orch} == {wire.control_key(RUN, 3), wire.control_key(RUN, 7)}


@pytest.mark.processes
def test_linked_acl_routers_carry_what_each_side_allows_and_nothing_else(users: Path) -> None:
    """Router B links to router A as user `router`: a robot behind B reaches the
    orchestrator behind A (beacons, controls), the orchestrator's states cross the link
    the other way, and a state a robot behind A forges does not reach a robot behind B
    (A filters its own clients by role while the link may carry everything).

    Router B trusts the link by interface; on loopback its own clients share that
    interface, so what B's clients may not send is checked where they cannot share it
    (tests/test_deploy.py, the two-router stack: the link on a network of its own)."""
    with acl_router(users, RUN) as a, acl_router(users, RUN, connect=a.endpoint) as b:
        with ExitStack() as stack:
            orch = a.open(stack, "orchestrator")
            robot_a = a.open(stack, "robot")
            robot_b = b.open(stack, "robot")
            fifo = zenoh.handlers.FifoChannel
            controls = orch.declare_subscriber(wire.control_pattern(RUN), fifo(256))
            beacons_a = robot_a.declare_subscriber(wire.beacon_key(RUN, 0, 0), fifo(256))
            states_b = robot_b.declare_subscriber(wire.state_key(RUN, 2), fifo(256))
            got_orch: list[tuple[str, bytes]] = []
            got_a: list[tuple[str, bytes]] = []
            got_b: list[tuple[str, bytes]] = []

            def tick() -> None:
                robot_b.put(wire.control_key(RUN, 2), b"from b")
                robot_b.put(wire.beacon_key(RUN, 0, 0), b"from b")
                robot_a.put(wire.state_key(RUN, 2), b"forged by a")
                orch.put(wire.state_key(RUN, 2), b"from orchestrator")
                drain(controls, got_orch)
                drain(beacons_a, got_a)
                drain(states_b, got_b)

            def crossed() -> bool:
                return (
                    (wire.control_key(RUN, 2), b"from b") in got_orch
                    and (wire.beacon_key(RUN, 0, 0), b"from b") in got_a
                    and (wire.state_key(RUN, 2), b"from orchestrator") in got_b
                )

            assert until(crossed, tick), (got_orch, got_a, got_b)
            end = time.monotonic() + SETTLE_S
            while time.monotonic() < end:
                tick()
                time.sleep(0.05)
            assert (wire.state_key(RUN, 2), b"forged by a") not in got_b


def field_replies(session: zenoh.Session) -> list[bytes]:
    return [
        r.ok.payload.to_bytes()
        for r in session.get(wire.field_key(RUN), payload=b"q", timeout=1.0)
        if r.ok is not None
    ]


@pytest.mark.processes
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


@pytest.mark.processes
def test_a_viewer_gets_frames_and_the_scene_and_nothing_else(router: Router) -> None:
    """The live view's keys (docs/view.md): the viewer's rate reaches the orchestrator, the
    orchestrator's frames and scene reach the viewer; a robot sees no frame and cannot
    forge one; a viewer cannot forge a frame, nor hear a state or a control."""
    frame, rate = wire.view_key(RUN, "frame"), wire.view_key(RUN, "rate")
    with ExitStack() as stack:
        orch = router.open(stack, "orchestrator")
        viewer = router.open(stack, "viewer")
        robot = router.open(stack, "robot")
        forger = router.open(stack, "viewer")  # another viewer (a session hears its own puts)
        fifo = zenoh.handlers.FifoChannel
        at_viewer = [
            viewer.declare_subscriber(k, fifo(256))
            for k in (frame, wire.state_key(RUN, 1), wire.control_key(RUN, 1))
        ]
        at_orch = [orch.declare_subscriber(rate, fifo(256))]
        at_robot = [robot.declare_subscriber(frame, fifo(256))]
        orch.declare_queryable(
            wire.view_key(RUN, "scene"),
            lambda q: q.reply(wire.view_key(RUN, "scene"), b"scene"),
            complete=True,
        )
        seen = {"viewer": [], "orch": [], "robot": []}  # type: dict[str, list[tuple[str, bytes]]]

        def tick() -> None:
            orch.put(frame, b"from orchestrator")
            orch.put(wire.state_key(RUN, 1), b"from orchestrator")
            robot.put(wire.control_key(RUN, 1), b"from robot")
            robot.put(frame, b"from robot")
            forger.put(frame, b"from viewer")
            viewer.put(rate, b"from viewer")
            for name, subs in (("viewer", at_viewer), ("orch", at_orch), ("robot", at_robot)):
                for sub in subs:
                    drain(sub, seen[name])

        assert until(
            lambda: (
                (frame, b"from orchestrator") in seen["viewer"]
                and (rate, b"from viewer") in seen["orch"]
            ),
            tick,
        ), seen
        end = time.monotonic() + SETTLE_S
        while time.monotonic() < end:
            tick()
            time.sleep(0.05)
        assert set(seen["viewer"]) == {(frame, b"from orchestrator")}
        assert {p for _, p in seen["robot"]} <= {b"from robot"}  # its own, never another's
        replies = [
            bytes(r.ok.payload)
            for r in viewer.get(wire.view_key(RUN, "scene"), timeout=5)
            if r.ok is not None
        ]
        assert replies == [b"scene"]


@pytest.mark.processes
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


@pytest.mark.processes
def test_no_robot_can_read_a_hello_a_control_or_a_join_token(router: Router) -> None:
    # Hellos and controls carry the slot secrets; a join token names a zid before its
    # assignment does. A second robot container trying every way in gets none of them.
    with ExitStack() as stack:
        orch = router.open(stack, "orchestrator")
        robot = router.open(stack, "robot")
        spy = router.open(stack, "robot")
        fifo = zenoh.handlers.FifoChannel
        secret_keys = (wire.hello_pattern(RUN), wire.control_pattern(RUN))
        orch_subs = [orch.declare_subscriber(k, fifo(256)) for k in secret_keys]
        spy_keys = (f"fluidswarm/{RUN}/**", *secret_keys, wire.control_key(RUN, 3))
        spy_subs = [spy.declare_subscriber(k, fifo(256)) for k in spy_keys]
        spy_tokens = spy.liveliness().declare_subscriber(
            wire.join_pattern(RUN), fifo(256), history=True
        )
        token = robot.liveliness().declare_token(wire.join_key(RUN, "r1"))
        hello = messages.encode_hello(messages.Hello(SECRET))
        sent = {wire.hello_key(RUN, "r1"), wire.control_key(RUN, 3)}
        at_orch: list[tuple[str, bytes]] = []
        at_spy: list[tuple[str, bytes]] = []

        def tick() -> None:
            robot.put(wire.hello_key(RUN, "r1"), hello)
            robot.put(wire.control_key(RUN, 3), b"control")
            for sub in orch_subs:
                drain(sub, at_orch)
            for sub in spy_subs:
                drain(sub, at_spy)

        assert until(lambda: {k for k, _ in at_orch} == sent, tick), at_orch
        end = time.monotonic() + SETTLE_S
        while time.monotonic() < end:
            tick()
            time.sleep(0.05)
        assert at_spy == []
        assert spy_tokens.handler.try_recv() is None
        seen = spy.liveliness().get(wire.join_pattern(RUN), timeout=1.0)
        assert [r for r in seen if r.ok is not None] == []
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
    assert sorted(robot_puts) == [
        f"fluidswarm/{RUN}/beacon/**",
        f"fluidswarm/{RUN}/control/*",
        f"fluidswarm/{RUN}/hello/*",
    ]
    # What carries a slot secret (hellos, controls) or names a zid before its assignment
    # (join tokens) is never subscribed to nor delivered to a robot.
    secret_keys = {f"fluidswarm/{RUN}/{k}" for k in ("hello/*", "control/*", "join/*")}
    for rid in robot["rules"]:
        rule = rules[rid]
        if "egress" in rule["flows"] and set(rule["messages"]) & {"put", "liveliness_token"}:
            assert not secret_keys & set(rule["key_exprs"]), rid
        if "declare_subscriber" in rule["messages"] and "ingress" in rule["flows"]:
            assert not secret_keys & set(rule["key_exprs"]), rid
    robot_all = {m for rid in robot["rules"] for m in rules[rid]["messages"]}
    assert not robot_all & {"declare_liveliness_subscriber", "liveliness_query"}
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
    assert set(creds) == set(security.ROLES) and len(set(creds.values())) == len(security.ROLES)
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


# ------------------------------------------------------------------ per-slot controls

SMALL = ["swarm.count=6", "swarm.start.rows=3", "swarm.start.cols=2", "time.duration=1"]
VICTIM = 4
ROGUE_TICKS = range(5, 45)  # of 100: every rogue control has arrived long before the end
ROGUE_U = np.array([40.0, -40.0])  # m/s^2: far off anything the control law gives
ROGUE_LOOP = 10**9  # real time: would supersede every real control if it were held
STOP_S = 30.0


class Rogue(threading.Thread):
    """A compromised robot container (robot credentials, any code) that wants to steer
    robot VICTIM. It learns the victim's zid from its assignment and sends a hello for it
    with its own secret (a rebind), then, on each of the victim's states in ROGUE_TICKS,
    sends the victim's control with a guessed secret and with its own, plus once one
    without a secret. A second session of its listens on every hello and control key
    (`leaked`; its own puts would be delivered to its own session without the router)."""

    def __init__(self, config: zenoh.Config, realtime: bool = False) -> None:
        super().__init__(daemon=True)
        self.config = config
        self.realtime = realtime
        self.ready = threading.Event()
        self.done = threading.Event()
        self.sent = 0  # well-formed controls with a wrong secret
        self.malformed = 0
        self.rebinds: list[str] = []  # victim zids a hello was forged for
        self.leaked: list[str] = []
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            self._run()
        except BaseException as err:  # reported by the test, never lost in the thread
            self.error = err
        finally:
            self.ready.set()

    def _control(self, tick: int, secret: bytes) -> bytes:
        if self.realtime:
            counts = dict.fromkeys(messages.REALTIME_COUNTS, 0)
            c = messages.RealtimeControl(
                ROGUE_LOOP + tick, tick, VICTIM, ROGUE_U, (1.0,), counts, secret
            )
            return messages.encode_realtime_control(c)
        c = messages.Control(tick, VICTIM, ROGUE_U, (1000.0,), 0, pid=1, secret=secret)
        return messages.encode_control(c)

    def _run(self) -> None:
        fifo = zenoh.handlers.FifoChannel
        with zenoh.open(self.config) as s, zenoh.open(self.config) as ear:
            run = SCN_RUN
            assigns = s.declare_subscriber(f"fluidswarm/{run}/assign/*", fifo(256))
            states = s.declare_subscriber(wire.state_key(run, VICTIM), fifo(1 << 14))
            spies = [
                ear.declare_subscriber(k, fifo(1 << 14))
                for k in (wire.hello_pattern(run), wire.control_pattern(run))
            ]
            control = s.declare_publisher(wire.control_key(run, VICTIM))
            own, guessed = os.urandom(messages.SECRET_BYTES), os.urandom(messages.SECRET_BYTES)
            self.ready.set()
            while not self.done.is_set():
                while (a := assigns.handler.try_recv()) is not None:
                    if messages.decode_assignment(a.payload.to_bytes()).slot == VICTIM:
                        zid = str(a.key_expr).rsplit("/", 1)[1]
                        s.put(wire.hello_key(run, zid), messages.encode_hello(messages.Hello(own)))
                        self.rebinds.append(zid)
                for spy in spies:
                    self.leaked += [str(x.key_expr) for x in iter(spy.handler.try_recv, None)]
                sample = states.handler.try_recv()
                if sample is None:
                    self.done.wait(0.002)
                    continue
                state = messages.decode_state(sample.payload.to_bytes())
                if isinstance(state, messages.Stop) or state.tick not in ROGUE_TICKS:
                    continue
                for secret in (guessed, own):
                    control.put(self._control(state.tick, secret))
                    self.sent += 1
                if not self.malformed:
                    # A control cut short inside its secret: malformed, never refused.
                    control.put(self._control(state.tick, own)[:-12])
                    self.malformed += 1


def run_argv(out: Path, *extra: str) -> list[str]:
    argv = ["run", str(SCENARIO), "--out", str(out), "--record-every", "1", "--quiet"]
    return argv + list(extra) + [a for s in SMALL for a in ("--set", s)]


@contextlib.contextmanager
def rogue_running(rogue: Rogue, wait: bool = True) -> Iterator[Rogue]:
    """The rogue thread, subscribed before the run starts if `wait` (its router is up);
    stopped and checked on leaving."""
    rogue.start()
    try:
        assert not wait or rogue.ready.wait(DEADLINE_S), "the rogue never connected"
        assert rogue.error is None, rogue.error
        yield rogue
    finally:
        rogue.done.set()
        rogue.join(timeout=STOP_S)
    assert not rogue.is_alive() and rogue.error is None, rogue.error


def assert_refused(out: Path, rogue: Rogue) -> dict:
    """The run completed and refused exactly the rogue's controls, all on VICTIM."""
    assert json.loads((out / "status.json").read_text())["state"] == "complete"
    messages = json.loads((out / "ledger.json").read_text())["messages"]
    # Lock-step states are never dropped; a real-time one may be (DROP), so fewer there.
    assert rogue.sent == 2 * len(ROGUE_TICKS) or (rogue.realtime and rogue.sent > 0)
    expected = [0] * 6
    expected[VICTIM] = rogue.sent
    assert messages["robots_controls_refused"] == expected
    assert messages["controls_refused"] == rogue.sent
    assert messages["controls_malformed"] == rogue.malformed == 1
    assert "control of" in messages["last_error"] and "bytes" in messages["last_error"]
    return messages


@pytest.mark.processes
def test_a_rogue_robot_cannot_control_another_robots_slot_in_lockstep(
    users: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """With the ACL router and robot credentials, a rogue robot container sends robot
    VICTIM's controls during a lock-step run: every one is refused and counted, the rebind
    of the victim's secret is refused, and the trajectory is the in-process one (nothing of
    the rogue reached the physics). Robots and field service are external processes with
    their role's credentials (as containers are) and start before the orchestrator."""
    scn = load_scenario(SCENARIO, dict(parse_override(s) for s in SMALL))
    scenario_file = tmp_path / "scenario.toml"
    scenario_file.write_text(scn.to_toml())
    out, ref, logs = tmp_path / "rogue", tmp_path / "inproc", tmp_path / "logs"
    logs.mkdir()
    procs: list[subprocess.Popen] = []
    with acl_router(users, SCN_RUN) as router, ExitStack() as stack:

        def start(name: str, role: str, argv: list[str]) -> None:
            env = os.environ | {
                zenohconf.USER_ENV: role,
                zenohconf.PASSWORD_ENV: router.passwords[role],
            }
            log = stack.enter_context(open(logs / f"{name}.log", "wb"))
            cmd = [
                sys.executable,
                "-m",
                "fluidswarm.orchestrator.cli",
                *argv,
                "--connect",
                router.endpoint,
            ]
            procs.append(
                subprocess.Popen(
                    [*cmd, "--run", SCN_RUN],
                    env=env,
                    stdin=subprocess.DEVNULL,
                    stdout=log,
                    stderr=subprocess.STDOUT,
                    start_new_session=True,
                )
            )

        try:
            rogue = stack.enter_context(rogue_running(Rogue(router.config("robot"))))
            start("fieldsvc", "fieldsvc", ["fieldsvc", str(scenario_file), "--spin-us", "0"])
            for i in range(scn.swarm.count):
                start(f"agent-{i}", "robot", ["agent"])
            monkeypatch.setenv(zenohconf.USER_ENV, "orchestrator")
            monkeypatch.setenv(zenohconf.PASSWORD_ENV, router.passwords["orchestrator"])
            external = ["--engine", "processes", "--connect", router.endpoint]
            external += ["--external-robots", "--external-fieldsvc"]
            assert cli.main(run_argv(out, *external)) == 0
            agents = procs[1:]
            for p in agents:  # robots stop by themselves at the end of the run
                p.wait(timeout=STOP_S)
            assert [p.returncode for p in agents] == [0] * scn.swarm.count
        finally:
            for p in procs:
                if p.poll() is None:
                    os.killpg(p.pid, signal.SIGKILL)
                p.wait()
    messages = assert_refused(out, rogue)
    assert len(rogue.rebinds) == 1  # it did learn the victim's zid before the run started
    assert rogue.leaked == []  # the ACL kept every hello and control from the rogue
    assert messages["hellos_refused"] == 1 and messages["hellos_ok"] >= scn.swarm.count + 1
    assert messages["deadline_misses"] == 0 and messages["controls_unexpected"] == 0
    assert cli.main(run_argv(ref)) == 0  # the same scenario in process: no rogue there
    a, b = load_trajectory(out), load_trajectory(ref)
    assert a["x"].shape == (101, 6, 2)
    assert np.abs(a["x"][-1] - a["x"][0]).max() > 0.1  # the swarm did move
    for key in ("x", "v", "telemetry"):
        assert np.array_equal(a[key], b[key]), key


@pytest.mark.processes
def test_a_rogue_control_is_never_held_in_realtime(tmp_path: Path) -> None:
    """The same rogue in a real-time run (the run's own router: real time has no external
    robots yet, so no ACL; the slot check is the orchestrator's, independent of it): its
    controls, with loop numbers that would supersede every real one, are refused and
    counted, and the victim's held control is always its own."""
    endpoint = free_endpoint()
    out = tmp_path / "rt"
    before = set(live_children())  # the module's router, if it is running
    rogue = Rogue(zenohconf.client_config([endpoint]), realtime=True)
    # It connects once the run's router is up (and then, as a rule, before the robots
    # are assigned: a rebind is attempted, but that is not guaranteed here).
    with rogue_running(rogue, wait=False):
        argv = ["--engine", "processes", "--realtime", "--time-scale", "0.5"]
        assert cli.main(run_argv(out, *argv, "--listen", endpoint)) == 0
    messages = assert_refused(out, rogue)
    assert len(rogue.rebinds) <= 1 and messages["controls_refused"] > 0
    ledger = json.loads((out / "ledger.json").read_text())
    loops = ledger["robots"]["loops"]
    assert 0 < loops[VICTIM] < ROGUE_LOOP  # its newest held control came from itself
    assert ledger["robots"]["controls"][VICTIM] > 0
    assert ledger["messages"]["controls_superseded"] == 0
    assert set(live_children()) <= before
