"""Scene -> VectorNet polylines and target candidates, in the frame of the agent being predicted.

Numpy only. The agent frame has its origin at the agent's current position and its x axis along
the agent's heading. Every vector is ``[p_start, p_end, features]`` (paper, Implementation
Details); the polyline id ``id_p`` is the vector's row in the padded polyline tensor rather than an
input feature, since an arbitrary index carries no information a network could use.

Vector features (``NUM_FEATURES`` = 13), positions in units of ``position_scale``:
``0-3`` start and end point, ``4-5`` velocity (agents), ``6-7`` cos/sin of the heading (agents) or
of the vector's direction (lanes), ``8`` time relative to now in [-1, 0] (agents), ``9`` is-lane,
``10`` is-agent, ``11`` is-the-predicted-agent, ``12`` lane width / 4 m.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from predictor.config import TNTConfig
from tnt_plan.scene import Lane, Scene, arc_length

NUM_FEATURES = 13


def rotation(heading: float) -> np.ndarray:
    """World -> agent frame rotation: ``local = (world - origin) @ rotation(h).T``."""
    c, s = np.cos(heading), np.sin(heading)
    return np.array([[c, s], [-s, c]])


def to_agent_frame(points: np.ndarray, origin: np.ndarray, heading: float) -> np.ndarray:
    return (np.asarray(points) - origin) @ rotation(heading).T


def to_world_frame(points: np.ndarray, origin: np.ndarray, heading: float) -> np.ndarray:
    return np.asarray(points) @ rotation(heading) + origin


@dataclass
class Samples:
    """Features of S (scene, agent) samples, stored ragged: sample i owns a slice of polylines and candidates."""

    polylines: np.ndarray  # (N, V, F): for each sample, its predicted agent first, then other agents, then lanes
    vector_mask: np.ndarray  # (N, V) bool
    polyline_offsets: np.ndarray  # (S + 1,)
    candidates: np.ndarray  # (Nc, 2) agent frame, metres
    candidate_offsets: np.ndarray  # (S + 1,)
    origins: np.ndarray  # (S, 2) world position of each predicted agent
    headings: np.ndarray  # (S,)
    velocities: np.ndarray  # (S, 2) agent-frame velocity now, for the constant-velocity reference

    def __len__(self) -> int:
        return len(self.origins)

    @staticmethod
    def concatenate(parts: list[Samples]) -> Samples:
        if not parts:
            raise ValueError("no samples to concatenate")

        def offsets(name: str) -> np.ndarray:
            sizes = np.concatenate([np.diff(getattr(p, name)) for p in parts])
            return np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)

        return Samples(
            polylines=np.concatenate([p.polylines for p in parts]),
            vector_mask=np.concatenate([p.vector_mask for p in parts]),
            polyline_offsets=offsets("polyline_offsets"),
            candidates=np.concatenate([p.candidates for p in parts]),
            candidate_offsets=offsets("candidate_offsets"),
            origins=np.concatenate([p.origins for p in parts]),
            headings=np.concatenate([p.headings for p in parts]),
            velocities=np.concatenate([p.velocities for p in parts]),
        )

    def pad(self, indices: np.ndarray) -> dict[str, np.ndarray]:
        """Padded arrays for the samples ``indices``: a batch, with masks, ready for the network."""
        indices = np.asarray(indices)
        p_lo, p_hi = self.polyline_offsets[indices], self.polyline_offsets[indices + 1]
        c_lo, c_hi = self.candidate_offsets[indices], self.candidate_offsets[indices + 1]
        num_p, num_c = int((p_hi - p_lo).max()), int((c_hi - c_lo).max())
        p_index = p_lo[:, None] + np.arange(num_p)[None, :]
        p_valid = p_index < p_hi[:, None]
        c_index = c_lo[:, None] + np.arange(num_c)[None, :]
        c_valid = c_index < c_hi[:, None]
        polylines = self.polylines[np.where(p_valid, p_index, 0)].astype(np.float32)
        vector_mask = self.vector_mask[np.where(p_valid, p_index, 0)] & p_valid[:, :, None]
        polylines[~vector_mask] = 0.0
        candidates = self.candidates[np.where(c_valid, c_index, 0)].astype(np.float32)
        candidates[~c_valid] = 0.0
        return dict(polylines=polylines, vector_mask=vector_mask, candidates=candidates, candidate_mask=c_valid)


def anchored_samples(lane: Lane, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Points of ``lane`` at every multiple k of ``spacing`` along the map's lane, and their k.

    Anchored to ``Lane.start`` rather than to the lane's first point, so the samples of a lane do
    not depend on where it was cut.
    """
    arc = lane.start + arc_length(lane.centerline)
    ks = np.arange(int(np.ceil(arc[0] / spacing - 1e-9)), int(np.floor(arc[-1] / spacing + 1e-9)) + 1)
    s = np.clip(ks * spacing, arc[0], arc[-1])
    points = np.stack([np.interp(s, arc, lane.centerline[:, 0]), np.interp(s, arc, lane.centerline[:, 1])], axis=1)
    return points, ks


