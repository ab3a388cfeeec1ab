"""`fluidswarm field SCENARIO`: solve (or load) a scenario's field, plot it, sample it
(fieldsvc/electrostatic.py; the points CSV in fieldsvc/points.py)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from fluidswarm.common.scenario import load_scenario, parse_override
from fluidswarm.fieldsvc.cache import ENV_VAR
from fluidswarm.fieldsvc.electrostatic import DIRECTION_THRESHOLD, Field
from fluidswarm.fieldsvc.points import OUT_COLUMNS, PointsFileError, read_points, write_points
from fluidswarm.fieldsvc.regions import REGION_NAMES


def configure(parser: argparse.ArgumentParser) -> None:
    codes = ", ".join(f"{i} {name}" for i, name in enumerate(REGION_NAMES))
    parser.description = (
        "Mesh the scenario's free space, solve Laplace's equation (paper eq. 9: V = 0 on "
        "the pattern band, V = 1 on walls, obstacles and the interior electrode) and "
        "resample it on a grid. The result is cached on disk, keyed by the geometry, so "
        "only the first call for a geometry solves. Without --plot or --sample, prints "
        "the field's size and timings."
    )
    parser.epilog = (
        f"--sample writes the columns {','.join(OUT_COLUMNS)}: V the potential, (Ex, Ey) "
        f"the unit vector E/|E| (zero in the band and where |E| < {DIRECTION_THRESHOLD:g}/D, "
        "D the diagonal of the domain's bounding box; in an obstacle or outside, the unit "
        f"vector to the nearest free point), region the code ({codes})."
    )
    parser.add_argument("scenario", type=Path, help="scenario TOML file")
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a scenario key, e.g. --set field.mesh_size=0.25 "
        "(repeatable; the value is parsed as TOML)",
    )
    parser.add_argument(
        "--plot",
        type=Path,
        metavar="PNG",
        help="draw the paper's Fig. 2 for this scenario: V as colour, E/|E| as arrows",
    )
    parser.add_argument(
        "--sample",
        type=Path,
        metavar="CSV",
        help="points to sample: CSV with a header line naming the columns x and y",
    )
    parser.add_argument(
        "--out", type=Path, metavar="CSV", help="output CSV of --sample (required with it)"
    )
    parser.add_argument(
        "--no-cache", action="store_true", help="solve afresh; neither read nor write the cache"
    )
    parser.add_argument(
        "--cache-dir",
        type=Path,
        metavar="DIR",
        help=f"field cache directory (default: ${ENV_VAR}, else ~/.cache/fluidswarm/fields)",
    )


def main(args: argparse.Namespace) -> int:
    if (args.sample is None) != (args.out is None):
        return _fail("--sample and --out go together")
    scn = load_scenario(args.scenario, dict(parse_override(s) for s in args.set))
    try:
        xy = read_points(args.sample) if args.sample is not None else None
    except PointsFileError as err:
        return _fail(str(err))

    field = Field.from_scenario(scn, use_cache=not args.no_cache, cache_dir=args.cache_dir)
    print(_summary(field))
    if args.plot is not None:
        # Plotting pulls in matplotlib: only when a figure is asked for.
        from fluidswarm.fieldsvc.plot import plot_field

        plot_field(field, args.plot)
        print(f"wrote {args.plot}")
    if xy is not None:
        v, e, region = field.sample(xy)
        write_points(args.out, xy, v, e, region)
        print(f"wrote {len(xy)} samples to {args.out}")
    return 0


def _summary(field: Field) -> str:
    i = field.info
    size = f"{i.vertices} vertices, {i.triangles} triangles, {i.dofs} P{i.order} dofs"
    if i.source == "cache":
        return f"{field.scenario.name}: {size}; loaded from {i.cache_path}"
    where = f"; cached at {i.cache_path}" if i.cache_path else ""
    total = i.mesh_seconds + i.solve_seconds + i.grid_seconds
    return (
        f"{field.scenario.name}: {size}; solved in {total:.2f} s (mesh {i.mesh_seconds:.2f}, "
        f"solve {i.solve_seconds:.2f}, grid {i.grid_seconds:.2f}){where}"
    )


def _fail(message: str) -> int:
    print(f"fluidswarm field: {message}", file=sys.stderr)
    return 2
