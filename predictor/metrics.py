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


# Calibration: how far a planner can trust the mode probabilities and the modes' spread.
RELIABILITY_BINS = 10  # equal-width bins of a mode's probability for the reliability curve and its ECE
QUANTILES = (0.5, 0.9)
ERROR_BINS = (0.0, 0.2, 0.5, 1.0)  # bins of the closest mode's probability for the error quantiles
GAUSSIAN_90 = 1.6448536  # the 90 % quantile of |e| is 1.645 sigma for a zero-mean Gaussian
MIN_STD = 0.1  # m: a floor on a mode's sigma in the likelihood, so that a forecast sure to the millimetre is not infinitely wrong
DEFAULT_STD = 1.0  # m: the sigma of a mode whose predictor gives none


def mode_frame_errors(modes: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """(N, T, 2) the truth minus each mode, along the mode's direction of travel at that step and across it (left positive).

    :param modes: (N, T, 2) one mode per sample; its direction is its own velocity (central differences), and where it
        stands still, its overall direction, else x
    """
    modes, truth = np.asarray(modes, dtype=float), np.asarray(truth, dtype=float)
    direction = np.gradient(modes, axis=1) if modes.shape[1] > 1 else np.zeros_like(modes)
    overall = modes[:, -1:] - modes[:, :1]
    norm = np.linalg.norm(direction, axis=-1, keepdims=True)
    direction = np.where(norm > 1e-3, direction, overall)
    norm = np.linalg.norm(direction, axis=-1, keepdims=True)
    direction = np.where(norm > 1e-3, direction / np.maximum(norm, 1e-12), np.array([1.0, 0.0]))
    error = truth - modes
    along = error[..., 0] * direction[..., 0] + error[..., 1] * direction[..., 1]
    across = error[..., 1] * direction[..., 0] - error[..., 0] * direction[..., 1]
    return np.stack([along, across], axis=-1)


def along_path_misses(predictions: np.ndarray, truth: np.ndarray, threshold: float = MISS_THRESHOLD) -> dict:
    """Where the misses lie: among samples whose closest mode (by endpoint) ends more than ``threshold`` from the truth's
    endpoint, how many have that endpoint error mostly along the mode's direction of travel (|along| > |across| in
    ``mode_frame_errors`` at the last step: a speed error, not a wrong way), and of those how many have the truth behind
    the mode (along < 0: the agent went slower than predicted).

    :param predictions: (N, K, T, 2); :param truth: (N, T, 2)
    :return: {"count", "misses", "along", "behind"} counts, "along_share" (along / misses) and "behind_share"
        (behind / along), None where there is nothing to share
    """
    _, fde = displacement_errors(predictions, truth)
    predictions = np.asarray(predictions, dtype=float)
    closest = fde.argmin(axis=1) if len(fde) else np.zeros(0, dtype=int)
    error = mode_frame_errors(predictions[np.arange(len(closest)), closest], truth)[:, -1] if len(fde) else np.zeros((0, 2))
    miss = np.linalg.norm(error, axis=-1) > threshold
    along = miss & (np.abs(error[:, 0]) > np.abs(error[:, 1]))
    behind = along & (error[:, 0] < 0)
    misses, along_count, behind_count = int(miss.sum()), int(along.sum()), int(behind.sum())
    return {
        "count": int(len(error)),
        "misses": misses,
        "along": along_count,
        "behind": behind_count,
        "along_share": along_count / misses if misses else None,
        "behind_share": behind_count / along_count if along_count else None,
    }


def endpoint_nll(predictions: np.ndarray, probabilities: np.ndarray, truth: np.ndarray, std: np.ndarray | None = None) -> np.ndarray:
    """(N,) -log of the truth's endpoint density [log 1/m^2] under the mixture of the K modes: a Gaussian per mode at its
    endpoint, with sigma along and across it from ``std`` (N, K, T, 2) at the last step (floored at ``MIN_STD``), or
    ``DEFAULT_STD`` where ``std`` is None."""
    predictions, probabilities = np.asarray(predictions, dtype=float), np.asarray(probabilities, dtype=float)
    n, k = probabilities.shape
    sigma = np.full((n, k, 2), DEFAULT_STD) if std is None else np.maximum(np.asarray(std, dtype=float)[:, :, -1], MIN_STD)
    t = predictions.shape[2]
    truth = np.broadcast_to(np.asarray(truth, dtype=float)[:, None], predictions.shape)
    errors = mode_frame_errors(predictions.reshape(n * k, t, 2), truth.reshape(n * k, t, 2))[:, -1].reshape(n, k, 2)
    log_density = -0.5 * ((errors / sigma) ** 2).sum(axis=-1) - np.log(2 * np.pi * sigma[..., 0] * sigma[..., 1])
    log_density += np.log(np.maximum(probabilities, 1e-300))
    top = log_density.max(axis=1)
    return -(top + np.log(np.exp(log_density - top[:, None]).sum(axis=1)))


def calibration_samples(predictions: np.ndarray, probabilities: np.ndarray, truth: np.ndarray, std: np.ndarray | None = None) -> dict:
    """Per-sample arrays for ``calibration_summary``, so that samples scored apart can be pooled exactly.

    :param predictions: (N, K, T, 2); :param probabilities: (N, K); :param truth: (N, T, 2); :param std: (N, K, T, 2) or None
    """
    predictions, probabilities = np.asarray(predictions, dtype=float), np.asarray(probabilities, dtype=float)
    if probabilities.shape != predictions.shape[:2]:
        raise ValueError(f"probabilities {probabilities.shape} do not match predictions {predictions.shape}")
    _, fde = displacement_errors(predictions, truth)
    closest = fde.argmin(axis=1)  # the mode whose endpoint is nearest the truth's: the one the miss rate and minFDE score
    rows = np.arange(len(closest))
    return {
        "probabilities": probabilities,
        "closest": closest,
        "errors": mode_frame_errors(predictions[rows, closest], truth),
        "nll": endpoint_nll(predictions, probabilities, truth, std),
        "likeliest_hit": likeliest_hits(fde, probabilities),
        "std_source": "forecast" if std is not None else f"{DEFAULT_STD} m",
    }


def pool_calibration(parts: list[dict]) -> dict:
    """``calibration_samples`` of several parts as one."""
    if not parts:
        raise ValueError("no calibration samples to pool")
    pooled = {name: np.concatenate([p[name] for p in parts]) for name in ("probabilities", "closest", "errors", "nll", "likeliest_hit")}
    pooled["std_source"] = "/".join(sorted({p["std_source"] for p in parts}))
    return pooled


def binned_reliability(confidence: np.ndarray, outcome: np.ndarray, bins: int = RELIABILITY_BINS) -> dict:
    """How often an event stated at probability p happened, in equal-width bins of p, and the expected calibration error
    (ECE: the count-weighted mean gap between a bin's mean p and its frequency)."""
    p, h = np.asarray(confidence, dtype=float).ravel(), np.asarray(outcome, dtype=bool).ravel()
    index = np.clip((p * bins).astype(int), 0, bins - 1)
    counts = np.bincount(index, minlength=bins)
    mean_p = np.bincount(index, weights=p, minlength=bins) / np.maximum(counts, 1)
    frequency = np.bincount(index, weights=h, minlength=bins) / np.maximum(counts, 1)
    ece = float((counts * np.abs(mean_p - frequency)).sum() / max(counts.sum(), 1))
    return {
        "edges": np.linspace(0, 1, bins + 1).tolist(),
        "counts": counts.tolist(),
        "confidence": mean_p.tolist(),
        "frequency": frequency.tolist(),
        "ece": ece,
    }


def reliability(probabilities: np.ndarray, closest: np.ndarray, bins: int = RELIABILITY_BINS) -> dict:
    """Pooled over every mode of every sample: how often the mode given probability p is the closest one (``binned_reliability``).

    Most of the K modes sit in the lowest bin, where the gap cannot exceed its width, and the closest mode counts as a hit
    however far it lies: read it beside ``likeliest_reliability`` and ``brier_score``."""
    probabilities = np.asarray(probabilities, dtype=float)
    hit = np.zeros(probabilities.shape, dtype=bool)
    hit[np.arange(len(closest)), closest] = True
    return binned_reliability(probabilities, hit, bins)


def likeliest_hits(fde: np.ndarray, probabilities: np.ndarray, threshold: float = MISS_THRESHOLD) -> np.ndarray:
    """(N,) whether the likeliest mode's endpoint lies within ``threshold`` of the truth's (Argoverse's 2 m).

    :param fde: (N, K) every mode's endpoint error (``displacement_errors``); :param probabilities: (N, K)
    """
    top = np.asarray(probabilities, dtype=float).argmax(axis=1)
    return fde[np.arange(len(top)), top] <= threshold


def likeliest_reliability(probabilities: np.ndarray, hits: np.ndarray, bins: int = RELIABILITY_BINS) -> dict:
    """The likeliest mode's reliability: is it within 2 m (``likeliest_hits``) p of the time? Its ECE, mean p and hit rate."""
    top = np.asarray(probabilities, dtype=float).max(axis=1)
    hits = np.asarray(hits, dtype=bool)
    return {**binned_reliability(top, hits, bins), "mean_probability": float(top.mean()) if len(top) else None,
            "hit_rate": float(hits.mean()) if len(hits) else None}  # fmt: skip


def brier_score(probabilities: np.ndarray, closest: np.ndarray) -> float:
    """The mean over samples of sum_k (p_k - [k is the closest mode])^2: a proper score of the K probabilities (0 best, 2 worst)."""
    probabilities = np.asarray(probabilities, dtype=float)
    outcome = np.zeros(probabilities.shape)
    outcome[np.arange(len(closest)), closest] = 1.0
    return float(((probabilities - outcome) ** 2).sum(axis=1).mean()) if len(closest) else float("nan")


def probability_bins(probabilities: np.ndarray, edges=ERROR_BINS) -> np.ndarray:
    """The bin of ``edges`` (0 to 1) each probability falls in; 1 itself in the last."""
    return np.clip(np.searchsorted(edges, probabilities, side="right") - 1, 0, len(edges) - 2)


def error_quantiles(errors: np.ndarray, probabilities: np.ndarray, edges=ERROR_BINS, quantiles=QUANTILES) -> dict:
    """Quantiles of |along| and |across| error per horizon step, in bins of the closest mode's probability.

    :param errors: (N, T, 2) ``mode_frame_errors`` of the closest mode; :param probabilities: (N,) its probability
    :return: {"edges", "quantiles", "counts": (B,), "along", "across": (B, Q, T) lists, None for an empty bin}
    """
    errors, probabilities = np.abs(np.asarray(errors, dtype=float)), np.asarray(probabilities, dtype=float)
    index = probability_bins(probabilities, edges)
    out = {"edges": list(edges), "quantiles": list(quantiles), "counts": [], "along": [], "across": []}
    for b in range(len(edges) - 1):
        chosen = errors[index == b]
        out["counts"].append(int(len(chosen)))
        for axis, name in enumerate(("along", "across")):
            out[name].append(np.quantile(chosen[..., axis], quantiles, axis=0).tolist() if len(chosen) else None)
    return out


def calibration_summary(samples: dict) -> dict:
    """The calibration report of pooled ``calibration_samples``: the pooled reliability and ECE, the likeliest mode's
    reliability (within 2 m?), the Brier score over modes, the mixture's endpoint NLL, and the closest mode's
    along/across error quantiles per step by its probability."""
    probabilities, closest = samples["probabilities"], samples["closest"]
    rows = np.arange(len(closest))
    return {
        "count": int(len(closest)),
        "reliability": reliability(probabilities, closest),
        "likeliest": likeliest_reliability(probabilities, samples["likeliest_hit"]),
        "brier": brier_score(probabilities, closest),
        "nll": float(samples["nll"].mean()) if len(closest) else None,
        "nll_std": samples["std_source"],
        "errors": error_quantiles(samples["errors"], probabilities[rows, closest]),
    }
