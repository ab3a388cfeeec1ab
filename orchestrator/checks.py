"""What a valid scenario may still get wrong: the warnings of `fluidswarm validate`,
`run` and `deploy` (on stderr, `warning:` first, at the key's line; `--strict` makes
them errors).

A warning is about values that are allowed but that make the run say little or nothing:
a radio whose latency outlives every beacon, a band the swarm cannot fill (the paper's
law), keys the chosen engine ignores, a time step beyond the CFL limit taken knowingly.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

from fluidswarm.common.scenario import cfl_problem

if TYPE_CHECKING:
    from fluidswarm.common.scenario import Scenario

CAPACITY_RANGE = (0.5, 1.0)
"""Band capacity over swarm.count outside which the paper's law is warned about: above,
the robots cannot fill the curve (they gather in arcs); below, half of them or more
find no room in the band (docs/scenarios.md, "Band capacity"; the shipped scenarios
use 0.6-0.85)."""


class Caution(NamedTuple):
    """One warning: the key it is about (dotted, as in TOML) and what to know."""

    key: str
    text: str


def scenario_warnings(scn: Scenario, realtime: bool | None) -> list[Caution]:
    """The warnings of a resolved scenario; realtime: whether the run is on
    the wall clock (None: not known, as in `validate` without --realtime)."""
    found = [Caution("network.latency", text) for text in scn.network.warnings()]
    found += _ignored(scn, realtime)
    if scn.controller.is_sph and scn.pattern is not None:
        found += _capacity(scn)
    problem = cfl_problem(scn)
    if problem is not None:
        found.append(Caution(problem.split(" ", 1)[0], f"{problem} (--allow-unstable)"))
    return found


def _ignored(scn: Scenario, realtime: bool | None) -> list[Caution]:
    """Keys the engine does not read: wall-clock delays outside real time, tick delays
    in it."""
    net = scn.network
    if realtime:
        keys = [("latency", net.latency, "latency_ms"), ("jitter", net.jitter, "jitter_ms")]
        engine = "real time (--realtime)"
        then = "it delays beacons by network.{other} (ms) instead"
    else:
        keys = [("latency_ms", net.latency_ms, "latency"), ("jitter_ms", net.jitter_ms, "jitter")]
        engine = (
            "the in-process and lock-step engines"
            if realtime is None
            else "this engine (in process or lock-step)"
        )
        then = "only --realtime reads it; these engines delay by network.{other} (ticks)"
    return [
        Caution(
            f"network.{key}",
            f"network.{key} = {value:g} is ignored by {engine}: {then.format(other=other)}",
        )
        for key, value, other in keys
        if value
    ]


def _capacity(scn: Scenario) -> list[Caution]:
    from fluidswarm.common.geometry import band_capacity  # shapely: only when validated

    capacity = band_capacity(scn)
    ratio = capacity / scn.swarm.count
    low, high = CAPACITY_RANGE
    if low <= ratio <= high:
        return []
    said = (
        f"pattern.band: the band holds {capacity:.1f} robots at rest spacing "
        f"(2 band L / d0^2, d0 = {scn.rest_spacing:.3g} m) for swarm.count = "
        f"{scn.swarm.count}, {ratio:.2f} times the swarm"
    )
    if ratio > high:
        advice = (
            "the robots cannot fill the curve and gather in arcs; narrow pattern.band, "
            "add robots or raise sph.mass"
        )
    else:
        advice = "half the robots or more find no room in it; widen pattern.band or remove robots"
    return [Caution("pattern.band", f"{said}: {advice} (the shipped scenarios use 0.6-0.85)")]
