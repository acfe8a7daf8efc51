"""Stage 3 selection: greedy non-maximum suppression with the paper's trajectory distance D, and branch coverage.

**Branch coverage** (``TNTConfig.selection = "branch"``). NMS keeps modes 3 m apart, but six points along one exit
at six speeds are apart too, and a roundabout agent that can take three exits then gets all six on one. So no
branch of the lane graph (``predictor.branches``) keeps a second mode while a branch whose stage-1 mass is at least
``TNTConfig.branch_mass`` has none: NMS selects, then each such branch without a mode, heaviest first, gets its
best-scored trajectory in place of the lowest-scored mode of a branch that has two or more. Where NMS covers the
branches already, its selection stands. A trajectory's branch is that of the lane candidate nearest its target
(stage 1's candidate plus offset, which stage 2 regresses the trajectory to); a target nearest a road that several
branches share has none, and such a mode is never replaced.
"""

from __future__ import annotations

import numpy as np

from predictor.branches import NO_BRANCH, branches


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


def cover_branches(
    selected: np.ndarray,
    scores: np.ndarray,
    targets: np.ndarray,
    candidates: np.ndarray,
    candidate_mask: np.ndarray,
    candidate_probabilities: np.ndarray,
    candidate_paths: np.ndarray,
    mass: float,
) -> np.ndarray:
    """``selected`` with every branch that holds at least ``mass`` of stage 1's probability given a mode (module docstring).

    :param selected: (S, K) ``select_trajectories``' choice, best first
    :param scores: (S, M) what stage 3 ranks by, -inf on padding
    :param targets: (S, M, 2) each trajectory's target
    :param candidates, candidate_mask, candidate_probabilities, candidate_paths: (S, C, 2), (S, C) bool (False on
        padding), (S, C), (S, C) (``predictor.branches``; 0: none)
    :return: (S, K), best first
    """
    selected = selected.copy()
    forks = candidate_mask & ((candidate_paths & (candidate_paths + 1)) != 0)  # a path past a first road: a tree to branch
    for s in np.flatnonzero(forks.any(axis=1)):
        kept = candidate_mask[s]
        branch, masses = branches(candidate_paths[s][kept], candidate_probabilities[s][kept], mass)
        heavy = np.flatnonzero(masses)
        if len(heavy) < 2:
            continue
        points = candidates[s][kept]

        def branch_of(indices: np.ndarray) -> np.ndarray:
            d = targets[s][indices][:, None, :] - points[None, :, :]
            return branch[(d[..., 0] ** 2 + d[..., 1] ** 2).argmin(axis=1)]

        if np.isin(heavy, branch_of(selected[s])).all():  # NMS covers every branch: its choice stands
            continue
        target_branch = branch_of(np.arange(targets.shape[1]))
        changed = False
        for key in heavy[np.argsort(-masses[heavy], kind="stable")]:
            labels = target_branch[selected[s]]
            if (labels == key).any():
                continue
            on = (target_branch == key) & np.isfinite(scores[s])
            on[selected[s]] = False
            counts = np.array([(labels == label).sum() for label in labels])
            victims = np.flatnonzero((counts >= 2) & (labels != NO_BRANCH))
            if not on.any() or not len(victims):
                continue
            victim = victims[np.argmin(scores[s][selected[s][victims]])]
            selected[s, victim] = int(np.argmax(np.where(on, scores[s], -np.inf)))
            changed = True
        if changed:
            selected[s] = selected[s][np.argsort(-scores[s][selected[s]], kind="stable")]
    return selected
