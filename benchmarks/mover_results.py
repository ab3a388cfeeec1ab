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
(with the field of that moment) and both ends. About 6 min on 2 cores (the first time
also the fields: ~30 s per scenario).
"""

from __future__ import annotations

import argparse
import json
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
            if name == "stops beside":
                kept[movers] = r
    return out, kept


def figure(kept: dict[bool, Any], path: Path) -> None:
    """(a) the box on its way, with the field of that moment; (b), (c) the ends."""
    r = kept[True]
    scn = r.scenario
    fields = FieldSet.from_scenario(scn)
    mover = MoverPath(scn.domain.movers[0])
    t_way = 30.0
    k = int(np.searchsorted(r.t, t_way))
    panels = [
        (r, k, fields.at_tick(int(r.tick[k])), f"(a) on its way, t = {r.t[k]:.0f} s, its field"),
        (r, -1, fields.at_tick(int(r.tick[-1])), "(b) the end, the mover in the field"),
        (kept[False], -1, None, "(c) the end, the static field (field.movers = false)"),
    ]
    fig, axes = plt.subplots(1, 3, figsize=(15, 5.4))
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
        ax.add_patch(PolygonPatch(mover.vertices(float(run.t[frame])), color="#9b7fd1", ec="k"))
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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "runs" / "mover_results")
    parser.add_argument("--img", type=Path, default=ROOT / "docs" / "img")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    results, kept = run_cases()
    (args.out / "results.json").write_text(json.dumps(results, indent=1))
    figure(kept, args.img / "fig3_mover_stops.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
