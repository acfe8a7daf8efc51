"""VectorNet (Gao et al., CVPR 2020): polyline subgraphs, then one global self-attention layer."""

from __future__ import annotations

import math

import torch
from torch import nn

NEGATIVE = -1e9  # instead of -inf, so an all-padded row gives uniform weights, not NaN


def masked_max(x: torch.Tensor, mask: torch.Tensor, dim: int) -> torch.Tensor:
    """Max over ``dim`` of the entries where ``mask`` is True; 0 where none is."""
    filled = x.masked_fill(~mask.unsqueeze(-1), NEGATIVE)
    result = filled.max(dim=dim).values
    return result.masked_fill(~mask.any(dim=dim).unsqueeze(-1), 0.0)


class SubGraph(nn.Module):
    """Per-polyline encoder: ``layers`` x (node MLP, max-pool over the polyline, concat).

    Layer l+1 takes ``[h_l, maxpool(h_l)]``; its Linear is split into one part per half, which is
    the same function without materialising the concatenation. The final max-pool of
    ``[h_L, maxpool(h_L)]`` is ``[maxpool(h_L), maxpool(h_L)]``, so the polyline feature is
    ``maxpool(h_L)`` itself (``hidden`` wide).
    """

    def __init__(self, in_features: int, hidden: int, layers: int = 3):
        super().__init__()
        self.first = nn.Linear(in_features, hidden)
        self.node = nn.ModuleList(nn.Linear(hidden, hidden) for _ in range(layers - 1))
        self.pooled = nn.ModuleList(nn.Linear(hidden, hidden, bias=False) for _ in range(layers - 1))
        self.norms = nn.ModuleList(nn.LayerNorm(hidden) for _ in range(layers))
        self.out_features = hidden

    def forward(self, vectors: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """:param vectors: (N, V, F) polylines; :param mask: (N, V); :return: polyline features (N, hidden)"""
        h = torch.relu(self.norms[0](self.first(vectors)))
        pooled = masked_max(h, mask, dim=1)
        for node, pool, norm in zip(self.node, self.pooled, self.norms[1:]):
            h = torch.relu(norm(node(h) + pool(pooled).unsqueeze(1)))
            pooled = masked_max(h, mask, dim=1)
        return pooled


class GlobalGraph(nn.Module):
    """One layer of single-head self-attention over polylines; padded keys get exactly zero weight."""

    def __init__(self, in_features: int, hidden: int):
        super().__init__()
        self.query = nn.Linear(in_features, hidden)
        self.key = nn.Linear(in_features, hidden)
        self.value = nn.Linear(in_features, hidden)
        self.scale = 1.0 / math.sqrt(hidden)

    def forward(self, polylines: torch.Tensor, mask: torch.Tensor, return_weights: bool = False):
        """:param polylines: (B, P, D); :param mask: (B, P) valid polylines; :return: (B, P, hidden)"""
        scores = torch.einsum("bqd,bkd->bqk", self.query(polylines), self.key(polylines)) * self.scale
        scores = scores.masked_fill(~mask.unsqueeze(1), float("-inf"))
        weights = torch.softmax(scores, dim=-1)  # every sample has a valid polyline 0, so no row is all -inf
        out = weights @ self.value(polylines)
        return (out, weights) if return_weights else out


class VectorNet(nn.Module):
    """Context feature of the agent whose polyline is row 0 of each sample."""

    def __init__(self, in_features: int, hidden: int = 64, subgraph_layers: int = 3):
        super().__init__()
        self.subgraph = SubGraph(in_features, hidden, subgraph_layers)
        self.global_graph = GlobalGraph(self.subgraph.out_features, hidden)
        self.skip = nn.Linear(self.subgraph.out_features, hidden)
        self.norm = nn.LayerNorm(hidden)

    def forward(self, vectors: torch.Tensor, vector_mask: torch.Tensor) -> torch.Tensor:
        """:param vectors: (B, P, V, F); :param vector_mask: (B, P, V); :return: (B, hidden) context x of the predicted agent"""
        polyline_mask = vector_mask.any(dim=2)
        # Encode only real polylines; padding rows stay zero and are masked out of attention.
        polylines = vectors.new_zeros(*polyline_mask.shape, self.subgraph.out_features)
        polylines[polyline_mask] = self.subgraph(vectors[polyline_mask], vector_mask[polyline_mask])
        mixed = self.global_graph(polylines, polyline_mask)
        # Residual from the agent's own polyline: attention alone can wash out its own history.
        return self.norm(mixed[:, 0] + self.skip(polylines[:, 0]))
