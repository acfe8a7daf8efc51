# `make demo` and `make test` work from a fresh clone with only Python 3.11 and pip.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
# Renders without a screen: pygame-ce's "dummy" driver draws blank frames. (No comment may follow a
# value on its line: make keeps the spaces before it, and SDL then knows no driver "offscreen  ".)
export SDL_VIDEODRIVER := offscreen
# Extra arguments of the demo, e.g. make demo DEMO_ARGS="--steps 30"
DEMO_ARGS ?=

.PHONY: setup demo test clean data weights weights-noise weights-reference weights-heading weights-path weights-interactive eval-pred eval-live scoreboard

$(BIN)/activate:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip

# torch first, pinned: a bare torch requirement would pull a multi-GB GPU build.
$(VENV)/.installed: $(BIN)/activate pyproject.toml
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e '.[test]'
	touch $@

setup: $(VENV)/.installed

demo: setup
	$(BIN)/python examples/closed_loop.py --out runs/closed_loop.gif $(DEMO_ARGS)

test: setup
	$(BIN)/python -m pytest -n 2 -q

# The shipped TNT weights' recipe: train/validation/test data from disjoint seeds (test traffic also
# has other lane counts and densities), then training. About 15 min of data and 45-60 min of training on 2 cores.
T := $(BIN)/tnt-plan
data: setup
	$(T) generate --scenario highway --episodes 40 --seed 0 --workers 2 --lanes 2,3,5 --density 0.7,1.6 --out data/train/highway
	$(T) generate --scenario merge --episodes 120 --seed 0 --workers 2 --out data/train/merge
	$(T) generate --scenario roundabout --episodes 150 --seed 0 --workers 2 --out data/train/roundabout
	$(T) generate --scenario intersection --episodes 60 --seed 0 --workers 2 --out data/train/intersection
	$(T) generate --scenario exit --episodes 40 --seed 0 --workers 2 --lanes 2,3 --density 1.0,1.6 --out data/train/exit
	$(T) generate --scenario highway --episodes 4 --seed 1 --workers 2 --lanes 2,3,5 --density 0.7,1.6 --out data/val/highway
	$(T) generate --scenario merge --episodes 15 --seed 1 --workers 2 --out data/val/merge
	$(T) generate --scenario roundabout --episodes 15 --seed 1 --workers 2 --out data/val/roundabout
	$(T) generate --scenario intersection --episodes 8 --seed 1 --workers 2 --out data/val/intersection
	$(T) generate --scenario exit --episodes 5 --seed 1 --workers 2 --lanes 2,3 --density 1.0,1.6 --out data/val/exit
	$(T) generate --scenario highway --episodes 6 --seed 2 --workers 2 --lanes 4 --density 1.6,2.2 --out data/test/highway
	$(T) generate --scenario merge --episodes 30 --seed 2 --workers 2 --out data/test/merge
	$(T) generate --scenario roundabout --episodes 40 --seed 2 --workers 2 --out data/test/roundabout
	$(T) generate --scenario intersection --episodes 15 --seed 2 --workers 2 --out data/test/intersection
	$(T) generate --scenario exit --episodes 8 --seed 2 --workers 2 --lanes 4 --density 1.6,2.2 --out data/test/exit

SCENES := highway merge roundabout intersection exit
# The learning rate falls along half a cosine over 10 epochs (about 50 min on one core); training also
# stops when validation minFDE_6 has not improved for 3 epochs, or after the epoch that passes 55 min.
# `make weights` is the default before issue 30 (predictor/weights/tnt_highway.pt, predictor.tnt.PREVIOUS_WEIGHTS).
TRAIN = $(T) train --data $(addprefix data/train/,$(SCENES)) --val $(addprefix data/val/,$(SCENES)) \
	--epochs 10 --max-minutes 55 --stride 5 --max-windows 20000 --threads 1
weights: data
	$(TRAIN) --encoder scene --out runs/tnt_scene.pt
	cp runs/tnt_scene.pt predictor/weights/tnt_highway.pt

# The history-noise model of issue 13 (predictor/weights/tnt_highway_noise0.5.pt): the shipped recipe for the
# 13 epochs its run took, with 0.5 m of noise on every past position in training. Not the default: see BENCHMARKS.md.
weights-noise: data
	$(T) train --data $(addprefix data/train/,$(SCENES)) --val $(addprefix data/val/,$(SCENES)) --epochs 13 --stride 5 \
		--max-windows 20000 --threads 1 --encoder scene --history-noise 0.5 --out runs/tnt_scene_noise0.5.pt
	cp runs/tnt_scene_noise0.5.pt predictor/weights/tnt_highway_noise0.5.pt

