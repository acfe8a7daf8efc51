"""Stage 3 selection: greedy non-maximum suppression with the paper's trajectory distance D."""

from __future__ import annotations

import numpy as np


def max_squared_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """D(a, b) = max over t of ||a_t - b_t||^2 (paper, eq. for psi), broadcasting over leading axes."""
    return ((np.asarray(a) - np.asarray(b)) ** 2).sum(axis=-1).max(axis=-1)


def select_trajectories(trajectories: np.ndarray, scores: np.ndarray, k: int, threshold: float) -> np.ndarray:
    """Indices of up to ``k`` trajectories, best score first, each more than ``threshold`` (D, m^2) from those kept.

    When fewer than ``k`` survive the threshold, the remaining slots are filled with the
    best-scored rejected trajectories, so a caller always gets ``min(k, M)`` distinct indices.

    :param trajectories: (M, T, 2)
    :param scores: (M,) higher is better; -inf marks a padded trajectory, never selected
    """
    scores = np.asarray(scores, dtype=float)
    order = [int(i) for i in np.argsort(-scores, kind="stable") if np.isfinite(scores[i])]
    if not order:
        raise ValueError("no valid trajectory to select from")
    distance = max_squared_distance(trajectories[:, None], trajectories[None, :])
    kept: list[int] = []
    for i in order:
        if all(distance[i, j] > threshold for j in kept):
            kept.append(i)
            if len(kept) == k:
                return np.array(kept)
    rejected = [i for i in order if i not in kept]
    return np.array(kept + rejected[: k - len(kept)])