class SceneFeaturizer:
    """Turns a Scene and the agents to predict into ``Samples``."""

    def __init__(self, config: TNTConfig):
        self.config = config
        self.vectors = max(config.history_steps + 1, config.polyline_vectors)

    def lane_segments(self, scene: Scene) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """World-frame lane polylines of ``polyline_vectors`` vectors: points (S, V+1, 2), point mask, widths.

        Points sit at multiples of ``lane_vector_length`` along the map's lane (``Lane.start``), and
        polylines break at multiples of ``polyline_vectors`` of them, so a lane cut anywhere gives
        the same vectors where it is present.
        """
        n = self.config.polyline_vectors
        points, masks, widths = [], [], []
        for lane in scene.lanes:
            line, ks = anchored_samples(lane, self.config.lane_vector_length)
            if len(line) < 2:
                continue
            for group in range(ks[0] // n, (ks[-1] - 1) // n + 1):
                slots = ks - group * n
                inside = (slots >= 0) & (slots <= n)
                padded = np.zeros((n + 1, 2))
                padded[slots[inside]] = line[inside]
                mask = np.zeros(n + 1, dtype=bool)
                mask[slots[inside]] = True
                points.append(padded)
                masks.append(mask)
                widths.append(lane.width)
        if not points:
            return np.zeros((0, n + 1, 2)), np.zeros((0, n + 1), dtype=bool), np.zeros(0)
        return np.array(points), np.array(masks), np.array(widths)

    def lane_points(self, scene: Scene) -> np.ndarray:
        """World-frame target candidate points on every lane, ``target_spacing`` apart along the map's lane."""
        if not scene.lanes:
            return np.zeros((0, 2))
        return np.concatenate([anchored_samples(lane, self.config.target_spacing)[0] for lane in scene.lanes])

    def grid(self, velocity: np.ndarray) -> np.ndarray:
        """Agent-frame grid cell centres, around the agent or its constant-velocity endpoint."""
        c = self.config
        half = c.grid_size / 2
        axis = np.arange(-half + c.grid_cell / 2, half, c.grid_cell)
        gx, gy = np.meshgrid(axis, axis, indexing="ij")
        cells = np.stack([gx.ravel(), gy.ravel()], axis=1)
        if c.grid_centre == "constant_velocity":
            cells = cells + velocity * c.future_steps * c.dt
        return cells

    def __call__(self, scene: Scene, agent_ids) -> Samples:
        c = self.config
        if scene.history_steps != c.history_steps:
            raise ValueError(f"scene has {scene.history_steps} history steps, the model expects {c.history_steps}")
        if abs(scene.dt - c.dt) > 1e-6:
            raise ValueError(f"scene dt is {scene.dt}, the model expects {c.dt}")
        rows = [scene.index_of(agent) for agent in agent_ids]
        if not rows:
            raise ValueError("no agents to predict")
        for agent, row in zip(agent_ids, rows):
            if not scene.covers(scene.history[row, -1, :2], c.lane_range):
                centre, radius = scene.lane_region
                raise ValueError(
                    f"agent {agent}: the scene's lanes are complete within {radius:.0f} m of {np.round(centre, 1).tolist()}, "
                    f"which does not hold the {c.lane_range:.0f} m around the agent that TNT reads; cut the scene around "
                    f"it (SceneRecorder covers every vehicle it holds)"
                )
        seg_points, seg_mask, seg_width = self.lane_segments(scene)
        world_candidates = self.lane_points(scene) if c.target_mode == "lane" else np.zeros((0, 2))
        current = scene.history[:, -1]
        parts = []
        for row in rows:
            origin, heading = current[row, :2], float(current[row, 4])
            rot = rotation(heading)
            velocity = current[row, 2:4] @ rot.T
            agent_polylines, agent_mask = self._agents(scene, row, origin, heading, rot)
            lane_polylines, lane_mask = self._lanes(seg_points, seg_mask, seg_width, origin, rot)
            polylines = np.concatenate([agent_polylines, lane_polylines])
            candidates = self._candidates(world_candidates, origin, rot, velocity)
            parts.append(
                Samples(
                    polylines=polylines.astype(np.float32),
                    vector_mask=np.concatenate([agent_mask, lane_mask]),
                    polyline_offsets=np.array([0, len(polylines)]),
                    candidates=candidates.astype(np.float32),
                    candidate_offsets=np.array([0, len(candidates)]),
                    origins=origin[None].copy(),
                    headings=np.array([heading]),
                    velocities=velocity[None],
                )
            )
        return Samples.concatenate(parts)

    def _agents(self, scene: Scene, row: int, origin: np.ndarray, heading: float, rot: np.ndarray):
        c = self.config
        current = scene.history[:, -1, :2]
        near = np.linalg.norm(current - origin, axis=1) <= c.agent_range
        near[row] = True
        order = [row] + [r for r in np.argsort(np.linalg.norm(current - origin, axis=1)) if near[r] and r != row]
        history = scene.history[order]
        valid = scene.valid[order]
        points = (history[:, :, :2] - origin) @ rot.T / c.position_scale  # (A, H+1, 2)
        velocity = history[:, :, 2:4] @ rot.T / c.speed_scale
        relative_heading = history[:, :, 4] - heading
        steps = c.history_steps + 1
        # Vector t runs from point t-1 to point t; where t-1 is unobserved it starts at t (zero length),
        # so an agent seen only now still has one valid vector.
        start = np.concatenate([points[:, :1], points[:, :-1]], axis=1)
        start_valid = np.concatenate([np.zeros((len(order), 1), dtype=bool), valid[:, :-1]], axis=1)
        start = np.where(start_valid[:, :, None], start, points)
        features = np.zeros((len(order), self.vectors, NUM_FEATURES))
        features[:, :steps, 0:2] = start
        features[:, :steps, 2:4] = points
        features[:, :steps, 4:6] = velocity
        features[:, :steps, 6] = np.cos(relative_heading)
        features[:, :steps, 7] = np.sin(relative_heading)
        features[:, :steps, 8] = (np.arange(steps) - c.history_steps) / max(c.history_steps, 1)
        features[:, :steps, 10] = 1.0
        features[0, :steps, 11] = 1.0
        mask = np.zeros((len(order), self.vectors), dtype=bool)
        mask[:, :steps] = valid
        features[~mask] = 0.0
        return features, mask

    def _lanes(self, seg_points, seg_mask, seg_width, origin, rot):
        c = self.config
        local = (seg_points - origin) @ rot.T
        # Only points within lane_range count, as in a training window cut at that distance.
        seg_mask = seg_mask & (np.linalg.norm(local, axis=2) <= c.lane_range)
        ahead = np.where(seg_mask, local[:, :, 0], -np.inf).max(axis=1)
        keep = (seg_mask[:, 1:] & seg_mask[:, :-1]).any(axis=1) & (ahead >= -c.lane_behind)
        local, mask, width = local[keep] / c.position_scale, seg_mask[keep], seg_width[keep]
        vector_mask = mask[:, 1:] & mask[:, :-1]
        start, end = local[:, :-1], local[:, 1:]
        direction = end - start
        norm = np.maximum(np.linalg.norm(direction, axis=2, keepdims=True), 1e-9)
        n = c.polyline_vectors
        features = np.zeros((len(local), self.vectors, NUM_FEATURES))
        features[:, :n, 0:2] = start
        features[:, :n, 2:4] = end
        features[:, :n, 6:8] = direction / norm
        features[:, :n, 9] = 1.0
        features[:, :n, 12] = width[:, None] / 4.0
        full_mask = np.zeros((len(local), self.vectors), dtype=bool)
        full_mask[:, :n] = vector_mask
        features[~full_mask] = 0.0
        return features, full_mask

    def _candidates(self, world_points, origin, rot, velocity):
        c = self.config
        if len(world_points):
            local = (world_points - origin) @ rot.T
            keep = (np.linalg.norm(local, axis=1) <= c.lane_range) & (local[:, 0] >= -c.candidate_behind)
            local = local[keep]
            if len(local) > c.max_candidates:
                local = local[:: int(np.ceil(len(local) / c.max_candidates))]
            if len(local) >= c.num_modes:
                return local
        return self.grid(velocity)  # no lane near (or fewer points than K): the documented fallback
