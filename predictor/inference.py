"""TNT inference (paper, section 3.5): encode, top-M targets, one trajectory each, score, select K."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from predictor.config import TNTConfig
from predictor.models.tnt_net import TNTNet
from predictor.branches import road_context
from predictor.selection import cover_branches, keep_slow_mode, select_trajectories, target_branches


@dataclass
class Inference:
    """Agent-frame outputs of every stage for S samples."""

    targets: np.ndarray  # (S, M, 2) stage 1 targets (candidate + offset), by target probability
    target_probabilities: np.ndarray  # (S, M)
    valid: np.ndarray  # (S, M) False where a sample had fewer than M candidates
    trajectories: np.ndarray  # (S, M, T, 2) stage 2, one per target (float32 from infer(stages=False); final() gives float64)
    scores: np.ndarray  # (S, M) stage 3 phi, softmax over the valid M (times p_target^a, renormalised: selection_distribution)
    selected: np.ndarray  # (S, K) indices into M, stage 3 selection, best first
    temperature: np.ndarray | float = 1.0  # (S,) or one for all: TNTConfig.temperatures of each context; applied in final()
    context: np.ndarray | None = None  # (S,) what road lies within the sample's reach (branches.road_context)
    # Stage 1 over all candidates, padded to the batch's most (None where not kept: evaluation
    # over many batches would hold every window's ~1000 candidates).
    candidates: np.ndarray | None = None  # (S, C, 2)
    candidate_probabilities: np.ndarray | None = None  # (S, C), 0 on padding
    candidate_mask: np.ndarray | None = None  # (S, C) bool, False on padding

    def final(self) -> tuple[np.ndarray, np.ndarray]:
        """K trajectories (S, K, T, 2) and probabilities (S, K), renormalised over the kept ones (at the temperature) and sorted."""
        rows = np.arange(len(self.selected))[:, None]
        probabilities = tempered(self.scores[rows, self.selected], self.temperature)
        order = np.argsort(-probabilities, axis=1, kind="stable")
        return self.trajectories[rows, self.selected[rows, order]].astype(float, copy=False), probabilities[rows, order]


def tempered(probabilities: np.ndarray, temperature: np.ndarray | float) -> np.ndarray:
    """(S, K) p^(1/T), renormalised over each row; T one for all or (S,) one per row (T = 1: renormalised only)."""
    temperature = np.asarray(temperature, dtype=float)
    if (temperature != 1.0).any():
        exponent = 1.0 / (temperature[:, None] if temperature.ndim == 1 else temperature)
        probabilities = np.maximum(probabilities, 1e-300) ** exponent
    return probabilities / probabilities.sum(axis=1, keepdims=True)


def mode_temperatures(config: TNTConfig, context: np.ndarray) -> np.ndarray:
    """(S,) each sample's temperature, by its road context (``TNTConfig.temperatures``)."""
    return np.asarray(config.temperatures, dtype=float)[context]