# Stage 1 also reads the candidates' lane directions (predictor/weights/tnt_highway_heading.pt, not the default:
# better at the roundabout, worse on the highway; BENCHMARKS.md). Its file was trained with --threads 2, nothing beside it.
weights-heading: data
	$(TRAIN) --encoder scene --candidate-heading --out runs/tnt_scene_heading.pt
	cp runs/tnt_scene_heading.pt predictor/weights/tnt_highway_heading.pt

# The shipped weights (predictor/weights/tnt_highway_path.pt, TNT()'s default since issue 30): stage 1 also reads each
# candidate's lane direction and path residual; stage 3 ranks by phi x p_target (target_weight 1) and covers the lane
# graph's branches (branch_mass 0.05), both chosen on validation; then the mode temperatures (one per road context, least Brier
# score) and position errors are fitted on live validation scenes (tnt-plan calibrate, seed 1). Its network: 2 threads, --early-stop 5, nothing beside it.
weights-path: data
	$(TRAIN) --encoder scene --candidate-heading --candidate-path --early-stop 5 --out runs/tnt_scene_path.pt
	$(BIN)/python -c "from dataclasses import replace; from predictor.tnt import TNT; m = TNT.load('runs/tnt_scene_path.pt'); \
		m.config = replace(m.config, target_weight=1.0, selection='branch', branch_mass=0.05); m.save('runs/tnt_scene_path_branch.pt')"
	$(T) calibrate --weights runs/tnt_scene_path_branch.pt --out predictor/weights/tnt_highway_path.pt --json docs/results/calibration_val.json

# The interactive weights (predictor/weights/tnt_highway_interactive.pt, predictor.tnt.INTERACTIVE_WEIGHTS; issue 41): the path
# recipe with each window conditioned on a nearby agent's true future (TNTConfig.conditioned, dropped for half of each batch),
# so that TNT reads Scene.ego_plan; calibrated on the validation scenes with and without the ego's actual future. Trained with
# --threads 1 beside other work (data from today's traffic: highway-env's neighbour search on connected lanes).
weights-interactive: data
	$(TRAIN) --encoder scene --candidate-heading --candidate-path --early-stop 5 --conditioned --out runs/tnt_scene_path_cond.pt
	$(BIN)/python -c "from dataclasses import replace; from predictor.tnt import TNT; m = TNT.load('runs/tnt_scene_path_cond.pt'); \
		m.config = replace(m.config, target_weight=1.0, selection='branch', branch_mass=0.05); m.save('runs/tnt_scene_path_cond_branch.pt')"
	$(T) calibrate --weights runs/tnt_scene_path_cond_branch.pt --out predictor/weights/tnt_highway_interactive.pt --json docs/results/interactive/calibration_val.json

# The paper's agent-centric encoder, the same recipe: the reference the shipped weights are measured against.
weights-reference: data
	$(TRAIN) --encoder agent --out runs/tnt_agent.pt
	cp runs/tnt_agent.pt predictor/weights/tnt_highway_agent.pt

eval-pred: setup
	$(T) eval-pred --data $(addprefix data/test/,$(SCENES)) --json runs/eval_pred.json

# The live view of the held-out test traffic (seed 2), as BENCHMARKS.md reports it, and its reliability plot.
eval-live: setup
	$(T) eval-live --scenario highway --episodes 6 --seed 2 --lanes 4 --density 1.6,2.2 --json runs/eval_live/highway.json
	$(T) eval-live --scenario merge --episodes 30 --seed 2 --json runs/eval_live/merge.json
	$(T) eval-live --scenario roundabout --episodes 40 --seed 2 --json runs/eval_live/roundabout.json
	$(T) eval-live --scenario intersection --episodes 15 --seed 2 --json runs/eval_live/intersection.json
	$(T) eval-live --scenario exit --episodes 8 --seed 2 --lanes 4 --density 1.6,2.2 --json runs/eval_live/exit.json
	$(T) plot reliability runs/eval_live/*.json --out runs/eval_live/reliability.png

# The closed-loop table of BENCHMARKS.md (EPISODES per scenario and policy; resumable).
scoreboard: setup
	EPISODES=$${EPISODES:-50} bash scripts/scoreboard.sh
	$(T) drive-report runs/drive/*.json

clean:
	rm -rf $(VENV) runs/closed_loop.gif
