"""VectorNet (Gao et al., CVPR 2020): polyline subgraphs, then one global attention layer; the paper's agent-centric encoder."""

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
    """One layer of single-head attention from each sample's first polyline (the predicted agent) to all of its polylines.

    VectorNet's global graph is self-attention over every polyline, but TNT reads only the predicted
    agent's output, and with one layer that row depends on no other row's output: attending from
    it alone is the same function, P times cheaper. Padded keys get exactly zero weight.
    """

    def __init__(self, in_features: int, hidden: int):
        super().__init__()
        self.query = nn.Linear(in_features, hidden)
        self.key = nn.Linear(in_features, hidden)
        self.value = nn.Linear(in_features, hidden)
        self.scale = 1.0 / math.sqrt(hidden)

    def forward(self, polylines: torch.Tensor, mask: torch.Tensor, return_weights: bool = False):
        """:param polylines: (B, P, D); :param mask: (B, P) valid polylines, row 0 valid; :return: (B, hidden)"""
        scores = torch.einsum("bd,bkd->bk", self.query(polylines[:, 0]), self.key(polylines)) * self.scale
        weights = torch.softmax(scores.masked_fill(~mask, float("-inf")), dim=-1)
        out = torch.einsum("bk,bkd->bd", weights, self.value(polylines))
        return (out, weights) if return_weights else out


def gather_context(polylines: torch.Tensor, context: torch.Tensor, context_mask: torch.Tensor) -> torch.Tensor:
    """Polyline features (N, D) -> each sample's context (B, P, D), zero on padding."""
    return polylines[context] * context_mask.unsqueeze(-1)


class VectorNet(nn.Module):
    """The paper's agent-centric encoder: context feature of each sample's predicted agent, all polylines in its frame."""

    def __init__(self, in_features: int, hidden: int = 64, subgraph_layers: int = 3):
        super().__init__()
        self.subgraph = SubGraph(in_features, hidden, subgraph_layers)
        self.global_graph = GlobalGraph(self.subgraph.out_features, hidden)
        self.skip = nn.Linear(self.subgraph.out_features, hidden)
        self.norm = nn.LayerNorm(hidden)

    def forward(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """:param batch: ``Samples.pad``'s polylines (N, V, F), vector_mask (N, V), context and context_mask (B, P); :return: (B, hidden)"""
        tokens = gather_context(self.subgraph(batch["polylines"], batch["vector_mask"]), batch["context"], batch["context_mask"])
        mixed = self.global_graph(tokens, batch["context_mask"])
        # Residual from the agent's own polyline: attention alone can wash out its own history.
        return self.norm(mixed + self.skip(tokens[:, 0]))
