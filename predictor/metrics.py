"""Prediction metrics: the one implementation, used by training, evaluation and the closed loop.

Numpy only, so evaluation code can use it without torch. Modes are assumed sorted by probability,
so the metrics at K use the first K modes.
"""

from __future__ import annotations

import numpy as np

MISS_THRESHOLD = 2.0  # m, Argoverse's miss rate


def displacement_errors(predictions: np.ndarray, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """ADE and FDE of every mode. :param predictions: (N, K, T, 2); :param truth: (N, T, 2); :return: (N, K) twice"""
    predictions, truth = np.asarray(predictions, dtype=float), np.asarray(truth, dtype=float)
    if predictions.ndim != 4 or truth.ndim != 3 or predictions.shape[0] != truth.shape[0] or predictions.shape[2:] != truth.shape[1:]:
        raise ValueError(f"predictions (N, K, T, 2) and truth (N, T, 2) do not match: {predictions.shape} vs {truth.shape}")
    distance = np.linalg.norm(predictions - truth[:, None], axis=-1)
    return distance.mean(axis=-1), distance[..., -1]


def prediction_metrics(predictions: np.ndarray, truth: np.ndarray, k: int | None = None, miss_threshold: float = MISS_THRESHOLD) -> dict:
    """minADE_k, minFDE_k and miss rate (no mode's endpoint within ``miss_threshold``), averaged over N.

    :return: {"min_ade", "min_fde", "miss_rate", "count"} plus per-sample arrays "per_ade", "per_fde"
    """
    predictions = np.asarray(predictions)
    if k is not None:
        predictions = predictions[:, :k]
    ade, fde = displacement_errors(predictions, truth)
    best_ade, best_fde = ade.min(axis=1), fde.min(axis=1)
    return {**summarize(best_ade, best_fde, miss_threshold), "per_ade": best_ade, "per_fde": best_fde}


def summarize(best_ade: np.ndarray, best_fde: np.ndarray, miss_threshold: float = MISS_THRESHOLD) -> dict:
    """minADE, minFDE, miss rate and count from each sample's best ADE and FDE (pooled samples alike)."""
    count = len(best_ade)
    return {
        "min_ade": float(best_ade.mean()) if count else float("nan"),
        "min_fde": float(best_fde.mean()) if count else float("nan"),
        "miss_rate": float((best_fde > miss_threshold).mean()) if count else float("nan"),
        "count": count,
    }
