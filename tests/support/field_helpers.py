"""Shared pieces of the field tests: scenarios, field-line tracing (the session's cached
fields are the fixtures `field_cache` and `shipped_field` of conftest.py)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import shapely

from fluidswarm.common import geometry
from fluidswarm.common.scenario import Scenario, scenario_from_dict
from fluidswarm.fieldsvc import REGION_BAND, REGION_FREE, Field

ROOT = Path(__file__).resolve().parents[2]
SCENARIOS = ROOT / "scenarios"

ShippedField = Callable[[str], Field]
"""The `shipped_field` fixture (conftest.py): a shipped scenario's field by name."""


def annulus_scenario(
    b: float = 10.0, a_c: float = 2.0, w: float = 0.5, **field: object
) -> Scenario:
    """Outer wall r = b (a 512-gon), circle pattern r = a_c with band half-width w.

    Between the band's outer edge r = a = a_c + w (V = 0) and the wall r = b (V = 1)
    the exact potential is V = ln(r/a) / ln(b/a), whatever the electrode inside the
    band does: the band (V = 0) separates the pattern's interior from the comparison
    region completely.
    """
    t = np.arange(512) * (2.0 * np.pi / 512)
    data = {
        "name": "annulus",
        "domain": {"outer": np.column_stack([b * np.cos(t), b * np.sin(t)]).tolist()},
        "pattern": {
            "kind": "circle",
            "center": [0, 0],
            "radius": a_c,
            "band": w,
            "resolution": 1024,
        },
        "swarm": {"count": 1, "start": {"kind": "points", "points": [[0.5 * (a_c + b), 0]]}},
        "field": field,
    }
    return scenario_from_dict(data)


def random_points(
    rng: np.random.Generator, bounds: tuple[float, float, float, float], n: int
) -> np.ndarray:
    xmin, ymin, xmax, ymax = bounds
    return np.column_stack([rng.uniform(xmin, xmax, n), rng.uniform(ymin, ymax, n)])


def free_seeds(field: Field, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    free = geometry.free_space(field.scenario)
    cand = random_points(rng, free.bounds, 20 * n)
    seeds = cand[field.region(cand) == REGION_FREE][:n]
    assert len(seeds) == n
    return seeds


def trace(field: Field, seeds: np.ndarray, step: float, max_length: float) -> dict[str, np.ndarray]:
    """Follow x' = direction(x) with explicit Euler steps of `step` from all seeds at once.

    Returns per seed: reached (entered the band within `max_length` of path), left_free
    (some step segment was not inside the closed free space: crossed into an obstacle or
    through a wall), length (path length travelled).
    """
    free = geometry.free_space(field.scenario)
    shapely.prepare(free)
    x = np.array(seeds, dtype=float)
    n = len(x)
    reached = np.zeros(n, bool)
    left_free = np.zeros(n, bool)
    length = np.zeros(n)
    active = np.arange(n)
    for _ in range(int(np.ceil(max_length / step))):
        if active.size == 0:
            break
        start = x[active]
        end = start + step * field.direction(start)
        segments = shapely.linestrings(np.stack([start, end], axis=1))
        left_free[active[~shapely.covered_by(segments, free)]] = True
        x[active] = end
        length[active] += step
        hit = field.region(end) == REGION_BAND
        reached[active[hit]] = True
        active = active[~hit]
    return {"reached": reached, "left_free": left_free, "length": length, "end": x}


def small_scenario(radius: float = 2.0, **field: object) -> Scenario:
    """A cheap field (a fraction of a second): 8 m square, coarse circle, coarse mesh."""
    data = {
        "name": "small",
        "domain": {"outer": [[0, 0], [8, 0], [8, 8], [0, 8]]},
        "pattern": {
            "kind": "circle",
            "center": [4, 4],
            "radius": radius,
            "band": 0.5,
            "resolution": 32,
        },
        "swarm": {"count": 1, "start": {"kind": "points", "points": [[0.5, 0.5]]}},
        "field": {"mesh_size": 1.0, "grid_spacing": 0.1, **field},
    }
    return scenario_from_dict(data)
