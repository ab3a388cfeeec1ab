"""`fluidswarm router`: a standalone zenoh router for deployments
(orchestrator/emulation/zenoh_router.py): its options and their checks."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from fluidswarm.common import security, zenohconf
from fluidswarm.orchestrator.emulation import zenoh_router


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help=f"accept sessions on ENDPOINT (repeatable; default {zenohconf.DEFAULT_ENDPOINT}); "
        "use tcp/0.0.0.0:7447 inside a container",
    )
    parser.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="also link to the router at ENDPOINT (repeatable): router-to-router, e.g. one "
        "router per host",
    )
    parser.add_argument(
        "--max-sessions",
        type=int,
        default=zenohconf.MAX_SESSIONS,
        metavar="N",
        help=f"client sessions accepted at once (default {zenohconf.MAX_SESSIONS})",
    )
    parser.add_argument(
        "--users",
        type=Path,
        metavar="FILE",
        help="require user/password authentication against FILE (lines user:password; "
        "docker/make-credentials.sh writes one)",
    )
    parser.add_argument(
        "--acl",
        metavar="RUN",
        help="enforce the per-role access control (orchestrator, fieldsvc, robot, viewer) on "
        "the keys of run RUN; needs --users",
    )


def main(args: argparse.Namespace) -> int:
    listen = args.listen or [zenohconf.DEFAULT_ENDPOINT]
    if args.acl is not None and args.users is None:
        print("router: --acl needs --users (the ACL matches user names)", file=sys.stderr)
        return 2
    if args.users is not None and not args.users.is_file():
        print(f"router: users file {args.users} not found", file=sys.stderr)
        return 2
    link_user = link_password = None
    if args.connect and args.users is not None:
        try:
            link_user, link_password = zenohconf.environ_credentials(os.environ)
        except ValueError as err:
            print(f"router: {err}", file=sys.stderr)
            return 2
        if not (link_user and link_password):
            print(
                f"router: --connect with --users needs {zenohconf.USER_ENV} and "
                f"{zenohconf.PASSWORD_ENV} (the other router's `{security.ROUTER_USER}` user)",
                file=sys.stderr,
            )
            return 2
    return zenoh_router.serve(
        listen,
        connect=args.connect,
        max_sessions=args.max_sessions,
        users=args.users,
        acl_run=args.acl,
        link_user=link_user,
        link_password=link_password,
    )
