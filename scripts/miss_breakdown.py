"""Where TNT's misses (final error > 2 m) arise, stage by stage, per episode folder.

    python scripts/miss_breakdown.py --weights predictor/weights/tnt_highway.pt --data data/val/roundabout data/val/intersection

For each folder, the share of windows whose true endpoint is more than 2 m from every lane
candidate (stage 1's input), from every one of the M stage-1 targets, from every one of the M
stage-2 trajectories' ends, and from the K selected ones (the miss rate); then, among the K
misses, how far the best selected endpoint is off along and across the true path's direction at
its end. With ``--centre X Y`` (the roundabout's is 0 0), also where the misses start (by distance
from the centre), whether those agents kept their speed, and how much stage-1 probability lay within
3 m of the true endpoint. A diagnostic for the validation split (windows as training reads them); never run it on
the test split to choose anything.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from predictor.inference import infer, to_tensors
from predictor.metrics import MISS_THRESHOLD, displacement_errors
from predictor.tnt import TNT
from predictor.data import windows_training_set
from tnt_plan.highway.dataset import WindowDataset

def nearest(points: np.ndarray, valid: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """(S,) distance from each truth (S, 2) to the nearest valid point (S, P, 2)."""
    distance = np.linalg.norm(points - truth[:, None], axis=2)
    return np.where(valid, distance, np.inf).min(axis=1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--weights", required=True)
    parser.add_argument("--data", nargs="+", required=True, help="episode folders (the validation split)")
    parser.add_argument("--centre", nargs=2, type=float, help="x y (a roundabout's centre): misses by distance from it")
    args = parser.parse_args()
    model = TNT.load(args.weights)
    model.net.eval()
    for folder in args.data:
        data = windows_training_set(WindowDataset.for_predictor(Path(folder), model.config), model.config, stride=5, max_windows=20000, progress=False)
        truth = data.futures[:, -1]
        stages, offsets, mass = [], [], []
        for start in range(0, len(data), 256):
            rows = np.arange(start, min(start + 256, len(data)))
            out = infer(model.net, to_tensors(data.samples.pad(rows)), model.config)
            kept = out.trajectories[np.arange(len(rows))[:, None], out.selected]
            error = displacement_errors(kept, data.futures[rows])[1]
            ends = out.trajectories[:, :, -1]
            stages.append(np.stack([nearest(out.candidates, out.candidate_mask, truth[rows]), nearest(out.targets, out.valid, truth[rows]),
                                    nearest(ends, out.valid, truth[rows]), error.min(axis=1)], axis=1))  # fmt: skip
            offsets.append(kept[np.arange(len(rows)), error.argmin(axis=1), -1] - truth[rows])
            near = out.candidate_mask & (np.linalg.norm(out.candidates - truth[rows][:, None], axis=2) <= 3.0)
            mass.append(np.where(near, out.candidate_probabilities, 0.0).sum(axis=1))
        stages, offsets, mass = np.concatenate(stages), np.concatenate(offsets), np.concatenate(mass)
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

        if args.centre is not None:
            by_place(data, missed[:, 3], stages[:, 3], mass, np.array(args.centre), model.config.dt)


def by_place(data, missed: np.ndarray, error: np.ndarray, mass: np.ndarray, centre: np.ndarray, dt: float) -> None:
    """Where the misses start, whether their agents kept their speed, and stage 1's mass near the truth."""
    start = np.linalg.norm(data.samples.origins - centre, axis=1)
    speed_now = np.linalg.norm(data.samples.velocities, axis=1)
    steps = np.diff(data.futures, axis=1, prepend=np.zeros_like(data.futures[:, :1]))
    speed_end = np.linalg.norm(steps[:, -3:], axis=2).mean(axis=1) / dt  # over the future's last 3 steps
    steady = np.abs(speed_end - speed_now) < 2.0
    places = (("within 30 m of the centre", start < 30), ("30-60 m", (start >= 30) & (start < 60)), ("beyond 60 m", start >= 60))
    for name, rows in places:
        print(f"  start {name}: {100 * rows.mean():.1f} % of windows, MR {100 * missed[rows].mean():.1f} %, "
              f"{100 * (missed & rows).sum() / max(missed.sum(), 1):.1f} % of the misses")  # fmt: skip
    share = 100 * (missed & steady).sum() / max(missed.sum(), 1)
    print(f"  speed kept within 2 m/s over the horizon: {100 * steady.mean():.1f} % of windows, {share:.1f} % of the misses")
    for name, rows in (("hits", ~missed), ("misses by 2-5 m", missed & (error <= 5)), ("misses by > 5 m", error > 5)):
        median = np.median(mass[rows]) if rows.any() else np.nan
        print(f"  stage-1 probability within 3 m of the true endpoint, {name}: median {median:.3f}")


if __name__ == "__main__":
    main()
