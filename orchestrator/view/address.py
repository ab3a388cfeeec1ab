"""Where a view is served, and who can reach it (light: `fluidswarm run --help` reads it
without loading the server)."""

import argparse

DEFAULT_PORT = 8470
LOOPBACK = "127.0.0.1"


def announce(url: str, host: str) -> str:
    """What to print about where the view is, and who can reach it."""
    if host in (LOOPBACK, "localhost", "::1"):
        return f"view on {url} (loopback only; --host ADDRESS serves other machines)"
    return f"view on {url} (bound to {host}: reachable from other machines, without a password)"


def add_view_options(parser: argparse.ArgumentParser, what: str) -> None:
    """--view [PORT] and --view-host of `fluidswarm run` and `deploy`; `what` says where
    the frames come from, in the help."""
    parser.add_argument(
        "--view", nargs="?", type=int, const=DEFAULT_PORT, metavar="PORT",
        help=f"show the run in a browser: serve the live view on PORT ({DEFAULT_PORT}; 0: "
        f"any free port) and print its address; {what} (docs/view.md)",
    )  # fmt: skip
    parser.add_argument(
        "--view-host", default=LOOPBACK, metavar="ADDRESS",
        help=f"--view: the address to serve on ({LOOPBACK}: this machine only)",
    )  # fmt: skip
