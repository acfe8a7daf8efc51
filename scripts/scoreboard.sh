#!/usr/bin/env bash
# The closed-loop scoreboard of BENCHMARKS.md: every scenario, every policy, the same seeds.
# EPISODES per cell (50), and twice that for TNT-MPC on the highway, the intersection and the roundabout, whose
# targets are counted in 100 episodes (issue 31).
# `drive` keeps a finished report with enough episodes, extends a shorter one and resumes an interrupted
# one; it refuses a report of another cell or other TNT weights (delete it to redrive).
set -u
cd "$(dirname "$0")/.."
export SDL_VIDEODRIVER=offscreen
EPISODES=${EPISODES:-50}
# ENGINE=ray runs each cell's episodes as Ray tasks (RAY_ADDRESS: a cluster; else a local Ray of WORKERS CPUs).
ENGINE=${ENGINE:-local}
WORKERS=${WORKERS:-2}
mkdir -p runs/drive
drive() {  # drive EPISODES OUT ARGS...
  local episodes=$1 out=$2; shift 2
  .venv/bin/tnt-plan drive --episodes "$episodes" --seed 1000 --engine "$ENGINE" --workers "$WORKERS" --quiet --json "$out" "$@"
}
for scenario in highway intersection roundabout merge exit; do
  for predictor in tnt cv oracle none; do
    episodes=$EPISODES
    case "$scenario$predictor" in highwaytnt | intersectiontnt | roundabouttnt) episodes=$((2 * EPISODES)) ;; esac
    drive "$episodes" runs/drive/${scenario}_mpc_${predictor}.json --scenario $scenario --predictor $predictor
  done
  drive "$EPISODES" runs/drive/${scenario}_idm.json --scenario $scenario --policy idm
done
