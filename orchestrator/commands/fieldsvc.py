"""`fluidswarm fieldsvc`: a scenario's field served as the zenoh queryable
fluidswarm/<run>/field (fieldsvc/service.py): its options, the scenario's fields loaded."""

from __future__ import annotations

import argparse

from fluidswarm.common import wire, zenohconf
from fluidswarm.common.scenario import load_scenario, parse_override
from fluidswarm.fieldsvc.fieldset import FieldSet
from fluidswarm.fieldsvc.service import DEFAULT_SPIN_US, FieldService, serve


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", help="scenario TOML file")
    where = parser.add_mutually_exclusive_group()
    where.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help="join the zenoh router at ENDPOINT as a client (repeatable); the default is "
        f"--connect {zenohconf.DEFAULT_ENDPOINT}, where `fluidswarm router` listens by default "
        "(`fluidswarm run --engine processes` starts its own service on its own router)",
    )
    where.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help="be a zenoh router listening on ENDPOINT (repeatable), so clients can reach "
        "the service with no other router, e.g. tcp/127.0.0.1:7447",
    )
    parser.add_argument(
        "--run",
        metavar="NAME",
        help="run name in the key fluidswarm/NAME/field (default: the scenario's name)",
    )
    parser.add_argument(
        "--spin-us",
        type=float,
        default=DEFAULT_SPIN_US,
        metavar="US",
        help="after a query, poll this long for the next before sleeping; 0 never polls "
        f"(default {DEFAULT_SPIN_US})",
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a scenario key, e.g. --set field.mesh_size=0.25 (repeatable)",
    )


def main(args: argparse.Namespace) -> int:
    scn = load_scenario(args.scenario, dict(parse_override(s) for s in args.set))
    key = wire.field_key(args.run or scn.name)
    fields = FieldSet.from_scenario(scn, lambda line: print(f"fieldsvc: {line}", flush=True))
    service = FieldService(fields, key)
    if args.listen:
        conf, where = zenohconf.router_config(args.listen), f"listening on {args.listen}"
    else:
        connect = args.connect or [zenohconf.DEFAULT_ENDPOINT]
        conf, where = zenohconf.client_config(connect), f"client of {connect}"
    return serve(service, conf, where, args.spin_us * 1e-6)
