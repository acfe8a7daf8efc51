"""Stage 3 selection: greedy non-maximum suppression with the paper's trajectory distance D, and branch coverage.

**Branch coverage** (``TNTConfig.selection = "branch"``). NMS keeps modes 3 m apart, but six points along one exit
at six speeds are apart too, and a roundabout agent that can take three exits then gets all six on one. So no
branch of the lane graph (``predictor.branches``) keeps a second mode while a branch whose stage-1 mass is at least
``TNTConfig.branch_mass`` has none: NMS selects, then each such branch without a mode, heaviest first, gets its
best-scored trajectory in place of the lowest-scored mode of a branch that has two or more. Where NMS covers the
branches already, its selection stands. A trajectory's branch is that of the lane candidate its target came from
(stage 1 adds an offset to the candidate, and stage 2 regresses the trajectory to that target); a target on a road
that several branches share has none, and such a mode is never replaced.

**A slow mode** (``TNTConfig.slow_deceleration``). NMS and branch coverage spread the modes over roads, not over
speeds: a car that brakes for a crossing one, or stops at the entry, lies behind all six. So where no mode travels
about as little as braking at that deceleration from the agent's speed would (within ``SLOW_MARGIN``), the
best-scored trajectory that does, on the likeliest mode's branch where one does, takes the place of the
lowest-scored mode that is not its branch's only one.
"""

from __future__ import annotations

import numpy as np

from predictor.branches import NO_BRANCH, branches, past_a_fork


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
    # The scores of the candidates (neither chosen nor suppressed), -inf elsewhere: a valid score is finite.
    open_scores = np.where(valid, scores, -np.inf)
    # D(a, b) = max over t of ||a_t - b_t||^2 (the paper's distance), on time-major x and y (2, T, S, M): numpy reduces
    # over a leading axis elementwise, three times faster than over the last; x and y in one array, half the calls.
    xy = np.moveaxis(trajectories, (-1, -2), (0, 1)).copy()
    flat, d, first = xy.reshape(*xy.shape[:2], -1), np.empty_like(xy), rows * xy.shape[3]
    for slot in range(k):
        best = open_scores.argmax(axis=1)
        survivor = open_scores[rows, best] > -np.inf
        every = survivor.all()
        if every:
            pick = best
        else:  # a sample with no candidate left takes its best-scored suppressed trajectory, one not chosen yet
            chosen = np.zeros_like(valid)
            chosen[rows[:, None], selected[:, :slot]] = True
            pick = np.where(survivor, best, np.where(valid & ~chosen, scores, -np.inf).argmax(axis=1))
        selected[:, slot] = pick
        if slot == k - 1:  # nothing left to pick: no suppression to compute
            break
        np.subtract(xy, flat[:, :, first + pick, None], out=d)
        np.multiply(d, d, out=d)
        near = np.add(d[0], d[1], out=d[0]).max(axis=0) <= threshold
        if not every:
            near &= survivor[:, None]
        open_scores[near] = -np.inf
        open_scores[rows, pick] = -np.inf
    return selected


SLOW_MARGIN = 3.0  # m: NMS's 3 m (nms_threshold 9 m^2); a mode this close to the braking travel already covers it


def braking_travel(speeds: np.ndarray, deceleration: float, horizon: float) -> np.ndarray:
    """(S,) metres covered in ``horizon`` braking at ``deceleration`` from ``speeds`` (S,), to a stop at the most."""
    speeds = np.asarray(speeds, dtype=float)
    stop = speeds / deceleration
    t = np.minimum(stop, horizon)
    return speeds * t - 0.5 * deceleration * t * t


def travel(trajectories: np.ndarray) -> np.ndarray:
    """(..., ) the path length of trajectories (..., T, 2) that start from the origin (the agent frame)."""
    steps = np.diff(trajectories, axis=-2, prepend=np.zeros_like(trajectories[..., :1, :]))
    return np.sqrt((steps * steps).sum(axis=-1)).sum(axis=-1)