def to_tensors(arrays: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
    return {name: torch.from_numpy(np.ascontiguousarray(value)) for name, value in arrays.items()}


def _array(value: torch.Tensor | np.ndarray) -> np.ndarray:
    """A batch entry as numpy: ONNX Runtime and the selection read arrays (``predict`` passes them as they are)."""
    return value if isinstance(value, np.ndarray) else value.numpy()


NETWORK_INPUTS = (
    "polylines", "vector_mask", "context", "context_mask", "poses", "candidates", "candidate_directions", "candidate_mask",
    "speeds",
)  # fmt: skip
NETWORK_OUTPUTS = ("candidate_probabilities", "targets", "valid", "target_probabilities", "target_candidates", "trajectories", "scores")


def network_outputs(net: TNTNet, batch: dict[str, torch.Tensor], num_targets: int) -> tuple[torch.Tensor, ...]:
    """The network's part of inference, stages 1-3 up to the scores: ``NETWORK_OUTPUTS`` in order.

    One function for both runtimes: torch calls it, and ``predictor.runtime`` exports it to ONNX.
    """
    context = net.encode(batch)
    candidates = batch["candidates"]
    logits, offsets = net.targets(context, candidates, batch["candidate_mask"], batch["candidate_directions"], batch["speeds"])
    targets, valid, target_probabilities, target_candidates = net.top_targets(logits, offsets, candidates, num_targets)
    trajectories = net.trajectories(context, targets)
    scores = torch.softmax(net.score(context, trajectories, valid, target_probabilities), dim=1)
    return torch.softmax(logits, dim=1), targets, valid, target_probabilities, target_candidates, trajectories, scores


def selection_distribution(
    phi: np.ndarray, target_probabilities: np.ndarray, valid: np.ndarray, target_weight: float
) -> np.ndarray:
    """(S, M) what stage 3 ranks and weighs the M trajectories by: phi itself where ``target_weight`` a is 0 (the
    paper), else phi x p_target^a renormalised over the valid ones (``TNTConfig.target_weight``)."""
    if not target_weight:
        return phi
    log = np.log(np.maximum(phi, 1e-12)) + target_weight * np.log(np.maximum(target_probabilities, 1e-12))
    log = np.where(valid, log, -np.inf)
    weights = np.exp(log - log.max(axis=1, keepdims=True))
    return weights / weights.sum(axis=1, keepdims=True)


def infer(net: TNTNet, batch: dict[str, torch.Tensor | np.ndarray], config: TNTConfig, session=None, stages: bool = True) -> Inference:
    """Run all three stages on a padded batch (``Samples.pad``'s arrays, or ``to_tensors`` of them): the network on
    torch, or on ``session`` (a ``predictor.runtime.OnnxNetwork`` of ``net``), then the selection.

    :param stages: False (``TNT.predict`` unless it explains its targets): the stage outputs that ``Inference.final``
        does not read stay as the network gave them (float32 targets and trajectories, whose K selected ones final()
        casts) and ``candidates`` is None; every forecast is the same
    """
    if session is None:
        tensors = batch if all(isinstance(value, torch.Tensor) for value in batch.values()) else to_tensors(batch)
        with torch.inference_mode():
            outputs = dict(zip(NETWORK_OUTPUTS, (x.numpy() for x in network_outputs(net, tensors, config.num_targets))))
    else:
        outputs = session.run({name: _array(batch[name]) for name in NETWORK_INPUTS})
    batch = {name: _array(batch[name]) for name in ("candidate_mask", "candidates", "candidate_paths", "speeds")}
    trajectories, valid = outputs["trajectories"], outputs["valid"]
    phi, target_probabilities = outputs["scores"].astype(float), outputs["target_probabilities"].astype(float)
    scores = selection_distribution(phi, target_probabilities, valid, config.target_weight)
    k = min(config.num_modes, trajectories.shape[1])
    ranked = np.where(valid, scores, -np.inf)
    candidate_mask = batch["candidate_mask"]
    candidates = batch["candidates"].astype(float) if stages else None
    candidate_probabilities = outputs["candidate_probabilities"][:, : candidate_mask.shape[1]].astype(float)
    selected = select_trajectories(trajectories, ranked, k, config.nms_threshold)
    paths = batch["candidate_paths"]
    context = road_context(paths, candidate_mask)
    if config.selection == "branch" or config.slow_deceleration is not None:
        labels, masses = target_branches(ranked, outputs["target_candidates"], candidate_mask, candidate_probabilities, paths, config.branch_mass)
    if config.selection == "branch":
        selected = cover_branches(selected, ranked, labels, masses)
    if config.slow_deceleration is not None:
        speeds = batch["speeds"].astype(float)
        selected = keep_slow_mode(selected, ranked, trajectories, speeds, labels, config.slow_deceleration, config.horizon)
    return Inference(
        temperature=mode_temperatures(config, context),
        context=context,
        candidates=candidates,
        candidate_probabilities=candidate_probabilities,
        candidate_mask=candidate_mask,
        targets=outputs["targets"].astype(float) if stages else outputs["targets"],
        target_probabilities=target_probabilities,
        valid=valid,
        trajectories=trajectories.astype(float) if stages else trajectories,
        scores=scores,
        selected=selected,
    )
