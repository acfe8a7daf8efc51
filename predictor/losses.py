"""TNT training losses (paper, sections 3.2-3.5): L = l1 L_S1 + l2 L_S2 + l3 L_S3."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from predictor.config import TNTConfig
from predictor.models.tnt_net import TNTNet


def max_squared_distance(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """D = max_t ||a_t - b_t||^2 over the last two axes (..., T, 2) -> (...)."""
    return ((a - b) ** 2).sum(dim=-1).max(dim=-1).values


def score_target(trajectories: torch.Tensor, truth: torch.Tensor, mask: torch.Tensor, temperature: float) -> torch.Tensor:
    """psi = softmax(-D(s, s_GT) / alpha) over the valid trajectories. :return: (B, M)"""
    distance = max_squared_distance(trajectories, truth.unsqueeze(1))
    return torch.softmax((-distance / temperature).masked_fill(~mask, float("-inf")), dim=1)


def nearest_candidate(candidates: torch.Tensor, candidate_mask: torch.Tensor, endpoint: torch.Tensor) -> torch.Tensor:
    """u: index of the candidate closest to the true endpoint. :return: (B,)"""
    distance = torch.linalg.norm(candidates - endpoint.unsqueeze(1), dim=-1).masked_fill(~candidate_mask, float("inf"))
    return distance.argmin(dim=1)


def tnt_losses(net: TNTNet, batch: dict[str, torch.Tensor], config: TNTConfig) -> dict[str, torch.Tensor]:
    """All three stage losses and their weighted sum, for a batch with ``future`` (B, T, 2) in the agent frame."""
    future = batch["future"]
    endpoint = future[:, -1]
    context = net.encode(batch)
    candidates, candidate_mask = batch["candidates"], batch["candidate_mask"]

    # Stage 1: cross-entropy on u, Huber on u's offset to the true endpoint.
    logits, offsets = net.targets(context, candidates, candidate_mask, batch["candidate_directions"], batch["speeds"])
    u = nearest_candidate(candidates, candidate_mask, endpoint)
    rows = torch.arange(len(u))
    classification = F.cross_entropy(logits.masked_fill(~candidate_mask, -1e9), u)
    offset = F.huber_loss(offsets[rows, u], endpoint - candidates[rows, u], reduction="none").sum(-1).mean()

    # Stage 2: teacher forcing on the true endpoint; Huber over the per-step positions, summed over t.
    forced = net.trajectories(context, endpoint.unsqueeze(1))[:, 0]
    motion = F.huber_loss(forced, future, reduction="none").sum(dim=(1, 2)).mean()

    # Stage 3: score the M trajectories of the predicted targets against psi. The trajectories are
    # inputs here (no gradient): stage 3 learns to judge stage 2's output, not to reshape it.
    with torch.no_grad():
        targets, valid, target_probabilities, _ = net.top_targets(logits, offsets, candidates, config.num_targets)
        proposals = net.trajectories(context, targets)
        psi = score_target(proposals, future, valid, config.score_temperature)
    log_phi = torch.log_softmax(net.score(context, proposals, valid, target_probabilities), dim=1).masked_fill(~valid, 0.0)
    scoring = -(psi * log_phi).sum(dim=1).mean()

    w1, w2, w3 = config.loss_weights
    stage1 = classification + offset
    total = w1 * stage1 + w2 * motion + w3 * scoring
    return {"total": total, "s1": stage1, "s1_cls": classification, "s1_offset": offset, "s2": motion, "s3": scoring}


class TNTLoss(torch.nn.Module):
    """``tnt_losses`` as a module's forward, so that ``DistributedDataParallel`` can wrap training."""

    def __init__(self, net: TNTNet, config: TNTConfig):
        super().__init__()
        self.net, self.config = net, config

    def forward(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        return tnt_losses(self.net, batch, self.config)