def keep_slow_mode(selected: np.ndarray, scores: np.ndarray, trajectories: np.ndarray, speeds: np.ndarray, labels: np.ndarray,
                   deceleration: float, horizon: float) -> np.ndarray:  # fmt: skip
    """``selected`` with a mode that travels as little as braking at ``deceleration`` would (module docstring).

    :param selected: (S, K) best first; :param scores: (S, M), -inf on padding; :param trajectories: (S, M, T, 2) agent frame
    :param speeds: (S,) m/s now; :param labels: (S, M) each trajectory's branch (``target_branches``' first)
    :return: (S, K), best first
    """
    selected = selected.copy()
    distance = travel(trajectories)
    goal = braking_travel(speeds, deceleration, horizon)
    rows = np.arange(len(selected))
    covered = (distance[rows[:, None], selected] <= goal[:, None] + SLOW_MARGIN).any(axis=1)
    for s in np.flatnonzero(~covered):
        slow = np.isfinite(scores[s]) & (np.abs(distance[s] - goal[s]) <= SLOW_MARGIN)
        slow[selected[s]] = False
        same = slow & (labels[s] == labels[s, selected[s, 0]])
        pool = same if same.any() else slow
        kept = labels[s, selected[s]]
        victims = np.flatnonzero((kept[:, None] == kept[None, :]).sum(axis=1) >= 2)
        victims = victims[victims > 0]  # never the likeliest
        if not pool.any() or not len(victims):
            continue
        victim = victims[np.argmin(scores[s][selected[s][victims]])]
        selected[s, victim] = int(np.argmax(np.where(pool, scores[s], -np.inf)))
        selected[s] = selected[s][np.argsort(-scores[s][selected[s]], kind="stable")]
    return selected


def target_branches(scores: np.ndarray, target_candidates: np.ndarray, candidate_mask: np.ndarray, candidate_probabilities: np.ndarray,
                    candidate_paths: np.ndarray, mass: float) -> tuple[np.ndarray, list[np.ndarray | None]]:  # fmt: skip
    """Each trajectory's branch, that of the candidate its target came from, and each sample's branch masses.

    :param scores: (S, M) what stage 3 ranks by, -inf on padding
    :param target_candidates: (S, M) the candidate each trajectory's target came from (an index into C)
    :param candidate_mask, candidate_probabilities, candidate_paths: (S, C) each: False on padding; stage 1's
        probabilities; the candidates' paths (``predictor.branches``; 0: none)
    :param mass: the stage-1 mass a branch needs (``TNTConfig.branch_mass``)
    :return: (S, M) branch numbers (``NO_BRANCH`` on a shared road, where no fork is in reach, and on padding), and per
        sample the mass of each branch number (``branches``), None where no fork is in reach
    """
    labels = np.full(scores.shape, NO_BRANCH, dtype=np.int64)
    masses: list[np.ndarray | None] = [None] * len(scores)
    forks = candidate_mask & past_a_fork(candidate_paths)  # a tree to branch
    for s in np.flatnonzero(forks.any(axis=1)):
        branch, masses[s] = branches(candidate_paths[s], np.where(candidate_mask[s], candidate_probabilities[s], 0.0), mass)
        index = np.minimum(target_candidates[s], len(branch) - 1)  # a padded target (never selected) may point past C
        labels[s] = np.where(np.isfinite(scores[s]), branch[index], NO_BRANCH)
    return labels, masses


def cover_branches(selected: np.ndarray, scores: np.ndarray, labels: np.ndarray, masses: list[np.ndarray | None]) -> np.ndarray:
    """``selected`` with every branch that holds at least the branch mass of stage 1's probability given a mode (module
    docstring).

    :param selected: (S, K) ``select_trajectories``' choice, best first
    :param scores: (S, M) what stage 3 ranks by, -inf on padding
    :param labels, masses: ``target_branches``'
    :return: (S, K), best first
    """
    selected = selected.copy()
    for s, sample_masses in enumerate(masses):
        if sample_masses is None:
            continue
        heavy = np.flatnonzero(sample_masses)
        if len(heavy) < 2:
            continue
        target_branch = labels[s]
        kept = target_branch[selected[s]]
        if np.isin(heavy, kept).all():  # NMS covers every branch: its choice stands
            continue
        for key in heavy[np.argsort(-sample_masses[heavy], kind="stable")]:
            if (kept == key).any():
                continue
            on = target_branch == key
            on[selected[s]] = False
            counts = (kept[:, None] == kept[None, :]).sum(axis=1)
            victims = np.flatnonzero((counts >= 2) & (kept != NO_BRANCH))
            if not on.any() or not len(victims):
                continue
            victim = victims[np.argmin(scores[s][selected[s][victims]])]
            selected[s, victim] = int(np.argmax(np.where(on, scores[s], -np.inf)))
            kept = target_branch[selected[s]]
        selected[s] = selected[s][np.argsort(-scores[s][selected[s]], kind="stable")]
    return selected
