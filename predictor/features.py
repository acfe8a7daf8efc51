"""Scene -> VectorNet polylines, their relation to each predicted agent, and target candidates.

Numpy only. The frames are ``predictor.geometry``'s; the features go into ``predictor.samples.Samples``. Every agent frame has its origin at the agent's current position and its x axis along
the agent's heading. Every vector is ``[p_start, p_end, features]`` (paper, Implementation
Details); the polyline id ``id_p`` is the vector's row in the padded polyline tensor rather than an
input feature, since an arbitrary index carries no information a network could use.

Two encoders read these features (``TNTConfig.encoder``):

- ``"agent"``, the paper's: every context polyline is expressed in the predicted agent's frame, so
  a scene with S agents to predict holds S copies of its road, each encoded on its own.
- ``"scene"``: every polyline is expressed once in its own frame (an agent's at its current pose,
  a lane segment's at its first point, along its chord), and ``poses`` says where that frame sits
  in each predicted agent's frame (HiVT, HPTR). The road is encoded once per scene, whatever S is.

Vector features (``NUM_FEATURES`` = 13, columns named in ``Feature``), positions in units of ``position_scale``:
``0-3`` start and end point, ``4-5`` velocity (agents), ``6-7`` cos/sin of the heading (agents) or
of the vector's direction (lanes), ``8`` time relative to now in [-1, 0] (agents), ``9`` is-lane,
``10`` is-agent, ``11`` is-the-predicted-agent (``"agent"`` only: in ``"scene"`` a polyline is shared
by every sample, and the predicted agent is the first of its context instead), ``12`` lane width / 4 m.

**Condition** (``TNTConfig.conditioned``). One agent's intended future (``Scene.ego_plan``; in training, a
nearby agent's true future) is a polyline of its own type: an agent's, but ahead in time, ``8`` in (0, 1]
where a history's is in [-1, 0]. Its ``PLAN_VECTORS`` vectors join its positions ``PLAN_STRIDE`` steps
apart from now on, in that agent's frame; ``4-5`` is the vector's velocity and ``6-7`` its direction. It is
in the context of every sample within ``agent_range`` of that agent, but its own.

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
from predictor.geometry import columns, norms, rotations, to_frames
from predictor.point_runs import PointRuns
from predictor.samples import Samples, unique_inverse
from tnt_plan.scene import Lane, Scene, arc_length

NUM_FEATURES = 13
PLAN_STRIDE = 3  # steps between a plan polyline's points: 10 vectors of 0.3 s for a 3 s plan


def plan_vector_count(future_steps: int) -> int:
    """Vectors of a plan polyline over ``future_steps`` (the last one may span fewer than ``PLAN_STRIDE`` steps)."""
    return -(-future_steps // PLAN_STRIDE)


def plan_points(plan: np.ndarray, steps: int) -> np.ndarray:
    """(steps, 2) of a (T, 2) plan: cut to ``steps``, or carried on at its last step's velocity (a plan shorter than the
    forecast says nothing of the rest; constant velocity is the least it can mean)."""
    plan = np.asarray(plan, dtype=float)
    if len(plan) >= steps:
        return plan[:steps]
    velocity = plan[-1] - plan[-2] if len(plan) > 1 else np.zeros(2)
    return np.concatenate([plan, plan[-1] + velocity * np.arange(1, steps - len(plan) + 1)[:, None]])


def plan_in_context(polylines: np.ndarray, context: np.ndarray) -> np.ndarray:
    """(B, P) which entries of a padded batch's context (``Samples.pad``'s arrays) are plan polylines: time ahead of now."""
    return polylines[context, 0, Feature.TIME] > 0


class Feature:
    """The columns of a vector's ``NUM_FEATURES`` features (module docstring)."""

    START = slice(0, 2)  # start point
    END = slice(2, 4)  # end point
    VELOCITY = slice(4, 6)  # agents
    DIRECTION = slice(6, 8)  # cos, sin of the agent's heading or of the lane vector's direction
    COS, SIN = 6, 7
    TIME = 8  # agents: relative to now, in [-1, 0]; a plan's, in (0, 1]
    IS_LANE = 9
    IS_AGENT = 10
    IS_PREDICTED = 11  # "agent" encoder only
    WIDTH = 12  # lanes: width / 4 m


