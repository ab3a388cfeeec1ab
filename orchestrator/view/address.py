"""Where a view is served, and who can reach it (light: `fluidswarm run --help` reads it
without loading the server)."""

DEFAULT_PORT = 8470
LOOPBACK = "127.0.0.1"


def announce(url: str, host: str) -> str:
    """What to print about where the view is, and who can reach it."""
    if host in (LOOPBACK, "localhost", "::1"):
        return f"view on {url} (loopback only; --host ADDRESS serves other machines)"
    return f"view on {url} (bound to {host}: reachable from other machines, without a password)"
