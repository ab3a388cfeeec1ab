#!/usr/bin/env bash
# The shipped robustness study (docs/robustness.md): the paper's Fig. 3 scenario under
# packet loss, latency, burst loss, robot failure and a longer control period, 5 seeds
# per value (1 for the period: nothing is drawn), in-process engine, every run a normal
# run record. Resumable: run it again to finish or redo.
#
#   bash benchmarks/robustness_study.sh [OUT_DIR]     # default runs/robustness
#
# Then each OUT_DIR/<axis>/ has summary.csv, report.md and figures/ (docs/sweeps.md).
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-runs/robustness}
SCN=scenarios/fig3_circle_obstacle.toml
SEEDS=5
start=$(date +%s)

fluidswarm sweep "$SCN" --seeds $SEEDS --out "$OUT/loss" \
    --set network.loss=0,0.2,0.4,0.6,0.8
fluidswarm sweep "$SCN" --seeds $SEEDS --out "$OUT/latency" \
    --set network.latency=0,2,4,6,10
# Gilbert-Elliott bursts: mean burst 5 ticks (p_bad_to_good 0.2), 90% loss when bad;
# p_good_to_bad sets the share of time in bursts: 0, 9%, 20%, 33%, 50%.
fluidswarm sweep "$SCN" --seeds $SEEDS --out "$OUT/burst" \
    --set network.burst.p_good_to_bad=0,0.02,0.05,0.1,0.2 \
    --set network.burst.p_bad_to_good=0.2 --set network.burst.loss_bad=0.9
# A share of the swarm dies 20 s in, while it is still splitting at the obstacle.
fluidswarm sweep "$SCN" --seeds $SEEDS --out "$OUT/failure" \
    --set failure.fraction=0,0.1,0.2,0.3 --set failure.at=20

# The control period: robots compute every 1, 2, 5 and 10 ticks, the physics holds their
# controls in between; max_beacon_age covers the longest period (a beacon must outlive
# one control step). Periods above 0.025 s are beyond the CFL limit (--allow-unstable):
# that is the question. Deterministic: one seed.
fluidswarm sweep "$SCN" --seeds 1 --out "$OUT/period" \
    --set control.period=0.01,0.02,0.05,0.1 --set network.max_beacon_age=10 --allow-unstable

echo "robustness study: $(( $(date +%s) - start )) s -> $OUT"
