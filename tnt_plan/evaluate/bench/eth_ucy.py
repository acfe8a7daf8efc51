"""ETH/UCY benchmark: one TNT per leave-one-scene-out split, against constant velocity on the same windows.

TNT runs in the paper's pedestrian configuration: grid targets (no map), context from the other
pedestrians present. Choices the paper leaves open are in ``ETH_UCY_CONFIG`` with their reasons.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from predictor.config import TNTConfig
from predictor.data import TrainingSet, build_training_set, cache_key, cached_training_set
from predictor.metrics import prediction_metrics
from predictor.train import run_inference, train
from predictor.tnt import TNT, WEIGHTS_DIR
from tnt_plan.datasets.eth_ucy import DT, FUTURE_STEPS, HISTORY_STEPS, SPLITS, Windows, test_windows, train_val_windows
from tnt_plan.forecast import ConstantVelocity
from tnt_plan.io import write_atomic, write_json

ETH_UCY_CONFIG = TNTConfig(
    history_steps=HISTORY_STEPS,
    future_steps=FUTURE_STEPS,
    dt=DT,
    target_mode="grid",
    # 16 m x 16 m at 0.5 m: 1024 candidates, the paper's N ~ 1000. Centred on the constant-velocity
    # endpoint, so a fast walker's target stays on the grid (12 steps of 2 m/s is 9.6 m).
    grid_size=16.0,
    grid_cell=0.5,
    grid_centre="constant_velocity",
    agent_range=10.0,  # m; pedestrians react to those nearby
    position_scale=2.0,  # pedestrian displacements are metres, not tens of metres
    speed_scale=2.0,
    num_modes=20,  # best-of-20 protocol; the first 5 by probability give K = 5
    num_targets=50,
    nms_threshold=0.25,  # m^2: modes at least 0.5 m apart at some step
    encoder="agent",  # no lanes: a scene is a few pedestrians, nothing to share between them
    epochs=40,  # an upper bound: early stopping ends each split's training
)


def weights_path(split: str) -> Path:
    return WEIGHTS_DIR / f"tnt_eth_ucy_{split}.pt"


def pedestrian_training_set(windows: Windows, config: TNTConfig, label: str, progress: bool) -> TrainingSet:
    scenes = ((windows.scene(w), int(windows.ped_id[w]), windows.future[w]) for w in range(len(windows)))
    return build_training_set(scenes, config, label=label, total=len(windows), progress=progress)


def constant_velocity_metrics(windows: Windows) -> dict:
    """Constant velocity (the Scene's observed velocity held for 12 steps) with the shared metric."""
    baseline = ConstantVelocity(FUTURE_STEPS, DT)
    paths = []
    for w in range(len(windows)):
        scene = windows.scene(w)
        paths.append(baseline.predict(scene, [scene.ego_id])[scene.ego_id].trajectories)
    return prediction_metrics(np.array(paths), windows.future)


def bench_eth_ucy(
    data_dir: str | Path,
    work: str | Path = "runs/eth-ucy",
    eval_only: bool = False,
    epochs: int | None = None,
    progress: bool = True,
    install_weights: bool = False,
    max_minutes: float | None = None,
) -> dict:
    """Train (unless ``eval_only``) and evaluate one model per split; the report follows the issue's JSON schema.

    Trained weights stay in ``work`` (``SPLIT.pt``) and are the ones evaluated; ``eval_only``
    evaluates the shipped weights instead. Only ``install_weights`` copies the trained ones into
    the package (``predictor/weights/``), replacing the shipped ones.

    :param max_minutes: each split's training budget (``train``'s ``max_minutes``)
    """
    if eval_only and install_weights:
        raise ValueError("--install-weights needs training: it cannot be combined with --eval-only")
    data_dir, work = Path(data_dir), Path(work)
    work.mkdir(parents=True, exist_ok=True)
    report: dict = {"scenes": {}, "training": {}, "weights": {}}
    for number, split in enumerate(SPLITS, 1):
        if not eval_only:
            report["training"][split] = _train_split(data_dir, work, split, epochs, progress, install_weights, max_minutes)
        weights = weights_path(split) if eval_only else work / f"{split}.pt"
        report["weights"][split] = str(weights)
        if progress:
            tqdm.write(f"{split} ({number} of {len(SPLITS)}): evaluating {weights} on the held-out scene")
        report["scenes"][split] = _evaluate_split(data_dir, split, weights, progress)
        if progress:
            tqdm.write(f"{split}: {json.dumps(report['scenes'][split])}")
    keys = ("minade20", "minfde20", "minade5", "minfde5", "cv_ade", "cv_fde")
    report["average"] = {key: float(np.mean([scene[key] for scene in report["scenes"].values()])) for key in keys}
    if eval_only:
        del report["training"]
    return report


def _train_split(data_dir: Path, work: Path, split: str, epochs, progress: bool, install_weights: bool, max_minutes) -> dict:
    """Train ``split``'s model into ``work / SPLIT.pt`` (its feature sets cached beside it, by the config's key) and,
    if ``install_weights``, copy it into the package; the report's training entry."""
    config = ETH_UCY_CONFIG
    began = time.perf_counter()
    train_windows, val_windows = train_val_windows(data_dir, split)
    key = cache_key(config, split=split)
    train_set = cached_training_set(work / f"{split}_train_{key}.npz", lambda: pedestrian_training_set(train_windows, config, f"{split} train", progress))
    val_set = cached_training_set(work / f"{split}_val_{key}.npz", lambda: pedestrian_training_set(val_windows, config, f"{split} val", progress))
    result = train(train_set, val_set, work / f"{split}.pt", config=config, epochs=epochs, progress=progress, max_minutes=max_minutes)
    if install_weights:
        trained = (work / f"{split}.pt").read_bytes()
        write_atomic(weights_path(split), lambda handle: handle.write(trained))
    return {
        "train_windows": len(train_set),
        "val_windows": len(val_set),
        "epochs": len(result["history"]),
        "seconds": round(time.perf_counter() - began, 1),
        "best_val_min_fde20": result["best_val_min_fde"],
    }


def _evaluate_split(data_dir: Path, split: str, weights: Path, progress: bool) -> dict:
    """The model in ``weights`` on ``split``'s test windows (best of 20 and of the 5 likeliest), beside constant
    velocity on the same windows: the report's scene entry."""
    model = TNT.load(weights)
    windows = test_windows(data_dir, split)
    test_set = pedestrian_training_set(windows, model.config, f"{split} test", progress)
    trajectories, _ = run_inference(model, test_set).final()
    best20 = prediction_metrics(trajectories, test_set.futures, k=20)
    best5 = prediction_metrics(trajectories, test_set.futures, k=5)
    cv = constant_velocity_metrics(windows)
    return {
        "minade20": best20["min_ade"], "minfde20": best20["min_fde"], "minade5": best5["min_ade"], "minfde5": best5["min_fde"],
        "cv_ade": cv["min_ade"], "cv_fde": cv["min_fde"], "windows": len(windows),
    }  # fmt: skip


def write_report(report: dict, path: str | Path) -> None:
    write_json(path, report)


def format_eth_ucy(result: dict) -> str:
    """``bench_eth_ucy``'s result as the table ``tnt-plan bench eth-ucy`` prints."""
    lines = [f"{'scene':<8} {'minADE20':>9} {'minFDE20':>9} {'minADE5':>8} {'minFDE5':>8} {'CV ADE':>7} {'CV FDE':>7} {'windows':>8}"]
    for name, row in [*result["scenes"].items(), ("average", result["average"])]:
        lines.append(
            f"{name:<8} {row['minade20']:9.3f} {row['minfde20']:9.3f} {row['minade5']:8.3f} {row['minfde5']:8.3f}"
            f" {row['cv_ade']:7.3f} {row['cv_fde']:7.3f} {row.get('windows', ''):>8}"
        )
    return "\n".join(lines)