CANDIDATE_RUN = 16  # lane candidates per run (point_runs): 1 m apart, circles of about 8 m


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
    segment_runs: PointRuns  # each segment's valid points, one run per segment
    candidate_runs: PointRuns  # the candidates, CANDIDATE_RUN a run
    # "scene" encoder (None for "agent"): each segment's frame (its first point, along its chord) and its vectors there.
    frame_origins: np.ndarray | None = None  # (L, 2)
    frame_headings: np.ndarray | None = None  # (L,)
    vectors: np.ndarray | None = None  # (L, V, F) float32
    vector_mask: np.ndarray | None = None  # (L, V)


def _no_tree(graph: RoadGraph | None) -> bool:
    """Whether ``candidate_paths`` gives every candidate of ``graph``'s lanes one path without a road tree: no graph
    (no path at all), or a single road (path 1)."""
    return graph is None or len(graph.starts) == 1


class SceneFeaturizer:
    """Turns a Scene and the agents to predict into ``Samples``, all agents in one vectorised pass.

    The road's part (lane segments, lane candidates, the segments' own-frame vectors) is kept for the last lanes seen:
    ``SceneRecorder`` passes equal lanes step after step (whole sampled chunks) until a chunk enters or leaves.
    """

    def __init__(self, config: TNTConfig):
        self.config = config
        self.vectors = max(config.history_steps + 1, config.polyline_vectors)
        if config.conditioned and plan_vector_count(config.future_steps) > self.vectors:
            raise ValueError(f"a plan of {config.future_steps} steps needs {plan_vector_count(config.future_steps)} vectors; "
                             f"polylines hold {self.vectors} (raise polyline_vectors)")  # fmt: skip
        self._road: tuple[tuple, tuple, _Road] | None = None  # (lanes, key, road), one attribute so a reader never sees a torn triple

    def road(self, scene: Scene) -> _Road:
        given = tuple(scene.lanes)
        cached = self._road
        # The same lane objects are the same road (a Lane's centerline is read-only); equal lanes made anew are too.
        if cached is not None and len(cached[0]) == len(given) and all(a is b for a, b in zip(cached[0], given)):
            return cached[2]
        key = tuple((lane.id, lane.start, lane.width, lane.centerline.shape, lane.centerline.tobytes()) for lane in given)
        if cached is not None and cached[1] == key:
            self._road = (given, key, cached[2])
            return cached[2]
        points, mask, widths = self.lane_segments(scene)
        if self.config.target_mode == "lane":
            candidates, directions, lanes = self.lane_points(scene)
        else:
            candidates, directions, lanes = np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, dtype=np.int64)
        runs = np.diff(np.append(np.arange(0, len(candidates), CANDIDATE_RUN), len(candidates)))
        road = _Road(
            points, mask, widths, candidates, directions, lanes, RoadGraph.from_lane_ids([lane.id for lane in scene.lanes]),
            segment_runs=PointRuns.of(points[mask], mask.sum(axis=1)), candidate_runs=PointRuns.of(candidates, runs),
        )  # fmt: skip
        if self.config.encoder == "scene":
            index = np.arange(len(points))
            road.frame_origins = points[index, mask.argmax(axis=1)]
            chord = points[index, mask.shape[1] - 1 - mask[:, ::-1].argmax(axis=1)] - road.frame_origins
            road.frame_headings = np.arctan2(chord[:, 1], chord[:, 0])
            frames = rotations(road.frame_headings)
            vectors, road.vector_mask = self._lane_vectors(points, mask, widths, road.frame_origins, frames)
            road.vectors = vectors.astype(np.float32)
        self._road = (given, key, road)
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

    def __call__(self, scene: Scene, agent_ids, condition: tuple[int, np.ndarray] | None = None) -> Samples:
        """The samples of ``agent_ids`` in ``scene``.

        :param condition: (agent id, its (T, 2) intended world positions from the next step on), read where
            ``TNTConfig.conditioned`` (TNT passes the scene's ego and ``Scene.ego_plan``); None: no one's intent is known
        """
        c = self.config
        if scene.history_steps != c.history_steps:
            raise ValueError(f"scene has {scene.history_steps} history steps, the model expects {c.history_steps}")
        if abs(scene.dt - c.dt) > 1e-6:
            raise ValueError(f"scene dt is {scene.dt}, the model expects {c.dt}")
        wanted = np.array([int(agent) for agent in agent_ids], dtype=np.int64)
        if not len(wanted):
            raise ValueError("no agents to predict")
        match = scene.agent_ids[None, :] == wanted[:, None]
        for agent in wanted[~match.any(axis=1)]:
            scene.index_of(agent)  # raises: not in the scene
        rows = match.argmax(axis=1)  # the first match, as Scene.index_of
        current = scene.history[:, -1]
        for i in np.flatnonzero(~scene.covers_each(current[rows, :2], c.scene_radius)):
            centre, radius = scene.lane_region
            raise ValueError(
                f"agent {list(agent_ids)[i]}: the scene's lanes are complete within {radius:.0f} m of {np.round(centre, 1).tolist()}, "
                f"which does not hold the {c.scene_radius:.0f} m around the agent that TNT reads (TNTConfig.scene_radius); "
                f"cut the scene around it (SceneRecorder covers every vehicle it holds)"
            )
        road = self.road(scene)
        origins, headings = current[rows, :2], current[rows, 4]
        rot = rotations(headings)  # (S, 2, 2)
        velocities = np.einsum("sij,sj->si", rot, current[rows, 2:4])
        members, sizes = self._contexts(scene, road, rows, origins, rot)
        plan = None
        if condition is not None and c.conditioned:
            members, sizes, plan = self._with_plan(scene, road, condition, members, sizes, rows, origins)
        if c.encoder == "scene":
            polylines, vector_mask, context, poses = self._shared(scene, road, members, sizes, origins, headings, rot, plan)
        else:
            polylines, vector_mask, context, poses = self._per_agent(scene, road, members, sizes, origins, headings, rot)
        candidates, directions, paths, counts = self._candidates(road, origins, rot, velocities)
        return Samples(
            polylines=polylines.astype(np.float32, copy=False),
            vector_mask=vector_mask,
            context=context,
            context_offsets=np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64),
            poses=poses.astype(np.float32),
            candidates=candidates.astype(np.float32),
            candidate_directions=directions.astype(np.float32),
            candidate_paths=paths.astype(np.int64, copy=False),
            candidate_offsets=np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
            origins=origins.copy(),
            headings=headings.copy(),
            velocities=velocities,
        )

    def _contexts(self, scene, road, rows, origins, rot) -> tuple[np.ndarray, np.ndarray]:
        """Every sample's context, samples one after another: its predicted agent, the other agents within agent_range
        (nearest first), then its lane segments (a point within lane_range, one ahead enough), as rows of the scene's
        agents followed by its segments (segment j is row A + j); and each sample's count."""
        c = self.config
        count, agents = len(rows), scene.num_agents
        current = scene.history[:, -1]
        distance = norms(current[None, :, :2] - origins[:, None])  # (S, A)
        others = distance <= c.agent_range
        others[np.arange(count), rows] = False
        # Stable, so equal distances keep the agents' order; those left out sort last.
        order = np.argsort(np.where(others, distance, np.inf), axis=1, kind="stable")
        lanes = len(road.mask)
        lane_near = np.zeros((count, lanes), dtype=bool)
        seen = road.segment_runs.seen(origins, rot, np.full(count, c.lane_range), c.lane_behind)
        if len(seen.first):
            near = np.minimum.reduceat(seen.dx * seen.dx + seen.dy * seen.dy, seen.first) <= c.lane_range**2
            lane_near[seen.pair_sample, seen.pair_run] = near & (np.maximum.reduceat(seen.along, seen.first) >= -c.lane_behind)
        table = np.empty((count, 1 + agents + lanes), dtype=np.int64)
        table[:, 0], table[:, 1 : 1 + agents], table[:, 1 + agents :] = rows, order, agents + np.arange(lanes)
        chosen = np.empty(table.shape, dtype=bool)
        chosen[:, 0], chosen[:, 1 : 1 + agents], chosen[:, 1 + agents :] = True, np.arange(agents) < others.sum(axis=1, keepdims=True), lane_near
        return table[chosen], chosen.sum(axis=1)

    def _with_plan(self, scene, road, condition, members, sizes, rows, origins):
        """``members`` and ``sizes`` with the plan polyline (row A + L, after the lanes) last in the context of every
        sample within ``agent_range`` of the planning agent, but its own; and the plan: (its vectors (1, V, F), mask
        (1, V), the agent's scene row)."""
        c = self.config
        agent, positions = condition
        row = scene.index_of(agent)
        positions = np.asarray(positions, dtype=float)
        if positions.ndim != 2 or positions.shape[1] != 2 or len(positions) < 1 or not np.isfinite(positions).all():
            raise ValueError(f"condition: agent {agent}'s plan must be finite with shape (T, 2), T >= 1, got {positions.shape}")
        now = scene.history[row, -1]
        points = np.concatenate([now[None, :2], plan_points(positions, c.future_steps)])[::PLAN_STRIDE]
        if (len(points) - 1) * PLAN_STRIDE < c.future_steps:  # the last point of the plan ends the polyline
            points = np.concatenate([points, plan_points(positions, c.future_steps)[-1:]])
        rot = rotations(np.array([now[4]]))
        local = to_frames(points[None], now[None, :2], rot)[0] / c.position_scale
        start, end = local[:-1], local[1:]
        spans = np.diff(np.append(np.arange(0, c.future_steps, PLAN_STRIDE), c.future_steps))  # steps each vector spans
        step = end - start
        length = np.linalg.norm(step, axis=1, keepdims=True)
        features = np.zeros((1, self.vectors, NUM_FEATURES))
        n = len(step)
        features[0, :n, Feature.START], features[0, :n, Feature.END] = start, end
        features[0, :n, Feature.VELOCITY] = step * c.position_scale / (spans[:, None] * c.dt) / c.speed_scale
        features[0, :n, Feature.DIRECTION] = np.where(length > 1e-6, step / np.maximum(length, 1e-6), 0.0)
        features[0, :n, Feature.TIME] = np.cumsum(spans) / c.future_steps
        features[0, :n, Feature.IS_AGENT] = 1.0
        mask = np.zeros((1, self.vectors), dtype=bool)
        mask[0, :n] = True
        near = (np.linalg.norm(origins - now[:2], axis=1) <= c.agent_range) & (rows != row)
        ends = np.cumsum(sizes)
        members = np.insert(members, ends[near], scene.num_agents + len(road.mask))
        return members, sizes + near, (features, mask, row)

    def _shared(self, scene, road, members, sizes, origins, headings, rot, plan=None):
        """Each agent and lane segment some sample reads, once, in its own frame; poses relate them to each predicted agent.
        :param plan: ``_with_plan``'s, whose polyline is row A + L of ``members``"""
        c = self.config
        current, agents = scene.history[:, -1], scene.num_agents
        sample = np.repeat(np.arange(len(sizes)), sizes)
        frame_origins, frame_headings = np.concatenate([current[:, :2], road.frame_origins]), np.concatenate([current[:, 4], road.frame_headings])
        if plan is not None:  # the plan sits in its agent's frame
            frame_origins = np.concatenate([frame_origins, current[plan[2], None, :2]])
            frame_headings = np.append(frame_headings, current[plan[2], 4])
        # np.take: row gathers by fancy indexing are several times slower
        offset = np.take(frame_origins, members, axis=0) - np.take(origins, sample, axis=0)
        angle = frame_headings[members] - headings[sample]
        r = np.take(rot.reshape(-1, 4), sample, axis=0).T
        poses = columns(
            (r[0] * offset[:, 0] + r[1] * offset[:, 1]) / c.position_scale,
            (r[2] * offset[:, 0] + r[3] * offset[:, 1]) / c.position_scale,
            np.cos(angle),
            np.sin(angle),
        )
        # Only the polylines some sample reads are featurised (a training window predicts one agent of many);
        # ``used`` is sorted, so its agents come first, then its lane segments.
        lanes = len(road.mask)
        used, context = unique_inverse(members, agents + lanes + 1)
        agent_rows, lane_rows = used[used < agents], used[(used >= agents) & (used < agents + lanes)] - agents
        history, valid = np.take(scene.history, agent_rows, axis=0), np.take(scene.valid, agent_rows, axis=0)
        vectors, agent_mask = self._agent_vectors(history, valid, history[:, -1, :2], history[:, -1, 4], dtype=np.float32)
        polylines = [vectors, np.take(road.vectors, lane_rows, axis=0)]
        vector_mask = [agent_mask, np.take(road.vector_mask, lane_rows, axis=0)]
        if used[-1] == agents + lanes:  # some sample reads the plan
            polylines.append(plan[0].astype(np.float32))
            vector_mask.append(plan[1])
        return np.concatenate(polylines), np.concatenate(vector_mask), context.astype(np.int64), poses

    def _per_agent(self, scene, road, members, sizes, origins, headings, rot):
        """The paper's: every sample's own copy of its context, in its predicted agent's frame."""
        steps, agents = self.config.history_steps + 1, scene.num_agents
        sample = np.repeat(np.arange(len(sizes)), sizes)
        is_agent = members < agents
        agent_rows, agent_sample = members[is_agent], sample[is_agent]
        history, valid = np.take(scene.history, agent_rows, axis=0), np.take(scene.valid, agent_rows, axis=0)
        vectors, agent_mask = self._agent_vectors(history, valid, np.take(origins, agent_sample, axis=0), headings[agent_sample])
        own = np.flatnonzero(np.diff(agent_sample, prepend=-1))  # each sample's first agent: the predicted one
        vectors[own, :steps, Feature.IS_PREDICTED] = agent_mask[own, :steps]
        lane_rows, lane_sample = members[~is_agent] - agents, sample[~is_agent]
        points, mask = np.take(road.points, lane_rows, axis=0), np.take(road.mask, lane_rows, axis=0)
        frames = np.take(origins, lane_sample, axis=0), np.take(rot, lane_sample, axis=0)
        lanes, lane_mask = self._lane_vectors(points, mask, road.widths[lane_rows], *frames)
        polylines = np.empty((len(members), *vectors.shape[1:]))
        polylines[is_agent], polylines[~is_agent] = vectors, lanes
        vector_mask = np.empty((len(members), self.vectors), dtype=bool)
        vector_mask[is_agent], vector_mask[~is_agent] = agent_mask, lane_mask
        return polylines, vector_mask, np.arange(len(polylines), dtype=np.int64), np.zeros((len(polylines), 4))

    def _agent_vectors(self, history, valid, origin, heading, dtype=float):
        """Agent polylines (A, V, F) and masks, ``history`` (A, H+1, 5) in the frame(s) (origin (..., 2), heading (...)).
        Worked in float64 and stored as ``dtype`` (float32: as ``astype`` would round them, without the copy)."""
        c = self.config
        rot = rotations(np.asarray(heading, dtype=float))
        origin = np.asarray(origin, dtype=float)
        points = to_frames(history[:, :, :2], origin, rot) / c.position_scale  # (A, H+1, 2)
        velocity = history[:, :, 2:4] @ np.swapaxes(rot, -1, -2) / c.speed_scale
        relative_heading = history[:, :, 4] - np.asarray(heading)[..., None]
        steps, count = c.history_steps + 1, len(history)
        # Vector t runs from point t-1 to point t; where t-1 is unobserved it starts at t (zero length),
        # so an agent seen only now still has one valid vector.
        start = np.concatenate([points[:, :1], points[:, :-1]], axis=1)
        start_valid = np.concatenate([np.zeros((count, 1), dtype=bool), valid[:, :-1]], axis=1)
        start = np.where(start_valid[:, :, None], start, points)
        features = np.zeros((count, self.vectors, NUM_FEATURES), dtype=dtype)
        features[:, :steps, Feature.START] = start
        features[:, :steps, Feature.END] = points
        features[:, :steps, Feature.VELOCITY] = velocity
        features[:, :steps, Feature.COS] = np.cos(relative_heading)
        features[:, :steps, Feature.SIN] = np.sin(relative_heading)
        features[:, :steps, Feature.TIME] = (np.arange(steps) - c.history_steps) / max(c.history_steps, 1)
        features[:, :steps, Feature.IS_AGENT] = 1.0
        mask = np.zeros((count, self.vectors), dtype=bool)
        mask[:, :steps] = valid
        features[~mask] = 0.0
        return features, mask

    def _lane_vectors(self, points, point_mask, widths, origin, rot):
        """Lane polylines (L, V, F) and masks, ``points`` (L, n+1, 2) in the frame(s) (origin (..., 2), rot (..., 2, 2))."""
        c = self.config
        local = to_frames(points, origin, rot) / c.position_scale
        vector_mask = point_mask[:, 1:] & point_mask[:, :-1]
        start, end = local[:, :-1], local[:, 1:]
        direction = end - start
        norm = np.maximum(np.linalg.norm(direction, axis=2, keepdims=True), 1e-9)
        n = c.polyline_vectors
        features = np.zeros((len(local), self.vectors, NUM_FEATURES))
        features[:, :n, Feature.START] = start
        features[:, :n, Feature.END] = end
        features[:, :n, Feature.DIRECTION] = direction / norm
        features[:, :n, Feature.IS_LANE] = 1.0
        features[:, :n, Feature.WIDTH] = widths[:, None] / 4.0
        full_mask = np.zeros((len(local), self.vectors), dtype=bool)
        full_mask[:, :n] = vector_mask
        features[~full_mask] = 0.0
        return features, full_mask

    def _candidates(self, road: _Road, origins, rot, velocities) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Each agent's lane points within its reach (``TNTConfig.reach``), at most ``max_candidates``, their lane
        directions (agent frame) and paths in its road tree; else the grid, whose cells have no direction (zero) and no
        path. Samples one after another, and each one's count."""
        c = self.config
        reach = c.reaches(norms(velocities))
        seen = road.candidate_runs.seen(origins, rot, reach, c.candidate_behind)
        along = seen.along
        kept = np.flatnonzero((seen.dx * seen.dx + seen.dy * seen.dy <= (reach**2)[seen.sample]) & (along >= -c.candidate_behind))
        # Kept points come sample by sample, each sample's in the road's order; over max_candidates, every step-th.
        counts = np.bincount(seen.sample[kept], minlength=len(origins))
        if counts.max(initial=0) > c.max_candidates:
            step = np.maximum(1, -(-counts // c.max_candidates))  # ceil(found / max_candidates)
            kept = kept[(np.arange(len(kept)) - np.repeat(np.cumsum(counts) - counts, counts)) % step[seen.sample[kept]] == 0]
            counts = np.bincount(seen.sample[kept], minlength=len(origins))
        sample, point, dx, dy = seen.sample[kept], seen.point[kept], seen.dx[kept], seen.dy[kept]
        r = np.take(rot.reshape(-1, 4), sample, axis=0).T  # each kept point's sample's rotation: r00, r01, r10, r11
        local = columns(along[kept], r[2] * dx + r[3] * dy)  # only the kept points in full
        towards_x, towards_y = np.take(road.candidate_directions, point, axis=0).T
        directions = columns(r[0] * towards_x + r[1] * towards_y, r[2] * towards_x + r[3] * towards_y)
        if counts.min() >= c.num_modes and _no_tree(road.graph):
            # Every sample on lanes, of at most one road (a highway): candidate_paths' answer for all at once.
            paths = np.full(len(local), NO_PATH if road.graph is None else 1, dtype=np.int64)
            return local, directions, paths, counts
        bounds = np.concatenate([[0], np.cumsum(counts)])  # the kept points come sample by sample
        points_out, directions_out, paths_out = [], [], []
        for s in range(len(origins)):
            part = slice(bounds[s], bounds[s + 1])
            if part.stop - part.start < c.num_modes:  # no lane near (or fewer points than K): the documented fallback
                cells = self.grid(velocities[s])
                points_out.append(cells)
                directions_out.append(np.zeros_like(cells))
                paths_out.append(np.full(len(cells), NO_PATH, dtype=np.int64))
            else:
                points_out.append(local[part])
                directions_out.append(directions[part])
                paths_out.append(candidate_paths(road.graph, road.candidate_lanes[point[part]], local[part], directions[part]))
        counts = np.array([len(p) for p in points_out])
        return np.concatenate(points_out), np.concatenate(directions_out), np.concatenate(paths_out), counts
