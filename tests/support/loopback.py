"""Endpoints for tests that open their own zenoh routers: loopback only."""

from __future__ import annotations

import socket


def free_port() -> int:
    """A TCP port of 127.0.0.1 free right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_endpoint() -> str:
    """tcp/127.0.0.1:<a port free right now>."""
    return f"tcp/127.0.0.1:{free_port()}"
