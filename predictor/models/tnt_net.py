"""TNT heads (Zhao et al., CoRL 2020): target prediction, target-conditioned motion, trajectory scoring.

Each head is the paper's 2-layer MLP of 64 hidden units on ``[x, input]``. Its first layer is split
into ``W_x x + W_u u``: the same function as a Linear on the concatenation, but the context part
is computed once per agent instead of once per candidate (1000 candidates per agent).

One deviation (``TNTConfig.target_head``): the paper's target score f and offset nu are two MLPs
of the same input ``[x, tau]``; by default one MLP gives both (its last layer has 3 outputs).
Stage 1 runs on every candidate of every agent, and sharing the hidden layer halves its cost
(~6,000 candidates for 16 agents on a 4-lane highway).
"""

from __future__ import annotations

import torch
from torch import nn

from predictor.config import TNTConfig
from predictor.features import NUM_FEATURES
from predictor.models.scene_encoder import SceneEncoder
from predictor.models.vectornet import VectorNet


class ConditionedMLP(nn.Module):
    """2-layer MLP of ``[context, inputs]`` for many inputs per context."""

    def __init__(self, context: int, inputs: int, hidden: int, out: int):
        super().__init__()
        self.context = nn.Linear(context, hidden)
        self.inputs = nn.Linear(inputs, hidden, bias=False)
        self.body = nn.Sequential(nn.LayerNorm(hidden), nn.ReLU(), nn.Linear(hidden, out))

    def forward(self, context: torch.Tensor, inputs: torch.Tensor) -> torch.Tensor:
        """:param context: (B, D); :param inputs: (B, N, I); :return: (B, N, out)"""
        return self.body(self.context(context).unsqueeze(1) + self.inputs(inputs))


def path_residual(candidates: torch.Tensor, directions: torch.Tensor, speeds: torch.Tensor, horizon: float) -> torch.Tensor:
    """(B, C, 1) metres: the length of the circular arc from the agent (the origin, heading +x) to each candidate
    (B, C, 2), arriving along its lane direction (B, C, 2), minus ``speeds`` (B,) x ``horizon``; zero for a candidate
    without a direction (a grid cell).

    An arc that turns by theta has length chord * (theta / 2) / sin(theta / 2): the chord on a straight road, the
    distance round on a ring.
    """
    chord = torch.sqrt((candidates * candidates).sum(dim=-1))
    half = torch.acos(directions[..., 0].clamp(-1.0, 1.0)) / 2  # half the turn, in [0, pi/2]
    sine = torch.sin(half)
    ratio = torch.where(sine > 1e-3, half / sine.clamp_min(1e-3), torch.ones_like(half))
    residual = chord * ratio - speeds.unsqueeze(1) * horizon
    has_direction = (directions * directions).sum(dim=-1) > 0.25
    return torch.where(has_direction, residual, torch.zeros_like(residual)).unsqueeze(-1)


def require_input(flag: str, name: str, tensor: torch.Tensor | None, axes: str, expected: tuple) -> None:
    """A ValueError naming ``flag`` where the input it needs is missing or not of shape ``expected`` (``axes`` names them)."""
    if tensor is None or tuple(tensor.shape) != expected:
        shape = None if tensor is None else tuple(tensor.shape)
        raise ValueError(f"{flag}: {name} must be ({axes}) = {expected}, got {shape}")


