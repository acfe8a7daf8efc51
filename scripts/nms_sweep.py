"""minFDE_K and MR@2m of TNT's stage-3 selection at several NMS thresholds, one network pass per folder.

    python scripts/nms_sweep.py --weights predictor/weights/tnt_highway.pt --data data/val/highway data/val/merge \\
        data/val/roundabout data/val/intersection data/val/exit --json docs/results/nms_sweep_val.json

For choosing ``TNTConfig.nms_threshold`` on the validation split (BENCHMARKS.md cites it); never
run it on the test split to choose anything. Windows as training reads them (stride 5, at most
20,000 per folder), so the feature caches of ``make weights`` are reused. ``--target-weights a``
ranks by phi x p_target^a instead (``TNTConfig.target_weight``): stage 3's score times stage 1's
target probability to the power a (0, the default: the paper's phi alone).
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import numpy as np

from predictor.inference import selection_distribution
from predictor.metrics import prediction_metrics
from predictor.selection import select_trajectories
from predictor.tnt import TNT
from predictor.train import run_inference
from predictor.data import windows_training_set
from tnt_plan.highway.dataset import WindowDataset
from tnt_plan.io import write_json

THRESHOLDS = (0.0, 1.0, 2.0, 4.0, 6.0, 9.0, 12.0, 16.0, 25.0)  # m^2 of D


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--weights", required=True)
    parser.add_argument("--data", nargs="+", required=True, help="episode folders (the validation split)")
    parser.add_argument("--thresholds", nargs="+", type=float, default=list(THRESHOLDS))
    parser.add_argument("--target-weights", nargs="+", type=float, default=[0.0], help="a of log phi + a log p_target (0: phi alone)")
    parser.add_argument("--json")
    args = parser.parse_args()
    if any(not np.isfinite(t) or t < 0 for t in args.thresholds):
        raise ValueError(f"thresholds must be finite and >= 0, got {args.thresholds}")
    model = TNT.load(args.weights)
    model.config = replace(model.config, target_weight=0.0)  # stages.scores is then phi itself
    model.net.eval()
    k = model.config.num_modes
    report = {"weights": args.weights, "num_modes": k, "folders": {}}
    for folder in args.data:
        data = windows_training_set(WindowDataset.for_predictor(Path(folder), model.config), model.config, stride=5, max_windows=20000, progress=False)
        stages = run_inference(model, data)
        rows = {}
        for weight in args.target_weights:
            ranking = selection_distribution(stages.scores, stages.target_probabilities, stages.valid, weight)
            scores = np.where(stages.valid, ranking, -np.inf)
            for threshold in args.thresholds:
                selected = select_trajectories(stages.trajectories, scores, k, threshold)
                kept = stages.trajectories[np.arange(len(selected))[:, None], selected]
                metrics = prediction_metrics(kept, data.futures, k=k)
                key = str(threshold) if weight == 0 else f"{threshold}, target weight {weight}"
                rows[key] = {"min_fde": metrics["min_fde"], "min_ade": metrics["min_ade"], "miss_rate": metrics["miss_rate"]}
                print(f"{folder} a = {weight:g}, D > {threshold:g} m^2: minFDE_{k} {metrics['min_fde']:.3f} m, MR {100 * metrics['miss_rate']:.2f} %", flush=True)
        report["folders"][folder] = {"windows": len(data), "thresholds": rows}
    if args.json:
        write_json(Path(args.json), report, indent=1)


if __name__ == "__main__":
    main()
