"""Scene-centric VectorNet: each polyline encoded once in its own frame, related to each agent by relative pose.

The paper's encoder (``VectorNet``) redraws the whole road in every predicted agent's frame and
encodes it again, so its cost grows with agents x polylines x vectors. Here the subgraph runs once
per polyline of the scene, in the polyline's own frame (``features.py``), which makes its feature
independent of who looks at it. Each agent then sees a polyline as that feature fused with where
the polyline's frame sits in the agent's frame (HiVT, Zhou et al. 2022; HPTR, Zhang et al. 2023),
and attends over its context as VectorNet's global graph does. Only the fusion and the attention
are per agent, both O(context) and no longer O(context x vectors).
"""

from __future__ import annotations

import torch
from torch import nn

from predictor.models.vectornet import GlobalGraph, SubGraph, gather_context

POSE_FEATURES = 4  # x, y, cos, sin of the polyline frame in the agent frame


class SceneEncoder(nn.Module):
    def __init__(self, in_features: int, hidden: int = 64, subgraph_layers: int = 3):
        super().__init__()
        self.subgraph = SubGraph(in_features, hidden, subgraph_layers)
        self.pose = nn.Sequential(nn.Linear(POSE_FEATURES, hidden), nn.LayerNorm(hidden), nn.ReLU(), nn.Linear(hidden, hidden))
        # fuse([polyline, pose]) with its first Linear split in two: the polyline half runs once per polyline
        self.fuse_polyline = nn.Linear(hidden, hidden)
        self.fuse_pose = nn.Linear(hidden, hidden, bias=False)
        self.fuse = nn.Sequential(nn.LayerNorm(hidden), nn.ReLU(), nn.Linear(hidden, hidden))
        self.global_graph = GlobalGraph(hidden, hidden)
        self.skip = nn.Linear(hidden, hidden)
        self.norm = nn.LayerNorm(hidden)

    def forward(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """:param batch: ``Samples.pad``'s arrays (polylines in their own frames, poses); :return: (B, hidden) per predicted agent"""
        mask = batch["context_mask"]
        polylines = self.fuse_polyline(self.subgraph(batch["polylines"], batch["vector_mask"]))
        tokens = self.fuse(gather_context(polylines, batch["context"], mask) + self.fuse_pose(self.pose(batch["poses"])))
        mixed = self.global_graph(tokens, mask)
        return self.norm(mixed + self.skip(tokens[:, 0]))
