#!/usr/bin/env bash
# The closed-loop scoreboard of BENCHMARKS.md: every scenario, every policy, the same seeds.
set -u
cd "$(dirname "$0")/.."
export SDL_VIDEODRIVER=offscreen
EPISODES=${EPISODES:-50}
mkdir -p runs/drive
for scenario in highway intersection roundabout merge exit; do
  for predictor in tnt cv oracle none; do
    .venv/bin/tnt-plan drive --scenario $scenario --episodes $EPISODES --seed 1000 --predictor $predictor --workers 2 --quiet \
      --json runs/drive/${scenario}_mpc_${predictor}.json
  done
  .venv/bin/tnt-plan drive --scenario $scenario --episodes $EPISODES --seed 1000 --policy idm --workers 2 --quiet \
    --json runs/drive/${scenario}_idm.json
done
