"""One robot as a process: `fluidswarm agent --connect ENDPOINT [--run NAME]`.

The process joins a run anonymously (a liveliness token named by its zenoh id), gets its
slot, its start position, its time mode and what it needs to know (common/robotconfig.py)
in its assignment, and then holds only local state (agent/lockstep.py or
agent/realtime.py). Before joining it draws a random slot secret and announces it on its
hello key, which only the orchestrator can read; every control it sends carries the
secret, and the orchestrator refuses a control whose secret is not its slot's
(docs/security.md). An assignment of a format version it does not know is refused: it
says so on its hello key and exits (exit status 3).

It imports numpy, zenoh, msgpack and its own code only (tests/test_layering.py): no
scenario model, no geometry, no plotting, so it starts fast and stays small.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import zenoh

from fluidswarm.agent import controllers
from fluidswarm.agent import transport as tr
from fluidswarm.agent.controller import Controller, resolve_params
from fluidswarm.agent.lockstep import serve_lockstep
from fluidswarm.agent.realtime import serve_realtime
from fluidswarm.common import messages, wire, zenohconf
from fluidswarm.common.errors import ControllerError
from fluidswarm.common.robotconfig import ControllerConfig
from fluidswarm.common.zenohconf import PUT, Sender

DEFAULT_RUN = "default"
HELLO_EVERY_S = (1.0, 8.0)
"""A robot repeats its hello until it is assigned, first after 1 s, then at twice the
interval up to 8 s: a hello is a plain put, and an orchestrator that subscribes later (a
deployment's robots may start first) gets it. Not faster: every hello costs the router
and the orchestrator, and with 1,000 robots waiting a hello a second each took the CPU
that the robots still joining needed (docs/benchmarks.md)."""
ASSIGN_POLL_S = (0.02, 0.25)
"""How often a robot waiting for its assignment looks for it: from 20 ms, 1.5 times
longer each time, up to 250 ms (1,000 robots polling every 20 ms were 50,000 wake-ups a
second on the cores the others needed to join)."""
EXIT_REFUSED = 3
EXIT_CONTROLLER = 4
"""The robot's controller failed (it raised, or returned what cannot be used): the
orchestrator got a Failure message and this process's log has the traceback."""


class Refused(Exception):
    """An assignment this robot cannot take: the reason goes back on its hello key."""


def controller_of(config: ControllerConfig) -> type[Controller]:
    """The assignment's controller class, loaded here and checked against what the
    orchestrator runs: the same source (sha256 of its file), the same declarations, and
    parameters it accepts. Refused (naming both hashes, or the difference) otherwise."""
    spec = controllers.Spec(config.use, config.file, config.cls)
    try:
        cls = controllers.load(spec)
        mine = controllers.source_hash(cls)
    except controllers.ControllerLoadError as err:
        raise Refused(str(err)) from None
    if mine != config.sha256:
        raise Refused(
            f"controller {spec}: this robot's source has sha256 {mine}, the orchestrator's "
            f"{config.sha256}: install the same version (or copy the same file) on both"
        )
    declared = (tuple(cls.beacon), tuple(cls.telemetry), cls.uses_field)
    told = (config.beacon, config.telemetry, config.uses_field)
    if cls.adopts_layout:  # it beacons in the run's layout, which the assignment names
        declared = (*told[:2], cls.uses_field)
    if declared != told:
        raise Refused(f"controller {spec}: declares {declared}, the assignment says {told}")
    try:
        resolve_params(cls, config.params)
    except ValueError as err:
        raise Refused(str(err)) from None
    return cls


def new_secret() -> bytes:
    """A fresh slot secret from the OS's cryptographic source: a credential, not a
    simulation draw (common/streams.py), so it must not be reproducible from the seed; it
    never reaches the controller, so no trajectory depends on it. (os.urandom is what
    `secrets.token_bytes` calls; the `secrets` module itself would load hashlib and
    random, ~0.6 MB, into every robot process.)"""
    while (secret := os.urandom(messages.SECRET_BYTES)) == messages.NO_SECRET:
        pass
    return secret


def wait_assignment(
    session: zenoh.Session, run: str, secret: bytes
) -> tuple[tuple[messages.Assignment, type[Controller]] | None, zenoh.LivelinessToken]:
    """Say hello with `secret`, declare the join token (after the assign subscriber and
    the first hello: the orchestrator gives a slot only to a zid whose secret it has),
    wait for a valid assignment, repeating the hello every HELLO_EVERY_S: it and its
    controller class. None if the assignment is of a format this program does not know,
    or its controller cannot be loaded here or differs from the orchestrator's (refused
    on the hello key). The token lives as long as the returned object."""
    zid = str(session.info.zid())
    assign = session.declare_subscriber(wire.assign_key(run, zid), zenoh.handlers.FifoChannel(16))
    hello = Sender(session, wire.hello_key(run, zid), PUT)
    payload = messages.encode_hello(messages.Hello(secret))
    hello.put(payload)
    token = session.liveliness().declare_token(wire.join_key(run, zid))
    said, every, poll = time.monotonic(), HELLO_EVERY_S[0], ASSIGN_POLL_S[0]
    while True:
        # Polled, not a blocking recv: the hello is repeated meanwhile.
        sample = assign.handler.try_recv()
        if sample is None:
            if time.monotonic() - said >= every:
                hello.put(payload)
                said, every = time.monotonic(), min(2.0 * every, HELLO_EVERY_S[1])
            time.sleep(poll)
            poll = min(1.5 * poll, ASSIGN_POLL_S[1])
            continue
        try:
            a = messages.decode_assignment(sample.payload.to_bytes())
            cls = controller_of(a.config.controller)
            for other in (a.config.honest, *a.config.alternates):  # checked alike
                if other is not None:
                    controller_of(other)
        except (messages.UnknownFormat, Refused) as err:
            print(f"agent {zid}: refusing the assignment: {err}", file=sys.stderr, flush=True)
            hello.put(messages.encode_hello(messages.Refusal(str(err))))
            return None, token
        except wire.MalformedMessage as err:
            print(f"agent {zid}: dropped assignment: {err}", file=sys.stderr, flush=True)
            continue
        hello.undeclare()
        return (a, cls), token


def serve(session: zenoh.Session, run: str) -> int:
    """Join, then run control steps in the assigned mode until the orchestrator says stop."""
    secret = new_secret()
    assigned, _token = wait_assignment(session, run, secret)
    if assigned is None:
        time.sleep(0.5)  # let the refusal reach the orchestrator before the token goes
        return EXIT_REFUSED
    a, cls = assigned
    cpu = os.times()
    print(
        f"agent {a.slot}: joined after {cpu.user + cpu.system:.3f} s of cpu",
        file=sys.stderr,
        flush=True,
    )
    dt = a.config.period * a.config.dt  # the control period, s
    if a.mode == "realtime":
        period = dt / a.time_scale
        transport = tr.Transport(session, run, a.slot, a.config, tr.realtime(period))
        try:
            reason, robot, field, loops = serve_realtime(transport, a, secret, period, cls)
        except ControllerError as err:
            return _failed(err)
        counts = robot.counts(transport.counts.malformed)
        what = f"realtime, {loops} controls, loop period {period * 1e3:.1f} ms; " + ", ".join(
            f"{k.replace('_', ' ')} {counts[k]}" for k in messages.REALTIME_COUNTS
        )
    else:
        transport = tr.Transport(session, run, a.slot, a.config, tr.LOCKSTEP)
        try:
            reason, robot, field = serve_lockstep(transport, a, secret, cls)
        except ControllerError as err:
            return _failed(err)
        what = (
            f"payloads ok {transport.counts.ok}, malformed {transport.counts.malformed}, "
            f"late beacons {robot.late}, field failures {robot.field_failures}, switches "
            f"refused {robot.programs.refused}"
        )
    if reason == messages.KILLED:
        os._exit(137)  # a kill fault on a robot the orchestrator cannot signal: die now
    cpu = os.times()
    problem = f" (last field problem: {transport.problem})" if transport.problem else ""
    print(
        f"agent {a.slot}: stopped ({reason}); {what}; field tiles {field.tiles}, point "
        f"queries {field.points}{problem}; cpu {cpu.user + cpu.system:.2f} s",
        file=sys.stderr,
        flush=True,
    )
    return 0


def _failed(err: ControllerError) -> int:
    """The controller failed: its traceback into this process's log, the exit status."""
    print(f"agent {err.slot}: {err}", file=sys.stderr, flush=True)
    if err.detail:
        print(err.detail, file=sys.stderr, end="", flush=True)
    time.sleep(0.2)  # let the Failure message reach the orchestrator before the token goes
    return EXIT_CONTROLLER


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help=f"the run's zenoh router (repeatable; default {zenohconf.DEFAULT_ENDPOINT})",
    )
    parser.add_argument(
        "--run",
        metavar="NAME",
        default=DEFAULT_RUN,
        help=f"run name in the keys fluidswarm/NAME/... (default {DEFAULT_RUN})",
    )


def parser() -> argparse.ArgumentParser:
    """The robot program's command line (as `fluidswarm agent` and the zygote parse it)."""
    p = argparse.ArgumentParser(prog="fluidswarm agent", description=__doc__)
    configure(p)
    return p


def main(args: argparse.Namespace) -> int:
    connect = args.connect or [zenohconf.DEFAULT_ENDPOINT]
    zenohconf.robot_runtime(os.environ)
    with zenoh.open(zenohconf.client_config(connect)) as session:
        return serve(session, args.run)


if __name__ == "__main__":
    sys.exit(main(parser().parse_args()))
