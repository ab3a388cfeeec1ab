"""The points CSV of `fluidswarm field --sample` (orchestrator/commands/field.py): the
points read (a header naming x and y), the samples written back exactly."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

OUT_COLUMNS = ("x", "y", "V", "Ex", "Ey", "region")


class PointsFileError(ValueError):
    """A --sample CSV that cannot be read; the message names the file and line."""


def read_points(path: Path) -> np.ndarray:
    """Points (n, 2) from a CSV whose header names columns x and y (other columns ignored)."""
    try:
        with open(path, newline="") as f:
            rows = list(csv.reader(f))
    except OSError as err:
        raise PointsFileError(f"{path}: cannot read: {err.strerror}") from None
    except (csv.Error, UnicodeDecodeError) as err:
        raise PointsFileError(f"{path}: not a CSV file: {err}") from None
    if not rows:
        raise PointsFileError(f"{path}:1: empty file; expected a header line naming x and y")
    header = [c.strip().lower() for c in rows[0]]
    if "x" not in header or "y" not in header:
        raise PointsFileError(f"{path}:1: the header must name columns x and y, got {rows[0]}")
    ix, iy = header.index("x"), header.index("y")
    points = []
    for lineno, row in enumerate(rows[1:], start=2):
        if not any(c.strip() for c in row):
            continue
        if len(row) != len(header):
            raise PointsFileError(
                f"{path}:{lineno}: expected {len(header)} columns, got {len(row)}"
            )
        try:
            x, y = float(row[ix]), float(row[iy])
        except ValueError:
            raise PointsFileError(
                f"{path}:{lineno}: x and y must be numbers, got {row[ix]!r}, {row[iy]!r}"
            ) from None
        if not (math.isfinite(x) and math.isfinite(y)):
            raise PointsFileError(f"{path}:{lineno}: x and y must be finite, got {x}, {y}")
        points.append((x, y))
    return np.array(points, dtype=float).reshape(-1, 2)


def write_points(
    path: Path, xy: np.ndarray, v: np.ndarray, e: np.ndarray, region: np.ndarray
) -> None:
    """CSV with a header line; floats with 17 significant digits (they read back exactly)."""
    table = np.column_stack([xy, v, e, region])
    fmt = ["%.17g"] * 5 + ["%d"]
    np.savetxt(path, table, fmt=fmt, delimiter=",", header=",".join(OUT_COLUMNS), comments="")
