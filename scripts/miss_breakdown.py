"""Where TNT's misses (final error > 2 m) arise, stage by stage, per episode folder.

    python scripts/miss_breakdown.py --weights predictor/weights/tnt_highway.pt --data data/val/roundabout data/val/intersection

For each folder, the share of windows whose true endpoint is more than 2 m from every lane
candidate (stage 1's input), from every one of the M stage-1 targets, from every one of the M
stage-2 trajectories' ends, and from the K selected ones (the miss rate); then, among the K
misses, how far the best selected endpoint is off along and across the true path's direction at
its end. A diagnostic for the validation split (windows as training reads them); never run it on
the test split to choose anything.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from predictor.inference import infer, to_tensors
from predictor.metrics import MISS_THRESHOLD, displacement_errors
from predictor.tnt import TNT
from tnt_plan.evaluate.prediction import folder_training_set

def nearest(points: np.ndarray, valid: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """(S,) distance from each truth (S, 2) to the nearest valid point (S, P, 2)."""
    distance = np.linalg.norm(points - truth[:, None], axis=2)
    return np.where(valid, distance, np.inf).min(axis=1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--weights", required=True)
    parser.add_argument("--data", nargs="+", required=True, help="episode folders (the validation split)")
    args = parser.parse_args()
    model = TNT.load(args.weights)
    model.net.eval()
    for folder in args.data:
        data = folder_training_set(Path(folder), model.config, stride=5, max_windows=20000, progress=False)
        truth = data.futures[:, -1]
        stages, offsets = [], []
        for start in range(0, len(data), 256):
            rows = np.arange(start, min(start + 256, len(data)))
            out = infer(model.net, to_tensors(data.samples.pad(rows)), model.config)
            kept = out.trajectories[np.arange(len(rows))[:, None], out.selected]
            error = displacement_errors(kept, data.futures[rows])[1]
            ends = out.trajectories[:, :, -1]
            stages.append(np.stack([nearest(out.candidates, out.candidate_mask, truth[rows]), nearest(out.targets, out.valid, truth[rows]),
                                    nearest(ends, out.valid, truth[rows]), error.min(axis=1)], axis=1))  # fmt: skip
            offsets.append(kept[np.arange(len(rows)), error.argmin(axis=1), -1] - truth[rows])
        stages, offsets = np.concatenate(stages), np.concatenate(offsets)
        missed = stages > MISS_THRESHOLD
        print(f"{folder}: {len(data)} windows; endpoint > {MISS_THRESHOLD:g} m from every candidate {100 * missed[:, 0].mean():.1f} %, "
              f"stage-1 target {100 * missed[:, 1].mean():.1f} %, stage-2 trajectory {100 * missed[:, 2].mean():.1f} %, "
              f"selected K={model.config.num_modes} {100 * missed[:, 3].mean():.1f} % (of which the M trajectories cover "
              f"{100 * (missed[:, 3] & ~missed[:, 2]).mean():.1f} points)")  # fmt: skip
        if missed[:, 3].any():
            direction = data.futures[:, -1] - data.futures[:, -4]
            length = np.linalg.norm(direction, axis=1, keepdims=True)
            direction = np.where(length > 0.3, direction / np.maximum(length, 1e-9), [1.0, 0.0])  # a standing agent: its heading
            along = np.sum(offsets * direction, axis=1)[missed[:, 3]]
            across = np.abs(offsets[:, 0] * direction[:, 1] - offsets[:, 1] * direction[:, 0])[missed[:, 3]]
            print(f"  misses: along the path p10/p50/p90 {np.percentile(along, [10, 50, 90]).round(1)} m, "
                  f"across {np.percentile(across, [10, 50, 90]).round(1)} m; more across than along in {100 * np.mean(across > np.abs(along)):.0f} %")


if __name__ == "__main__":
    main()
