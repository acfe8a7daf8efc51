"""Scene -> VectorNet polylines, their relation to each predicted agent, and target candidates.

Numpy only. Every agent frame has its origin at the agent's current position and its x axis along
the agent's heading. Every vector is ``[p_start, p_end, features]`` (paper, Implementation
Details); the polyline id ``id_p`` is the vector's row in the padded polyline tensor rather than an
input feature, since an arbitrary index carries no information a network could use.

Two encoders read these features (``TNTConfig.encoder``):

- ``"agent"``, the paper's: every context polyline is expressed in the predicted agent's frame, so
  a scene with S agents to predict holds S copies of its road, each encoded on its own.
- ``"scene"``: every polyline is expressed once in its own frame (an agent's at its current pose,
  a lane segment's at its first point, along its chord), and ``poses`` says where that frame sits
  in each predicted agent's frame (HiVT, HPTR). The road is encoded once per scene, whatever S is.

Vector features (``NUM_FEATURES`` = 13), positions in units of ``position_scale``:
``0-3`` start and end point, ``4-5`` velocity (agents), ``6-7`` cos/sin of the heading (agents) or
of the vector's direction (lanes), ``8`` time relative to now in [-1, 0] (agents), ``9`` is-lane,
``10`` is-agent, ``11`` is-the-predicted-agent (``"agent"`` only: in ``"scene"`` a polyline is shared
by every sample, and the predicted agent is the first of its context instead), ``12`` lane width / 4 m.

**Context.** A lane segment is in an agent's context when any of its points is within
``lane_range`` of the agent (and it is not wholly ``lane_behind`` behind), and then it is used
whole. So the scene must hold every lane point within ``TNTConfig.scene_radius`` (``lane_range``
plus the longest segment) of each agent predicted: then a segment is the same in any scene that
holds the agent, however it was cut (``Scene.lane_region``; the featurizer refuses agents outside).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from predictor.branches import NO_PATH, RoadGraph, candidate_paths
from predictor.config import TNTConfig
from tnt_plan.scene import Lane, Scene, arc_length

NUM_FEATURES = 13


def rotation(heading: float) -> np.ndarray:
    """World -> agent frame rotation: ``local = (world - origin) @ rotation(h).T``."""
    return rotations(np.asarray(heading, dtype=float))


def rotations(headings: np.ndarray) -> np.ndarray:
    """``rotation`` of every heading: (..., 2, 2)."""
    c, s = np.cos(headings), np.sin(headings)
    return np.stack([np.stack([c, s], axis=-1), np.stack([-s, c], axis=-1)], axis=-2)


def to_agent_frame(points: np.ndarray, origin: np.ndarray, heading: float) -> np.ndarray:
    return (np.asarray(points) - origin) @ rotation(heading).T


def to_world_frame(points: np.ndarray, origin: np.ndarray, heading: float) -> np.ndarray:
    return to_world_frames(np.asarray(points, dtype=float)[None], np.asarray(origin, dtype=float)[None], np.array([heading], dtype=float))[0]


def to_world_frames(points: np.ndarray, origins: np.ndarray, headings: np.ndarray) -> np.ndarray:
    """``to_world_frame`` of each sample: points (S, ..., 2) from the frames (origins (S, 2), headings (S,))."""
    points = np.asarray(points)
    shape = (len(points),) + (1,) * (points.ndim - 2)
    c, s = np.cos(headings).reshape(shape), np.sin(headings).reshape(shape)
    x, y = points[..., 0], points[..., 1]
    return np.stack([c * x - s * y + origins[:, 0].reshape(shape), s * x + c * y + origins[:, 1].reshape(shape)], axis=-1)


# Float64 elements per (agents x points) block of the range tests: 64 KiB, so the temporaries stay in cache and
# below malloc's mmap threshold (128 KiB). Whole (S, P) arrays of ~1 MB were fresh pages each call, several times slower.
BLOCK_ELEMENTS = 8192


def agent_blocks(agents: int, points: int) -> list[slice]:
    """Slices of the S agents, each block's (agents x points) floats within ``BLOCK_ELEMENTS``."""
    size = max(1, BLOCK_ELEMENTS // max(points, 1))
    return [slice(start, min(start + size, agents)) for start in range(0, agents, size)]


def _offsets(points: np.ndarray, origins: np.ndarray, rot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Squared distance and agent-frame x of world points (P, 2) from each frame (origins (S, 2), rot (S, 2, 2)): (S, P) each;
    cheaper than ``_local`` where most points are only tested and dropped. Call it per ``agent_blocks``."""
    dx = points[:, 0].copy()[None, :] - origins[:, 0, None]
    dy = points[:, 1].copy()[None, :] - origins[:, 1, None]
    ahead = rot[:, 0, 0, None] * dx
    ahead += rot[:, 0, 1, None] * dy
    dx *= dx
    dy *= dy
    dx += dy
    return dx, ahead


def _local(points: np.ndarray, origin: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """Points (..., P, 2) in the frames (origin (..., 2), rot (..., 2, 2)) broadcast over the leading axes."""
    d = points - origin[..., None, :]
    # Written out: numpy's matmul over many 2 x 2 blocks is several times slower.
    x = rot[..., 0, 0, None] * d[..., 0] + rot[..., 0, 1, None] * d[..., 1]
    y = rot[..., 1, 0, None] * d[..., 0] + rot[..., 1, 1, None] * d[..., 1]
    return np.stack([x, y], axis=-1)


@dataclass
class Samples:
    """Features of S (scene, agent) samples. Sample i's context is ``context[context_offsets[i]:context_offsets[i + 1]]``,
    rows of ``polylines`` (shared between samples of one scene for the ``"scene"`` encoder), its predicted agent first."""

    polylines: np.ndarray  # (N, V, F)
    vector_mask: np.ndarray  # (N, V) bool
    context: np.ndarray  # (E,) rows of polylines
    context_offsets: np.ndarray  # (S + 1,)
    poses: np.ndarray  # (E, 4) each context polyline's frame in the sample agent's frame: x, y / position_scale, cos, sin; zero for "agent"
    candidates: np.ndarray  # (Nc, 2) agent frame, metres
    candidate_directions: np.ndarray  # (Nc, 2) agent frame unit vector of the candidate's lane there; zero for a grid cell
    candidate_paths: np.ndarray  # (Nc,) int64, the candidate's path in the agent's road tree (predictor.branches), 0 for none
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

        shift = np.cumsum([0] + [len(p.polylines) for p in parts[:-1]])
        return Samples(
            polylines=np.concatenate([p.polylines for p in parts]),
            vector_mask=np.concatenate([p.vector_mask for p in parts]),
            context=np.concatenate([p.context + s for p, s in zip(parts, shift)]).astype(np.int64),
            context_offsets=offsets("context_offsets"),
            poses=np.concatenate([p.poses for p in parts]),
            candidates=np.concatenate([p.candidates for p in parts]),
            candidate_directions=np.concatenate([p.candidate_directions for p in parts]),
            candidate_paths=np.concatenate([p.candidate_paths for p in parts]),
            candidate_offsets=offsets("candidate_offsets"),
            origins=np.concatenate([p.origins for p in parts]),
            headings=np.concatenate([p.headings for p in parts]),
            velocities=np.concatenate([p.velocities for p in parts]),
        )

    def pad(self, indices: np.ndarray) -> dict[str, np.ndarray]:
        """Padded arrays for the samples ``indices``: a batch, with masks, ready for the network.

        ``polylines`` holds each polyline the batch uses once; ``context`` (B, P) indexes it.
        """
        indices = np.asarray(indices)
        e_lo, e_hi = self.context_offsets[indices], self.context_offsets[indices + 1]
        c_lo, c_hi = self.candidate_offsets[indices], self.candidate_offsets[indices + 1]
        num_e, num_c = int((e_hi - e_lo).max()), int((c_hi - c_lo).max())
        e_index = e_lo[:, None] + np.arange(num_e)[None, :]
        e_valid = e_index < e_hi[:, None]
        e_index = np.where(e_valid, e_index, e_lo[:, None])
        rows, context = np.unique(self.context[e_index], return_inverse=True)
        poses = self.poses[e_index].astype(np.float32)
        poses[~e_valid] = 0.0
        c_index = c_lo[:, None] + np.arange(num_c)[None, :]
        c_valid = c_index < c_hi[:, None]
        c_rows = np.where(c_valid, c_index, 0)
        candidates = self.candidates[c_rows].astype(np.float32)
        candidates[~c_valid] = 0.0
        directions = self.candidate_directions[c_rows].astype(np.float32)
        directions[~c_valid] = 0.0
        paths = np.where(c_valid, self.candidate_paths[c_rows], NO_PATH)
        return dict(
            polylines=self.polylines[rows].astype(np.float32),
            vector_mask=self.vector_mask[rows],
            context=context.reshape(e_index.shape).astype(np.int64),
            context_mask=e_valid,
            poses=poses,
            candidates=candidates,
            candidate_directions=directions,
            candidate_mask=c_valid,
            candidate_paths=paths,
            speeds=np.linalg.norm(self.velocities[indices], axis=1).astype(np.float32),
        )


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


def lane_directions(lane: Lane, ks: np.ndarray, spacing: float) -> np.ndarray:
    """Unit direction (K, 2) of ``lane``'s centerline at its ``anchored_samples`` ``ks``: that of the segment each lies on
    (zero where the lane has no segment of non-zero length)."""
    arc = lane.start + arc_length(lane.centerline)
    steps = np.diff(lane.centerline, axis=0)
    lengths = np.linalg.norm(steps, axis=1)
    if not len(steps) or lengths.max() <= 0:
        return np.zeros((len(ks), 2))
    keep = lengths > 0  # a repeated point has no direction; the segments either side of it do
    arc_start, steps, lengths = arc[:-1][keep], steps[keep], lengths[keep]
    segment = np.clip(np.searchsorted(arc_start, ks * spacing, side="right") - 1, 0, len(steps) - 1)
    return steps[segment] / lengths[segment, None]


@dataclass
class _Road:
    """What a scene's lanes give, in the world frame; the same for every agent, so computed once."""

    points: np.ndarray  # (L, n+1, 2) lane segment points
    mask: np.ndarray  # (L, n+1)
    widths: np.ndarray  # (L,)
    candidates: np.ndarray  # (Nc, 2) lane points target_spacing apart
    candidate_directions: np.ndarray  # (Nc, 2) the lane's unit direction at each
    candidate_lanes: np.ndarray  # (Nc,) the scene lane of each
    graph: RoadGraph | None  # the roads of the scene's lanes (None: their ids name no nodes)


class SceneFeaturizer:
    """Turns a Scene and the agents to predict into ``Samples``, all agents in one vectorised pass.

    The road's part (lane segments, lane candidates) is kept for the last lanes seen: ``SceneRecorder``
    passes the same lanes step after step (whole sampled chunks) until a chunk enters or leaves.
    """

    def __init__(self, config: TNTConfig):
        self.config = config
        self.vectors = max(config.history_steps + 1, config.polyline_vectors)
        self._road: tuple[tuple, _Road] | None = None  # (key, road), one attribute so a reader never sees a torn pair

    def road(self, scene: Scene) -> _Road:
        key = tuple((lane.id, lane.start, lane.width, lane.centerline.shape, lane.centerline.tobytes()) for lane in scene.lanes)
        cached = self._road
        if cached is not None and cached[0] == key:
            return cached[1]
        points, mask, widths = self.lane_segments(scene)
        if self.config.target_mode == "lane":
            candidates, directions, lanes = self.lane_points(scene)
        else:
            candidates, directions, lanes = np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, dtype=np.int64)
        graph = RoadGraph.from_lane_ids([lane.id for lane in scene.lanes])
        road = _Road(points, mask, widths, candidates, directions, lanes, graph)
        self._road = (key, road)
        return road

    def lane_segments(self, scene: Scene) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """World-frame lane polylines of ``polyline_vectors`` vectors: points (L, V+1, 2), point mask, widths.

        Points sit at multiples of ``lane_vector_length`` along the map's lane (``Lane.start``), and
        polylines break at multiples of ``polyline_vectors`` of them, so a lane cut anywhere gives
        the same vectors where it is present. A segment with fewer than two points is left out.
        """
        n = self.config.polyline_vectors
        points, masks, widths = [], [], []
        for lane in scene.lanes:
            line, ks = anchored_samples(lane, self.config.lane_vector_length)
            if len(line) < 2:
                continue
            groups = np.arange(ks[0] // n, (ks[-1] - 1) // n + 1)
            slots = ks[None, :] - groups[:, None] * n  # (G, K)
            inside = (slots >= 0) & (slots <= n)
            g, k = np.nonzero(inside)
            padded = np.zeros((len(groups), n + 1, 2))
            padded[g, slots[g, k]] = line[k]
            mask = np.zeros((len(groups), n + 1), dtype=bool)
            mask[g, slots[g, k]] = True
            keep = mask.sum(axis=1) >= 2
            points.append(padded[keep])
            masks.append(mask[keep])
            widths.append(np.full(int(keep.sum()), lane.width))
        if not points:
            return np.zeros((0, n + 1, 2)), np.zeros((0, n + 1), dtype=bool), np.zeros(0)
        return np.concatenate(points), np.concatenate(masks), np.concatenate(widths)

    def lane_points(self, scene: Scene) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """World-frame target candidate points on every lane, ``target_spacing`` apart along the map's lane, the
        lane's unit direction at each, and the number of its lane in ``scene.lanes``."""
        if not scene.lanes:
            return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, dtype=np.int64)
        points, directions, numbers = [], [], []
        for number, lane in enumerate(scene.lanes):
            samples, ks = anchored_samples(lane, self.config.target_spacing)
            points.append(samples)
            directions.append(lane_directions(lane, ks, self.config.target_spacing))
            numbers.append(np.full(len(samples), number, dtype=np.int64))
        return np.concatenate(points), np.concatenate(directions), np.concatenate(numbers)

    def grid(self, velocity: np.ndarray) -> np.ndarray:
        """Agent-frame grid cell centres, around the agent or its constant-velocity endpoint."""
        c = self.config
        half = c.grid_size / 2
        axis = np.arange(-half + c.grid_cell / 2, half, c.grid_cell)
        gx, gy = np.meshgrid(axis, axis, indexing="ij")
        cells = np.stack([gx.ravel(), gy.ravel()], axis=1)
        if c.grid_centre == "constant_velocity":
            cells = cells + velocity * c.horizon
        return cells

    def __call__(self, scene: Scene, agent_ids) -> Samples:
        c = self.config
        if scene.history_steps != c.history_steps:
            raise ValueError(f"scene has {scene.history_steps} history steps, the model expects {c.history_steps}")
        if abs(scene.dt - c.dt) > 1e-6:
            raise ValueError(f"scene dt is {scene.dt}, the model expects {c.dt}")
        rows = np.array([scene.index_of(agent) for agent in agent_ids], dtype=np.int64)
        if not len(rows):
            raise ValueError("no agents to predict")
        current = scene.history[:, -1]
        for agent, row in zip(agent_ids, rows):
            if not scene.covers(current[row, :2], c.scene_radius):
                centre, radius = scene.lane_region
                raise ValueError(
                    f"agent {agent}: the scene's lanes are complete within {radius:.0f} m of {np.round(centre, 1).tolist()}, "
                    f"which does not hold the {c.scene_radius:.0f} m around the agent that TNT reads (TNTConfig.scene_radius); "
                    f"cut the scene around it (SceneRecorder covers every vehicle it holds)"
                )
        road = self.road(scene)
        origins, headings = current[rows, :2], current[rows, 4]
        rot = rotations(headings)  # (S, 2, 2)
        velocities = np.einsum("sij,sj->si", rot, current[rows, 2:4])

        # Context: the predicted agent, other agents within agent_range (nearest first), lane segments.
        distance = np.linalg.norm(current[None, :, :2] - origins[:, None], axis=2)  # (S, A)
        agent_near = distance <= c.agent_range
        lane_near = np.zeros((len(rows), len(road.mask)), dtype=bool)  # (S, L): a point within lane_range, one ahead enough
        lane_points = road.points.reshape(-1, 2)
        for block in agent_blocks(len(rows), len(lane_points)):
            squared, ahead = _offsets(lane_points, origins[block], rot[block])
            squared, ahead = squared.reshape(len(squared), *road.mask.shape), ahead.reshape(len(ahead), *road.mask.shape)
            near = (road.mask[None] & (squared <= c.lane_range**2)).any(axis=2)
            lane_near[block] = near & (np.where(road.mask[None], ahead, -np.inf).max(axis=2) >= -c.lane_behind)
        contexts = []
        for s, row in enumerate(rows):
            others = [r for r in np.argsort(distance[s], kind="stable") if agent_near[s, r] and r != row]
            contexts.append((np.array([row, *others], dtype=np.int64), np.flatnonzero(lane_near[s])))

        if c.encoder == "scene":
            polylines, vector_mask, context, poses = self._shared(scene, road, contexts, origins, headings, rot)
        else:
            polylines, vector_mask, context, poses = self._per_agent(scene, road, contexts, origins, headings, rot)
        sizes = [len(a) + len(lanes) for a, lanes in contexts]
        candidates, directions, paths = self._candidates(road, origins, rot, velocities)
        return Samples(
            polylines=polylines.astype(np.float32),
            vector_mask=vector_mask,
            context=context,
            context_offsets=np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64),
            poses=poses.astype(np.float32),
            candidates=np.concatenate(candidates).astype(np.float32),
            candidate_directions=np.concatenate(directions).astype(np.float32),
            candidate_paths=np.concatenate(paths).astype(np.int64),
            candidate_offsets=np.concatenate([[0], np.cumsum([len(x) for x in candidates])]).astype(np.int64),
            origins=origins.copy(),
            headings=headings.copy(),
            velocities=velocities,
        )

    def _shared(self, scene, road, contexts, origins, headings, rot):
        """Each agent and lane segment some sample reads, once, in its own frame; poses relate them to each predicted agent."""
        c = self.config
        current = scene.history[:, -1]
        first = road.mask.argmax(axis=1)
        last = road.mask.shape[1] - 1 - road.mask[:, ::-1].argmax(axis=1)
        index = np.arange(len(road.points))
        lane_origin = road.points[index, first]
        chord = road.points[index, last] - lane_origin
        lane_heading = np.arctan2(chord[:, 1], chord[:, 0])
        frame_origin = np.concatenate([current[:, :2], lane_origin])
        frame_heading = np.concatenate([current[:, 4], lane_heading])
        members = [np.concatenate([agent_rows, scene.num_agents + lane_rows]) for agent_rows, lane_rows in contexts]
        poses = []
        for s, rows in enumerate(members):
            position = (frame_origin[rows] - origins[s]) @ rot[s].T / c.position_scale
            angle = frame_heading[rows] - headings[s]
            poses.append(np.concatenate([position, np.cos(angle)[:, None], np.sin(angle)[:, None]], axis=1))
        # Only the polylines some sample reads are featurised (a training window predicts one agent of many);
        # ``used`` is sorted, so its agents come first, then its lane segments.
        used, context = np.unique(np.concatenate(members), return_inverse=True)
        agent_rows, lane_rows = used[used < scene.num_agents], used[used >= scene.num_agents] - scene.num_agents
        agents, agent_mask = self._agent_vectors(scene.history[agent_rows], scene.valid[agent_rows], current[agent_rows, :2], current[agent_rows, 4])
        lanes, lane_mask = self._lane_vectors(
            road.points[lane_rows], road.mask[lane_rows], road.widths[lane_rows], lane_origin[lane_rows], rotations(lane_heading[lane_rows])
        )
        polylines = np.concatenate([agents, lanes])
        vector_mask = np.concatenate([agent_mask, lane_mask])
        return polylines, vector_mask, context.astype(np.int64), np.concatenate(poses)

    def _per_agent(self, scene, road, contexts, origins, headings, rot):
        """The paper's: every sample's own copy of its context, in its predicted agent's frame."""
        polylines, masks = [], []
        for s, (agent_rows, lane_rows) in enumerate(contexts):
            agents, agent_mask = self._agent_vectors(scene.history[agent_rows], scene.valid[agent_rows], origins[s], headings[s])
            agents[0, : self.config.history_steps + 1, 11] = 1.0
            agents[0][~agent_mask[0]] = 0.0
            lanes, lane_mask = self._lane_vectors(road.points[lane_rows], road.mask[lane_rows], road.widths[lane_rows], origins[s], rot[s])
            polylines += [agents, lanes]
            masks += [agent_mask, lane_mask]
        polylines, vector_mask = np.concatenate(polylines), np.concatenate(masks)
        return polylines, vector_mask, np.arange(len(polylines), dtype=np.int64), np.zeros((len(polylines), 4))

    def _agent_vectors(self, history, valid, origin, heading):
        """Agent polylines (A, V, F) and masks, ``history`` (A, H+1, 5) in the frame(s) (origin (..., 2), heading (...))."""
        c = self.config
        rot = rotations(np.asarray(heading, dtype=float))
        origin = np.asarray(origin, dtype=float)
        points = _local(history[:, :, :2], origin, rot) / c.position_scale  # (A, H+1, 2)
        velocity = history[:, :, 2:4] @ np.swapaxes(rot, -1, -2) / c.speed_scale
        relative_heading = history[:, :, 4] - np.asarray(heading)[..., None]
        steps, count = c.history_steps + 1, len(history)
        # Vector t runs from point t-1 to point t; where t-1 is unobserved it starts at t (zero length),
        # so an agent seen only now still has one valid vector.
        start = np.concatenate([points[:, :1], points[:, :-1]], axis=1)
        start_valid = np.concatenate([np.zeros((count, 1), dtype=bool), valid[:, :-1]], axis=1)
        start = np.where(start_valid[:, :, None], start, points)
        features = np.zeros((count, self.vectors, NUM_FEATURES))
        features[:, :steps, 0:2] = start
        features[:, :steps, 2:4] = points
        features[:, :steps, 4:6] = velocity
        features[:, :steps, 6] = np.cos(relative_heading)
        features[:, :steps, 7] = np.sin(relative_heading)
        features[:, :steps, 8] = (np.arange(steps) - c.history_steps) / max(c.history_steps, 1)
        features[:, :steps, 10] = 1.0
        mask = np.zeros((count, self.vectors), dtype=bool)
        mask[:, :steps] = valid
        features[~mask] = 0.0
        return features, mask

    def _lane_vectors(self, points, point_mask, widths, origin, rot):
        """Lane polylines (L, V, F) and masks, ``points`` (L, n+1, 2) in the frame(s) (origin (..., 2), rot (..., 2, 2))."""
        c = self.config
        local = _local(points, origin, rot) / c.position_scale
        vector_mask = point_mask[:, 1:] & point_mask[:, :-1]
        start, end = local[:, :-1], local[:, 1:]
        direction = end - start
        norm = np.maximum(np.linalg.norm(direction, axis=2, keepdims=True), 1e-9)
        n = c.polyline_vectors
        features = np.zeros((len(local), self.vectors, NUM_FEATURES))
        features[:, :n, 0:2] = start
        features[:, :n, 2:4] = end
        features[:, :n, 6:8] = direction / norm
        features[:, :n, 9] = 1.0
        features[:, :n, 12] = widths[:, None] / 4.0
        full_mask = np.zeros((len(local), self.vectors), dtype=bool)
        full_mask[:, :n] = vector_mask
        features[~full_mask] = 0.0
        return features, full_mask

    def _candidates(self, road: _Road, origins, rot, velocities) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray]]:
        """Each agent's lane points within its reach (``TNTConfig.reach``), at most ``max_candidates``, their lane
        directions (agent frame) and paths in its road tree; else the grid, whose cells have no direction (zero) and no path."""
        c = self.config
        world_points, world_directions = road.candidates.reshape(-1, 2), road.candidate_directions.reshape(-1, 2)
        reach = np.array([c.reach(float(speed)) for speed in np.linalg.norm(velocities, axis=1)])
        keep = np.zeros((len(origins), len(world_points)), dtype=bool)
        for block in agent_blocks(len(origins), len(world_points)):
            squared, ahead = _offsets(world_points, origins[block], rot[block])
            keep[block] = (squared <= reach[block, None] ** 2) & (ahead >= -c.candidate_behind)
        points_out, directions_out, paths_out = [], [], []
        for s in range(len(origins)):
            points = _local(world_points[keep[s]], origins[s], rot[s])  # only the kept points in full
            directions = world_directions[keep[s]] @ rot[s].T
            lanes = road.candidate_lanes[keep[s]]
            if len(points) > c.max_candidates:
                step = int(np.ceil(len(points) / c.max_candidates))
                points, directions, lanes = points[::step], directions[::step], lanes[::step]
            if len(points) < c.num_modes:  # no lane near (or fewer points than K): the documented fallback
                points = self.grid(velocities[s])
                directions = np.zeros_like(points)
                paths = np.full(len(points), NO_PATH, dtype=np.int64)
            else:
                paths = candidate_paths(road.graph, lanes, points, directions)
            points_out.append(points)
            directions_out.append(directions)
            paths_out.append(paths)
        return points_out, directions_out, paths_out
