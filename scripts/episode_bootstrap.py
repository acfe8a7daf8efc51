"""Is one weights file's minFDE_K / MR@2m really different from another's? Per episode, and an episode bootstrap.

    python scripts/episode_bootstrap.py --weights predictor/weights/tnt_highway.pt predictor/weights/tnt_highway_path.pt \\
        --data data/test/highway --json docs/results/episode_bootstrap_highway.json

The windows are eval-pred's (stride 10, every window; both files' figures are eval-pred's own). Windows of one
episode share their traffic, so they are not independent: the interval resamples whole episodes with replacement
and gives the 95 % range of (second - first). For reading a difference that is already reported, not for choosing
weights on the test split.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from predictor.metrics import MISS_THRESHOLD, prediction_metrics
from predictor.tnt import TNT
from predictor.train import run_inference
from predictor.data import windows_training_set
from tnt_plan.highway.dataset import WindowDataset
from tnt_plan.io import write_json


def per_window(weights: str, folder: Path, stride: int) -> tuple[np.ndarray, np.ndarray]:
    """minFDE_K of every window and the episode (file number) each comes from."""
    model = TNT.load(weights)
    data = windows_training_set(WindowDataset.for_predictor(folder, model.config), model.config, stride=stride, progress=False)
    trajectories, _ = run_inference(model, data).final()
    fde = prediction_metrics(trajectories, data.futures)["per_fde"]
    dataset = WindowDataset.for_predictor(folder, model.config)
    episode = np.array([dataset.locate(int(i))[0] for i in dataset.select(stride, None)])
    return np.asarray(fde, dtype=float), episode


def bootstrap(first: np.ndarray, second: np.ndarray, episode: np.ndarray, samples: int, seed: int = 0) -> dict:
    """(second - first) of minFDE and of MR@2m [points], and their 95 % episode-bootstrap intervals."""
    episodes = np.unique(episode)
    rows = [np.flatnonzero(episode == e) for e in episodes]
    rng = np.random.default_rng(seed)
    fde, miss = [], []
    for _ in range(samples):
        s = np.concatenate([rows[i] for i in rng.integers(0, len(episodes), len(episodes))])
        fde.append(second[s].mean() - first[s].mean())
        miss.append(100 * ((second[s] > MISS_THRESHOLD).mean() - (first[s] > MISS_THRESHOLD).mean()))
    return {
        "min_fde_difference": float(second.mean() - first.mean()),
        "min_fde_interval": [float(x) for x in np.percentile(fde, [2.5, 97.5])],
        "miss_rate_difference_points": float(100 * ((second > MISS_THRESHOLD).mean() - (first > MISS_THRESHOLD).mean())),
        "miss_rate_interval_points": [float(x) for x in np.percentile(miss, [2.5, 97.5])],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--weights", nargs=2, required=True, help="first and second weights file")
    parser.add_argument("--data", type=Path, required=True, help="one episode folder")
    parser.add_argument("--stride", type=int, default=10)
    parser.add_argument("--samples", type=int, default=5000, help="bootstrap resamples")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    if args.stride < 1 or args.samples < 1:
        raise ValueError(f"stride and samples must be >= 1, got {args.stride} and {args.samples}")
    (first, episode), (second, same) = (per_window(w, args.data, args.stride) for w in args.weights)
    if not np.array_equal(episode, same):
        raise ValueError("the two files read different windows of the folder")
    report = {"weights": args.weights, "data": str(args.data), "windows": len(first), "episodes": {}}
    for e in np.unique(episode):
        s = episode == e
        report["episodes"][int(e)] = {"windows": int(s.sum()), "miss_rate": [float((first[s] > MISS_THRESHOLD).mean()), float((second[s] > MISS_THRESHOLD).mean())]}
        print(f"episode {e}: {s.sum()} windows, MR {100 * (first[s] > MISS_THRESHOLD).mean():.2f} % -> {100 * (second[s] > MISS_THRESHOLD).mean():.2f} %")
    report.update(bootstrap(first, second, episode, args.samples))
    print(f"minFDE {first.mean():.3f} -> {second.mean():.3f} m, difference interval {np.round(report['min_fde_interval'], 3).tolist()}")
    print(f"MR {100 * (first > MISS_THRESHOLD).mean():.2f} -> {100 * (second > MISS_THRESHOLD).mean():.2f} %, difference "
          f"{report['miss_rate_difference_points']:+.2f} points, interval {np.round(report['miss_rate_interval_points'], 2).tolist()}")
    if args.json:
        write_json(args.json, report, indent=1)


if __name__ == "__main__":
    main()
