"""docs/results.md, "Moving obstacles": movers in the field against the paper's static one.

    python benchmarks/mover_results.py [--out runs/mover_results] [--img docs/img]

Runs, in process, each with `field.movers` true and false:
  (a) scenarios/fig3_mover_stops.toml: a 2 m box crosses the formed circle and stops
      beside it;
  (b) the same box stopping on the band, (c) inside the circle;
  (d) scenarios/fig3_crossing.toml, and with its mover at 1 and 2 m/s (the free-flight
      speed c1/c2 is 1 m/s).
Prints in band, components, trapped, contacts and min_clearance at the end of each, writes
them to OUT/results.json and draws docs/img/fig3_mover_stops.png: the box on its way
(with the field of that moment), both ends, and the end of the stop on the band. Then
(e) the direction error of the versions: at times half-way between two samples (the
mover s/2 from where both fields have it), E/|E| of the version in force against the
field solved with the mover exactly there, at the free points off the band from s/2 to
2 h from the mover (nearer, a point may lie inside the version's mover), and the static
field's against the same. About 7 min on 2 cores (the
first time also the fields: ~30 s per scenario).
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Polygon as PolygonPatch

import fluidswarm as fs
from fluidswarm.common import band
from fluidswarm.common.geometry import band_polygon
from fluidswarm.common.movers import MoverPath
from fluidswarm.fieldsvc.fieldset import FieldSet
from fluidswarm.orchestrator.lab.figures import field_arrows

ROOT = Path(__file__).resolve().parent.parent
STOPS = "fig3_mover_stops"
CASES: dict[str, tuple[str, dict[str, Any]]] = {
    "stops beside": (STOPS, {}),
    "stops on the band": (STOPS, {"domain.movers[0].waypoints": [[37.5, 20.0], [34.5, 20.0]]}),
    "stops inside": (STOPS, {"domain.movers[0].waypoints": [[37.5, 20.0], [30.0, 20.0]]}),
    "crossing 0.5 m/s": ("fig3_crossing", {}),
    "crossing 1 m/s": ("fig3_crossing", {"domain.movers[0].speed": 1.0}),
    "crossing 2 m/s": ("fig3_crossing", {"domain.movers[0].speed": 2.0}),
}
KEYS = ("in_band_fraction", "final_components", "trapped", "contacts", "min_clearance")


def run_cases() -> tuple[dict[str, Any], dict[bool, Any]]:
    out: dict[str, Any] = {}
    kept = {}
    for name, (scenario, change) in CASES.items():
        for movers in (True, False):
            r = fs.run(scenario, set=change | {"field.movers": movers}, figures=False)
            row = {k: r.metrics[k] for k in KEYS}
            out[f"{name}, field.movers {str(movers).lower()}"] = row
            print(f"{name}, field.movers {movers}: {row}", flush=True)
            if name == "stops beside" or (name == "stops on the band" and movers):
                kept[(name, movers)] = r
    return out, kept


def figure(kept: dict[tuple[str, bool], Any], path: Path) -> None:
    """(a) the box on its way, with the field of that moment; (b), (c) the ends; (d) the
    end of the box that stops on the band."""
    r = kept[("stops beside", True)]
    on_band = kept[("stops on the band", True)]
    scn = r.scenario
    fields = FieldSet.from_scenario(scn)
    t_way = 30.0
    k = int(np.searchsorted(r.t, t_way))
    panels = [
        (r, k, fields.at_tick(int(r.tick[k])), f"(a) on its way, t = {r.t[k]:.0f} s, its field"),
        (r, -1, fields.at_tick(int(r.tick[-1])), "(b) the end, the mover in the field"),
        (kept[("stops beside", False)], -1, None, "(c) the end, the static field"),
        (on_band, -1, None, "(d) a box that stops on the band, the end"),
    ]
    fig, axes = plt.subplots(1, 4, figsize=(19, 5.4))
    ring = band_polygon(scn)
    curve = band.scenario_curve(scn)
    for ax, (run, frame, field, title) in zip(axes, panels, strict=True):
        for hole in [ring.exterior, *ring.interiors]:
            ax.plot(*np.asarray(hole.coords).T, color="#f2a65a", lw=0.8)
        ax.add_patch(PolygonPatch(np.asarray(ring.exterior.coords), color="#fde3c8", zorder=0))
        for hole in ring.interiors:
            ax.add_patch(PolygonPatch(np.asarray(hole.coords), color="white", zorder=0))
        for obstacle in scn.domain.obstacles:
            ax.add_patch(PolygonPatch(np.asarray(obstacle), color="0.5"))
        where = MoverPath(run.scenario.domain.movers[0]).vertices(float(run.t[frame]))
        ax.add_patch(PolygonPatch(where, color="#9b7fd1", ec="k"))
        if field is not None:
            p, d = field_arrows(scn, field)
            ax.quiver(
                *p.T, *d.T, angles="xy", scale_units="xy", scale=1.0, color="0.6", width=0.002
            )
        x = run.x[frame]
        dist, _ = band.nearest_on_curve(curve, x[None])
        off = dist[0] > band.in_band_distance(scn)
        ax.scatter(*x[~off].T, s=9, color="k", label="in band")
        ax.scatter(*x[off].T, s=14, color="#d62728", label="off band")
        ax.set_xlim(14, 40)
        ax.set_ylim(8, 32)
        ax.set_aspect("equal")
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("x (m)")
    axes[0].set_ylabel("y (m)")
    axes[0].legend(loc="lower left", fontsize=8)
    fig.suptitle("fig3_mover_stops: a 2 m box crosses the formed circle and stops beside it")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def direction_error(name: str = "fig3_crossing", samples: int = 6) -> dict[str, Any]:
    """(e): angles (degrees) between the version's direction and the exact one."""
    from shapely import Polygon, contains_xy, distance, points

    from fluidswarm.common.fieldversions import FieldVersions
    from fluidswarm.fieldsvc.electrostatic import Field

    scn = fs.load_scenario(name)
    versions = FieldVersions.from_scenario(scn)
    fields = FieldSet.from_scenario(scn)
    static = (
        fields.at(0)
        if versions is None
        else Field.from_scenario(
            scn.model_copy(update={"field": scn.field.model_copy(update={"movers": False})})
        )
    )
    path = MoverPath(scn.domain.movers[0])
    moving = list(versions.times[1:-1])  # samples while the mover moves
    picked = moving[:: max(1, len(moving) // samples)][:samples]
    grid = np.stack(np.meshgrid(np.arange(0.25, 40, 0.25), np.arange(0.25, 40, 0.25)), -1)
    grid = grid.reshape(-1, 2)
    ring = band_polygon(scn)
    out: dict[str, list[float]] = {"version": [], "static": []}
    for t in picked:
        mid = float(t + versions.step / 2)  # s/2 from both samples' positions
        # The mover exactly where it is at `mid`: a one-version set of that offset.
        there = replace(versions, offsets=np.array([[path.offset(mid)]]))
        exact_scn = there.scenario(scn, 0)
        exact = Field.solve(exact_scn)
        box = Polygon(path.vertices(mid))
        d = distance(points(grid), box)
        half = versions.step * scn.domain.movers[0].speed / 2  # s/2: where the edge may be
        near = grid[(d > half + 0.05) & (d < 2.0 * scn.sph.h)]
        near = near[~contains_xy(ring, near[:, 0], near[:, 1])]
        want = exact.direction(near)
        ok = np.hypot(*want.T) > 0.5
        for key, field in (("version", fields.at(versions.at_time(mid))), ("static", static)):
            got = field.direction(near)
            cos = np.clip((got[ok] * want[ok]).sum(1) / np.hypot(*got[ok].T).clip(1e-12), -1, 1)
            out[key] += np.degrees(np.arccos(cos)).tolist()
    summary = {
        key: {
            "median": float(np.median(v)),
            "p75": float(np.percentile(v, 75)),
            "p90": float(np.percentile(v, 90)),
            "p95": float(np.percentile(v, 95)),
            "within_10_deg": float(np.mean(np.asarray(v) <= 10.0)),
            "max": float(np.max(v)),
            "points": len(v),
        }
        for key, v in out.items()
    }
    summary["spacing_m"] = float(versions.step * scn.domain.movers[0].speed)
    print(f"direction error, {name}: {summary}", flush=True)
    return summary


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "runs" / "mover_results")
    parser.add_argument("--img", type=Path, default=ROOT / "docs" / "img")
    parser.add_argument(
        "--error-only", action="store_true", help="only (e), the direction error (no runs)"
    )
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    if args.error_only:
        direction_error()
        return 0
    results, kept = run_cases()
    results["direction_error"] = direction_error()
    (args.out / "results.json").write_text(json.dumps(results, indent=1))
    figure(kept, args.img / "fig3_mover_stops.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
