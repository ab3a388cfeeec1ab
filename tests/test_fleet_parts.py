"""The parts the Fleet (orchestrator/emulation/fleet.py) composes, each on its own with a
stand-in zenoh session: admission (hellos bind secrets, slots take them), liveliness
(tokens away, back, and dead after the grace), compromise switches (signed with the
slot's secret, kept across a restart) and the robots' reports."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import zenoh
from standins import SQUARE_16

from fluidswarm.common import messages, wire
from fluidswarm.common.faults import OWN
from fluidswarm.common.scenario import scenario_from_dict
from fluidswarm.orchestrator.emulation import liveliness as liveliness_module
from fluidswarm.orchestrator.emulation.admission import Admission
from fluidswarm.orchestrator.emulation.liveliness import Liveliness
from fluidswarm.orchestrator.emulation.reports import RobotReports
from fluidswarm.orchestrator.emulation.switches import Switches

RUN = "parts"


class Queue:
    """A subscriber's handler: the samples given to it, in order."""

    def __init__(self) -> None:
        self.samples: list[object] = []

    def try_recv(self) -> object | None:
        return self.samples.pop(0) if self.samples else None


class Session:
    """A stand-in zenoh session: each subscriber a Queue the test fills."""

    def __init__(self) -> None:
        self.queues: dict[str, Queue] = {}

    def declare_subscriber(self, key: str, handler: object, **_: object) -> SimpleNamespace:
        self.queues[key] = Queue()
        return SimpleNamespace(handler=self.queues[key])

    def liveliness(self) -> Session:
        return self


def sample(key: str, payload: bytes = b"", kind: object = None) -> SimpleNamespace:
    return SimpleNamespace(
        key_expr=key,
        payload=SimpleNamespace(to_bytes=lambda: payload),
        kind=zenoh.SampleKind.PUT if kind is None else kind,
    )


def hello(zid: str, secret: bytes) -> SimpleNamespace:
    return sample(wire.hello_key(RUN, zid), messages.encode_hello(messages.Hello(secret)))


def test_the_first_hello_binds_a_zids_secret_and_a_slot_takes_its_zids() -> None:
    session = Session()
    admission = Admission(session, RUN, 2)  # type: ignore[arg-type]
    hellos = session.queues[wire.hello_pattern(RUN)]
    a, b = bytes([1]) * messages.SECRET_BYTES, bytes([2]) * messages.SECRET_BYTES
    hellos.samples += [hello("aa", a), hello("bb", b), hello("aa", b), sample("x/hello/bad", b"")]
    admission.notice()
    assert admission.secrets == {"aa": a, "bb": b}  # the second secret of aa: refused
    assert admission.refused == 1 and admission.counts.ok == 3
    assert admission.counts.malformed == 1
    assert admission.ready({"bb", "aa", "cc"}) == ["aa", "bb"]  # cc said no hello
    assert not admission.matches(0, a)  # no slot bound yet
    admission.assign(["bb", "aa"])
    assert admission.matches(0, b) and not admission.matches(0, a)
    assert admission.slot_of("aa") == 1 and admission.slot_of("cc") is None
    hellos.samples.append(hello("cc", a))
    admission.notice()
    admission.reassign(0, "cc")  # a restart: the old process's secret no longer counts
    assert admission.matches(0, a) and not admission.matches(0, b)


def test_a_token_away_is_dead_after_the_grace_unless_it_comes_back(monkeypatch) -> None:
    session = Session()
    tokens = Liveliness(session, RUN, 3)  # type: ignore[arg-type]
    queue = session.queues[wire.join_pattern(RUN)]
    slot_of = {"aa": 0, "bb": 1, "cc": 2}.get
    delete = zenoh.SampleKind.DELETE
    queue.samples += [sample(wire.join_key(RUN, z)) for z in ("aa", "bb", "cc")]
    queue.samples += [sample(wire.join_key(RUN, z), kind=delete) for z in ("aa", "bb")]
    tokens.notice(slot_of)
    assert tokens.joined == {"cc"} and sorted(tokens.gone) == [0, 1]
    alive = np.ones(3, bool)
    assert tokens.dead(alive, exited=lambda s: s == 1) == [1]  # its process exited
    queue.samples.append(sample(wire.join_key(RUN, "aa")))
    tokens.notice(slot_of)
    assert tokens.take_rejoined() == [0] and tokens.take_rejoined() == []
    assert tokens.rejoins.tolist() == [1, 0, 0] and tokens.gone == {}
    queue.samples.append(sample(wire.join_key(RUN, "cc"), kind=delete))
    tokens.notice(slot_of)
    assert tokens.dead(alive, exited=lambda s: False) == []  # within the grace
    monkeypatch.setattr(liveliness_module, "REJOIN_GRACE_S", 0.0)
    assert tokens.dead(alive, exited=lambda s: False) == [2] and tokens.gone == {}


def test_a_switch_is_signed_with_the_slots_secret_and_names_the_controller() -> None:
    compromise = {"kind": "compromise", "at": 0.5, "robots": [1], "use": "stubborn"}
    scn = scenario_from_dict({**SQUARE_16, "faults": [compromise]})
    switches = Switches(scn, 16)
    own = switches.names[0]
    assert switches.names == [own] * 16 and switches.messages == {}
    secret = bytes([7]) * messages.SECRET_BYTES
    switches.switch(np.array([1]), 0, 50, [None, secret] + [None] * 14)
    assert switches.names[:3] == [own, "stubborn", own] and list(switches.messages) == [1]
    assert switches.switched[1] == (50, 1)
    assert switches.messages[1] == messages.encode_switch(secret, 1, 50, 1)
    switches.switch(np.array([1]), OWN, 80, [None, secret] + [None] * 14)
    assert switches.names == [own] * 16 and switches.switched[1] == (80, 0)
    other = bytes([8]) * messages.SECRET_BYTES
    switches.sign(1, other)  # a restarted process: the switch in force, its new secret
    assert switches.messages[1] == messages.encode_switch(other, 1, 80, 0)


def test_the_reports_keep_what_each_robot_last_said() -> None:
    reports = RobotReports(3)
    control = SimpleNamespace(
        slot=2, malformed=1, switches_refused=2, pid=99, field_failures=3, late=4,
        late_from=((0, 4),),
    )  # fmt: skip
    reports.take([control])  # type: ignore[list-item]
    assert reports.pids.tolist() == [0, 0, 99] and reports.late.tolist() == [0, 0, 4]
    assert reports.malformed.tolist() == [0, 0, 1]
    assert reports.switches_refused.tolist() == [0, 0, 2]
    assert reports.field_failures.tolist() == [0, 0, 3]
    assert reports.late_from == [(), (), ((0, 4),)]
    assert reports.deadline_misses.tolist() == [0, 0, 0]
