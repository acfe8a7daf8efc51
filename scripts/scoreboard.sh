#!/usr/bin/env bash
# The closed-loop scoreboard of BENCHMARKS.md: every scenario, every policy, the same seeds.
# A finished report is kept; an interrupted one resumes from its .partial file.
set -u
cd "$(dirname "$0")/.."
export SDL_VIDEODRIVER=offscreen
EPISODES=${EPISODES:-20}
mkdir -p runs/drive
drive() {  # drive OUT ARGS...
  local out=$1; shift
  if [ -f "$out" ] && python3 -c "import json,sys; sys.exit(json.load(open('$out'))['aggregate']['episodes'] < $EPISODES)"; then return; fi
  .venv/bin/tnt-plan drive --episodes "$EPISODES" --seed 1000 --workers 2 --quiet --json "$out" "$@"
}
for scenario in highway intersection roundabout merge exit; do
  for predictor in tnt cv oracle none; do
    drive runs/drive/${scenario}_mpc_${predictor}.json --scenario $scenario --predictor $predictor
  done
  drive runs/drive/${scenario}_idm.json --scenario $scenario --policy idm
done
