"""Stage 3 selection: greedy non-maximum suppression with the paper's trajectory distance D."""

from __future__ import annotations

import numpy as np


def max_squared_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """D(a, b) = max over t of ||a_t - b_t||^2 (paper, eq. for psi), broadcasting over leading axes."""
    d = np.asarray(a) - np.asarray(b)
    return (d[..., 0] ** 2 + d[..., 1] ** 2).max(axis=-1)  # not .sum(axis=-1): a reduction over 2 is numpy's slow path


def select_trajectories(trajectories: np.ndarray, scores: np.ndarray, k: int, threshold: float) -> np.ndarray:
    """For each sample, ``k`` trajectory indices, best score first, each more than ``threshold`` (D, m^2) from those kept.

    Greedy, all samples at once: take the best-scored trajectory not yet suppressed, then suppress
    every trajectory within ``threshold`` of it. When fewer than ``k`` survive, the remaining slots
    are filled with the best-scored suppressed trajectories, so every sample gets ``k`` distinct indices.

    :param trajectories: (S, M, T, 2)
    :param scores: (S, M), higher is better; -inf marks a padded trajectory, never selected
    :return: (S, k) indices into M
    """
    trajectories, scores = np.asarray(trajectories), np.asarray(scores, dtype=float)  # float32 trajectories stay float32: half the work
    valid = np.isfinite(scores)
    if np.any(valid.sum(axis=1) < k):
        raise ValueError(f"every sample needs at least k={k} valid trajectories, got {valid.sum(axis=1).min()}")
    rows = np.arange(len(scores))
    selected = np.zeros((len(scores), k), dtype=np.int64)
    chosen = np.zeros_like(valid)
    candidates = valid.copy()  # neither chosen nor suppressed
    for slot in range(k):
        best = np.where(candidates, scores, -np.inf).argmax(axis=1)
        survivor = candidates[rows, best]
        refill = np.where(valid & ~chosen, scores, -np.inf).argmax(axis=1)
        pick = np.where(survivor, best, refill)
        selected[:, slot] = pick
        chosen[rows, pick] = True
        near = max_squared_distance(trajectories, trajectories[rows, pick][:, None]) <= threshold
        candidates &= ~chosen & ~(survivor[:, None] & near)
    return selected