class TNTNet(nn.Module):
    """All positions in and out are agent-frame metres; the scaling to network units happens here."""

    def __init__(self, config: TNTConfig):
        super().__init__()
        self.config = config
        h, t = config.hidden, config.future_steps
        c = 2 + 2 * config.candidate_heading + config.candidate_path  # a candidate's x, y (its lane direction, its path residual)
        encoder = SceneEncoder if config.encoder == "scene" else VectorNet
        self.encoder = encoder(NUM_FEATURES, h, config.subgraph_layers)
        if config.target_head == "shared":
            self.target = ConditionedMLP(h, c, h, 3)  # [f(tau, x), nu(tau, x)]
        else:
            self.target_score = ConditionedMLP(h, c, h, 1)  # f(tau, x)
            self.target_offset = ConditionedMLP(h, c, h, 2)  # nu(tau, x), metres
        self.motion = ConditionedMLP(h, 2, h, 2 * t)  # stage 2
        self.trajectory_score = ConditionedMLP(h, 2 * t + config.score_target_probability, h, 1)  # g(s_F, x) (and log p_target)

    def encode(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """Context x (B, hidden) of each sample's predicted agent, from ``Samples.pad``'s arrays."""
        return self.encoder(batch)

    def targets(self, context: torch.Tensor, candidates: torch.Tensor, candidate_mask: torch.Tensor, directions: torch.Tensor,
                speeds: torch.Tensor | None = None):
        """Stage 1. :param directions: (B, C, 2) the candidates' lane directions, read where ``candidate_heading``
        :param speeds: (B,) the agents' speeds [m/s], read where ``candidate_path``
        :return: logits (B, C) with -inf on padding, offsets (B, C, 2) in metres"""
        scale = self.config.position_scale
        scaled = candidates / scale
        if self.config.candidate_heading:
            scaled = torch.cat([scaled, directions], dim=-1)
        if self.config.candidate_path:
            require_input("candidate_path", "speeds", speeds, "B,", tuple(candidates.shape[:1]))
            scaled = torch.cat([scaled, path_residual(candidates, directions, speeds, self.config.horizon) / scale], dim=-1)
        if self.config.target_head == "shared":
            out = self.target(context, scaled)
            logits, offsets = out[..., 0], out[..., 1:] * scale
        else:
            logits, offsets = self.target_score(context, scaled).squeeze(-1), self.target_offset(context, scaled)
        return logits.masked_fill(~candidate_mask, float("-inf")), offsets

    def trajectories(self, context: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
        """Stage 2. :param targets: (B, M, 2) metres; :return: (B, M, T, 2) metres"""
        scale = self.config.position_scale
        out = self.motion(context, targets / scale)
        return out.view(*targets.shape[:2], self.config.future_steps, 2) * scale

    def score(self, context: torch.Tensor, trajectories: torch.Tensor, mask: torch.Tensor | None = None,
              target_probabilities: torch.Tensor | None = None) -> torch.Tensor:
        """Stage 3 logits g (B, M); softmax over M gives phi.

        :param target_probabilities: (B, M) stage 1's probability of each trajectory's target, read where
            ``score_target_probability``
        """
        flat = trajectories.flatten(2) / self.config.position_scale
        if self.config.score_target_probability:
            expected = tuple(trajectories.shape[:2])
            require_input("score_target_probability", "target_probabilities", target_probabilities, "B, M", expected)
            # log p / 10: about [-2, 0] for p down to 1e-9, the scale of the other inputs
            log_p = torch.log(target_probabilities.clamp_min(1e-9)) / 10.0
            flat = torch.cat([flat, log_p.unsqueeze(-1).to(flat.dtype)], dim=-1)
        logits = self.trajectory_score(context, flat).squeeze(-1)
        return logits if mask is None else logits.masked_fill(~mask, float("-inf"))

    def top_targets(self, logits: torch.Tensor, offsets: torch.Tensor, candidates: torch.Tensor, m: int):
        """The M likeliest candidates plus their offsets.

        :return: targets (B, M, 2), valid (B, M), probs (B, M), and the candidate each came from (B, M)
        """
        m = min(m, logits.shape[1])
        top_logits, index = logits.topk(m, dim=1)
        gather = index.unsqueeze(-1).expand(-1, -1, 2)
        targets = candidates.gather(1, gather) + offsets.gather(1, gather)
        probabilities = torch.softmax(logits, dim=1).gather(1, index)
        return targets, torch.isfinite(top_logits), probabilities, index
