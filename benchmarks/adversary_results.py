"""Robots that lie, measured: every number and the figure of docs/results.md, "Robots that
lie".

    python benchmarks/adversary_results.py [--out runs/adversary_results] [--img docs/img]

All runs are `fluidswarm.run(...)` in process (deterministic: keyed draws), each a
`fluidswarm run consensus_grid --set ...` away:
  (a) plain average consensus on the shipped 9 x 9 grid (radio 1.5 m) with one stubborn
      robot beaconing 5: where the honest robots end;
  (b) W-MSR (resilient_consensus) with F = 1 and F = 2 on the same 81 robots with a radio
      that reaches every other robot (K81, (2F+1)-robust by construction: see the
      docs), against F liars (stubborn 5 and noise in [-3, 3]);
  (c) W-MSR with F = 1 on two complete clusters joined by a chain of five robots (not
      3-robust), with and without a stubborn robot in the middle of the chain; plain
      consensus on the same layout for comparison.
  (d) scenarios/consensus_liars.toml (K81, W-MSR): 0 to 4 stubborn liars at 5, F = 0
      (plain consensus) and F = 2, what `fluidswarm sweep consensus_liars --set
      'controller.groups[0].count=0,1,2,3,4' --set controller.params.F=0,2` runs.
  (e) scenarios/flocking_obstacles.toml (64 robots) with 4 liars: spoofers of position,
      velocity or both, and stubborn robots; the flocking metrics.
It writes OUT/results.json, IMG/adversaries.png (the honest robots' values over time)
and IMG/robustness/vs_liars.png (d).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

import fluidswarm as fs

ROOT = Path(__file__).resolve().parent.parent
STUBBORN = {"use": "stubborn", "params": {"value": 5.0}}
NOISE = {"use": "noise", "params": {"low": -3.0, "high": 3.0}}
COMPLETE = {"control.comm_range": 12.0}  # the 9 x 9 grid's diameter is 11.3 m
CHAIN = [[2.9, 2.9], [4.0, 4.0], [5.1, 5.1], [6.2, 6.2], [7.3, 7.3]]
BRIDGED = {
    "swarm": {
        "count": 15,
        "start": {
            "kind": "points",
            "points": [[1, 1], [1, 2], [2, 1], [2, 2], [1.5, 1.5],
                       [8, 8], [8, 9], [9, 8], [9, 9], [8.5, 8.5], *CHAIN],
        },
    },
    "control.comm_range": 1.6,
}  # fmt: skip
"""Two complete clusters of 5 robots, joined by a chain of 5 robots 1.56 m apart (each
chain robot hears its two chain neighbours, or a cluster's nearest corner)."""

CASES: dict[str, dict[str, Any]] = {
    "consensus, no liar": {"controller.use": "consensus", "time.duration": 200.0},
    "consensus, 1 stubborn": {
        "controller.use": "consensus",
        "controller.groups": [STUBBORN | {"slots": [40]}],
        "time.duration": 200.0,
    },
    "W-MSR F=1, K81, 1 stubborn": {
        "controller.use": "resilient_consensus",
        "controller.params": {"epsilon": 0.01, "F": 1},
        "controller.groups": [STUBBORN | {"count": 1}],
        **COMPLETE,
    },
    "W-MSR F=2, K81, stubborn + noise": {
        "controller.use": "resilient_consensus",
        "controller.params": {"epsilon": 0.01, "F": 2},
        "controller.groups": [STUBBORN | {"count": 1}, NOISE | {"count": 1}],
        **COMPLETE,
    },
    "consensus, K81, stubborn + noise": {
        "controller.use": "consensus",
        "controller.params": {"epsilon": 0.01},
        "controller.groups": [STUBBORN | {"count": 1}, NOISE | {"count": 1}],
        **COMPLETE,
    },
    "consensus, bridge": {
        "controller.use": "consensus",
        "controller.params": {"epsilon": 0.15},
        "time.duration": 150.0,
        **BRIDGED,
    },
    "W-MSR F=1, bridge": {
        "controller.use": "resilient_consensus",
        "controller.params": {"epsilon": 0.15, "F": 1},
        "time.duration": 150.0,
        **BRIDGED,
    },
    "W-MSR F=1, bridge, stubborn on it": {
        "controller.use": "resilient_consensus",
        "controller.params": {"epsilon": 0.15, "F": 1},
        "controller.groups": [STUBBORN | {"slots": [12]}],
        "time.duration": 150.0,
        **BRIDGED,
    },
}
KEYS = (
    "honest_spread_initial",
    "honest_spread_final",
    "honest_in_initial_range",
    "honest_final_average",
    "initial_average",
)


def run_case(change: dict[str, Any]) -> tuple[dict[str, Any], np.ndarray, np.ndarray, list]:
    """(metrics, times, honest values (T, H), the liars' slots) of one case."""
    from fluidswarm.common.groups import adversaries

    result = fs.run("consensus_grid", set=change, figures=False)
    own = ~adversaries(result.scenario)
    liars = [s for g in result.metrics["groups"] for s in g["slots"]]
    return result.metrics, result.t, result.telemetry["value"][:, own], liars


def figure(series: dict[str, tuple[np.ndarray, np.ndarray]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(series)
    cols = 4
    rows = -(-len(names) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 3 * rows), squeeze=False)
    for ax, name in zip(axes.flat, names, strict=False):
        t, values = series[name]
        ax.plot(t, values, lw=0.6, color="tab:blue", alpha=0.6)
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("t (s)")
        ax.set_ylabel("honest values")
    for ax in axes.flat[len(names) :]:
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


FLOCK_LIARS = {
    "none": {},
    "spoof, position +3 m": {"use": "spoof", "params": {"dx": 3.0}},
    "spoof, velocity +1 m/s": {"use": "spoof", "params": {"dvx": 1.0}},
    "spoof, position +3 m, velocity -1 m/s": {"use": "spoof", "params": {"dx": 3.0, "dvx": -1.0}},
    "stubborn (holds still)": {"use": "stubborn"},
}
FLOCK_KEYS = (
    "fragments_final",
    "fragments_max",
    "min_pair_distance",
    "deviation_energy_final",
    "velocity_mismatch_final",
    "goal_distance_final",
    "contacts",
)


def flocking_cases() -> dict[str, dict[str, Any]]:
    """(e): the flocking metrics with 4 liars of each kind."""
    out = {}
    for name, liar in FLOCK_LIARS.items():
        change = {"controller.groups": [liar | {"count": 4}]} if liar else {}
        m = fs.run("flocking_obstacles", set=change, figures=False).metrics
        honest = m.get("honest", m)  # over the honest robots (every robot without liars)
        out[name] = {k: m.get(k) for k in FLOCK_KEYS} | {"liars": m["groups"]}
        out[name]["honest"] = {k: honest.get(k) for k in FLOCK_KEYS if k != "contacts"}
        print(f"flocking, {name}: " + ", ".join(f"{k} {_fmt(m.get(k))}" for k in FLOCK_KEYS))
        print(
            f"flocking, {name}, honest robots only: "
            + ", ".join(f"{k} {_fmt(v)}" for k, v in out[name]["honest"].items())
        )
    return out


LIARS = range(5)
FS = (0, 2)


def liars_sweep() -> dict[str, dict[int, dict[str, Any]]]:
    """(d): the honest metrics of consensus_liars by F and liar count."""
    out: dict[str, dict[int, dict[str, Any]]] = {}
    for f in FS:
        out[f"F={f}"] = {}
        for count in LIARS:
            change = {"controller.groups[0].count": count, "controller.params.F": f}
            m = fs.run("consensus_liars", set=change, figures=False).metrics
            out[f"F={f}"][count] = {k: m.get(k) for k in KEYS}
            print(f"liars {count}, F = {f}: " + ", ".join(
                f"{k} {_fmt(m.get(k))}" for k in KEYS), flush=True)  # fmt: skip
    return out


def liars_figure(sweep: dict[str, dict[int, dict[str, Any]]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    for (name, rows), marker in zip(sweep.items(), "os", strict=False):
        counts = sorted(rows)
        mean = [rows[c]["honest_final_average"] for c in counts]
        label = "plain consensus (F = 0)" if name == "F=0" else f"W-MSR, {name.replace('=', ' = ')}"
        ax.plot(counts, mean, marker=marker, label=label)
    span = "initial values: [low, high] = [0, 1]"
    ax.axhspan(0.0, 1.0, color="tab:green", alpha=0.12, label=span)
    ax.axvline(2.5, color="0.5", ls=":", lw=1)
    ax.set_xlabel("stubborn liars (beaconing 5), of 81 robots")
    ax.set_ylabel("honest robots' mean value at the end")
    ax.set_xticks(list(LIARS))
    ax.legend(fontsize=8, loc="center right")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fmt(value: Any) -> str:
    return f"{value:.4g}" if isinstance(value, float) else str(value)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "runs" / "adversary_results")
    parser.add_argument("--img", type=Path, default=ROOT / "docs" / "img")
    parser.add_argument(
        "--flocking-only", action="store_true", help="only (e), the flocking rows (no figures)"
    )
    args = parser.parse_args(argv)
    if args.flocking_only:
        flocking_cases()
        return 0
    args.out.mkdir(parents=True, exist_ok=True)
    results, series = {}, {}
    for name, change in CASES.items():
        metrics, t, honest, liars = run_case(change)
        results[name] = {k: metrics.get(k) for k in KEYS} | {"liars": liars}
        series[name] = (t, honest)
        row = ", ".join(f"{k} {_fmt(metrics.get(k))}" for k in KEYS)
        print(f"{name}: liars {liars}; {row}", flush=True)
    sweep = liars_sweep()
    flock = flocking_cases()
    everything = {**results, "liars": sweep, "flocking": flock}
    (args.out / "results.json").write_text(json.dumps(everything, indent=1))
    figure(series, args.img / "adversaries.png")
    liars_figure(sweep, args.img / "robustness" / "vs_liars.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
