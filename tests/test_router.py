"""`fluidswarm router`: a standalone router carries pub/sub between its clients, two routers
linked router-to-router carry it across, and SIGTERM stops it cleanly."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager

import pytest
import zenoh
from loopback import free_endpoint

from fluidswarm.common import zenohconf

pytestmark = pytest.mark.processes


@contextmanager
def router(*args: str) -> Iterator[subprocess.Popen]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "fluidswarm.orchestrator.cli", "router", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()


def delivered(pub_at: str, sub_at: str, key: str = "fluidswarm/test/hello") -> list[bytes]:
    """Publish a few samples through the router at pub_at; what a subscriber at sub_at got."""
    with (
        zenoh.open(zenohconf.client_config([sub_at])) as sub_s,
        zenoh.open(zenohconf.client_config([pub_at])) as pub_s,
    ):
        sub = sub_s.declare_subscriber(key, zenoh.handlers.FifoChannel(64))
        got: list[bytes] = []
        deadline = time.monotonic() + 20.0
        i = 0
        while time.monotonic() < deadline and len(got) < 3:
            pub_s.put(key, f"sample {i}".encode())
            i += 1
            time.sleep(0.1)
            while (s := sub.handler.try_recv()) is not None:
                got.append(s.payload.to_bytes())
        return got


def test_a_router_carries_its_clients_messages_and_stops_on_sigterm() -> None:
    at = free_endpoint()
    with router("--listen", at) as proc:
        got = delivered(at, at)
        assert len(got) >= 3 and got[0].startswith(b"sample ")
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=20)
        assert proc.returncode == 0
        assert "listening on" in out and "router: stopped" in out


def test_two_linked_routers_carry_messages_across() -> None:
    a, b = free_endpoint(), free_endpoint()
    with router("--listen", a), router("--listen", b, "--connect", a):
        got = delivered(b, a)  # published on router b, subscribed on router a
        assert len(got) >= 3
