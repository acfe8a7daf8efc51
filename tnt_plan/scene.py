"""The scene contract: one time instant, everything needed to forecast and plan.

Numpy only; imports nothing else from the project (see docs/design.md). World frame, SI units.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

STATE_FIELDS = ("x", "y", "vx", "vy", "heading")
# docs/design.md's time steps, the one place they are written: 10 Hz, 1 s of history, 3 s ahead.
DT = 0.1  # s
HISTORY_STEPS = 10  # past steps before the current one
FUTURE_STEPS = 30  # forecast and planning horizon
COVER_MARGIN = 1e-6  # m, Scene.covers_each: far more than any rounding between one point's distance and all points' at once


def _finite(name: str, array: np.ndarray) -> None:
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} contains NaN or infinite values")


def resample_polyline(points: np.ndarray, spacing: float, arc: np.ndarray | None = None) -> np.ndarray:
    """Resample a polyline to points ``spacing`` metres apart along its arc length.

    The first and last points are kept, so the last gap may be shorter than ``spacing``.

    :param arc: the polyline's ``arc_length``, where the caller has it already
    """
    points = np.asarray(points, dtype=float)
    if points.ndim != 2 or points.shape[1] != 2:
        raise ValueError(f"polyline must have shape (P, 2), got {points.shape}")
    if spacing <= 0:
        raise ValueError(f"spacing must be positive, got {spacing}")
    if len(points) < 2:
        return points.copy()
    arc = arc_length(points) if arc is None else arc
    if arc[-1] == 0:
        return points[:1].copy()
    s = np.arange(0.0, arc[-1], spacing)
    if arc[-1] - s[-1] > 1e-6:
        s = np.append(s, arc[-1])
    return np.stack([np.interp(s, arc, points[:, 0]), np.interp(s, arc, points[:, 1])], axis=1)


def arc_length(points: np.ndarray) -> np.ndarray:
    """Cumulative length along a polyline (P, 2), starting at 0."""
    delta = np.diff(points, axis=0)
    return np.concatenate([[0.0], np.cumsum(np.sqrt(delta[:, 0] * delta[:, 0] + delta[:, 1] * delta[:, 1]))])


@dataclass(frozen=True)
class Lane:
    """A lane centerline, ordered in driving direction, with points about 1 m apart (a read-only array).

    ``start`` is the distance along the map's lane of the first point. A lane cut out of a longer
    one keeps it, so whatever consumes lanes can anchor its sampling to the lane rather than to
    where the cut fell (TNT's vectors and target candidates do).
    """

    id: str
    centerline: np.ndarray  # (P, 2)
    width: float = 4.0
    speed_limit: float | None = None  # m/s, where the map gives one
    start: float = 0.0  # m along the map's lane of centerline[0]

    def __post_init__(self) -> None:
        centerline = np.asarray(self.centerline, dtype=float)
        if centerline.ndim != 2 or centerline.shape[1] != 2 or len(centerline) < 1:
            raise ValueError(f"Lane {self.id!r}: centerline must have shape (P, 2) with P >= 1, got {centerline.shape}")
        _finite(f"Lane {self.id!r}: centerline", centerline)
        if not np.isfinite(self.width) or self.width <= 0:
            raise ValueError(f"Lane {self.id!r}: width must be positive and finite, got {self.width}")
        if self.speed_limit is not None and (not np.isfinite(self.speed_limit) or self.speed_limit <= 0):
            raise ValueError(f"Lane {self.id!r}: speed_limit must be positive and finite, got {self.speed_limit}")
        if not np.isfinite(self.start):
            raise ValueError(f"Lane {self.id!r}: start must be finite, got {self.start}")
        if centerline.flags.writeable:  # read-only, so whoever keeps a lane (a road cache) can trust it unchanged
            centerline = centerline.copy()
            centerline.setflags(write=False)
        object.__setattr__(self, "centerline", centerline)
        object.__setattr__(self, "width", float(self.width))
        object.__setattr__(self, "start", float(self.start))

    def crop(self, center: np.ndarray, radius: float) -> Lane | None:
        """The longest run of consecutive points within ``radius`` of ``center``, or None."""
        inside = np.linalg.norm(self.centerline - np.asarray(center, dtype=float), axis=1) <= radius
        if not inside.any():
            return None
        if inside.all():
            return self
        # Longest run of True: a curved lane can leave and re-enter the disc.
        edges = np.flatnonzero(np.diff(np.concatenate([[0], inside.astype(np.int8), [0]])))
        starts, ends = edges[::2], edges[1::2]
        k = int(np.argmax(ends - starts))
        start = self.start + arc_length(self.centerline[: starts[k] + 1])[-1]
        return Lane(self.id, self.centerline[starts[k] : ends[k]], self.width, self.speed_limit, start)


def _checked_agent_ids(agent_ids, ego_id) -> np.ndarray:
    """A Scene's agent ids as an array: non-empty, integer, unique, the ego's among them."""
    agent_ids = np.asarray(agent_ids)
    if agent_ids.ndim != 1 or len(agent_ids) == 0:
        raise ValueError(f"agent_ids must be a non-empty 1-D array, got shape {agent_ids.shape}")
    if not np.issubdtype(agent_ids.dtype, np.integer):
        raise ValueError(f"agent_ids must be integers, got dtype {agent_ids.dtype}")
    if len(np.unique(agent_ids)) != len(agent_ids):
        raise ValueError("agent_ids contains duplicate ids")
    if int(ego_id) not in set(agent_ids.tolist()):
        raise ValueError(f"ego_id {ego_id} is not in agent_ids")
    return agent_ids


def _checked_history(history, valid, agent_ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A Scene's history (float) and its valid mask: one row per agent, finite where valid, every agent observed now."""
    num_agents = len(agent_ids)
    history = np.asarray(history, dtype=float)
    if history.ndim != 3 or history.shape[0] != num_agents or history.shape[1] < 1 or history.shape[2] != len(STATE_FIELDS):
        raise ValueError(f"history must have shape ({num_agents}, H+1, 5) with H >= 0, got {history.shape}")
    valid = np.asarray(valid)
    if valid.shape != history.shape[:2]:
        raise ValueError(f"valid must have shape {history.shape[:2]}, got {valid.shape}")
    if valid.dtype != bool:
        raise ValueError(f"valid must be boolean, got dtype {valid.dtype}")
    _finite("history (valid entries)", history[valid])
    if not valid[:, -1].all():
        missing = agent_ids[~valid[:, -1]].tolist()
        raise ValueError(f"valid: every agent must be observed now (last step); not observed: {missing}")
    return history, valid


def _checked_size(size, num_agents: int) -> np.ndarray:
    """A Scene's (A, 2) sizes as floats, finite and positive."""
    size = np.asarray(size, dtype=float)
    if size.shape != (num_agents, 2):
        raise ValueError(f"size must have shape ({num_agents}, 2), got {size.shape}")
    _finite("size", size)
    if np.any(size <= 0):
        raise ValueError("size must be positive")
    return size


def _checked_lane_region(lane_region) -> tuple[np.ndarray, float]:
    """A Scene's lane_region as (centre (2,) float array, radius float), finite, radius >= 0."""
    try:
        centre, radius = np.asarray(lane_region[0], dtype=float), float(lane_region[1])
    except (TypeError, ValueError, IndexError):
        raise ValueError(f"lane_region must be (centre (2,), radius), got {lane_region!r}") from None
    if centre.shape != (2,) or not np.all(np.isfinite(centre)) or not np.isfinite(radius) or radius < 0:
        raise ValueError(f"lane_region must be (centre (2,), radius >= 0), finite, got {lane_region!r}")
    return centre, radius


def _checked_state_cov(state_cov, num_agents: int) -> np.ndarray:
    """A Scene's (A, 4, 4) state covariances as floats: finite, symmetric, with a non-negative diagonal."""
    cov = np.asarray(state_cov, dtype=float)
    if cov.shape != (num_agents, 4, 4):
        raise ValueError(f"state_cov must have shape ({num_agents}, 4, 4), got {cov.shape}")
    _finite("state_cov", cov)
    if np.any(np.diagonal(cov, axis1=1, axis2=2) < 0) or not np.allclose(cov, np.swapaxes(cov, 1, 2)):
        raise ValueError("state_cov must be symmetric with a non-negative diagonal")
    return cov


def _checked_ego_plan(ego_plan) -> np.ndarray:
    """A Scene's (T, 2) ego plan as floats: at least one step, finite."""
    plan = np.asarray(ego_plan, dtype=float)
    if plan.ndim != 2 or plan.shape[1] != 2 or len(plan) < 1:
        raise ValueError(f"ego_plan must have shape (T, 2) with T >= 1, got {plan.shape}")
    _finite("ego_plan", plan)
    return plan


@dataclass(frozen=True)
class Scene:
    """One time instant: agent histories, the controlled vehicle and nearby lanes.

    ``history[a, -1]`` is agent ``a`` now; ``valid[a, h]`` is False where it was not observed.
    Invalid history entries are ignored by validation and by consumers.

    **Coverage.** ``lane_region = (centre, radius)`` says where ``lanes`` are complete: every lane
    point of the map within ``radius`` of ``centre`` is in them. None means the lanes are the whole
    map (a hand-built scene). A forecast must not depend on where a scene was cut, so a predictor
    that reads lanes within some distance of an agent needs that disc inside the region
    (``covers``), and refuses the agent otherwise: ``SceneRecorder`` cuts its scenes to cover every
    agent in them, a training window covers its centre agent. TNT needs the 150 m around each agent
    it forecasts (``TNTConfig.scene_radius``: the 130 m it reaches in 3 s at 40 m/s, plus one 20 m
    lane segment, since it reads segments whole).

    **Uncertainty.** ``state_cov`` is optional: a tracker's covariance of each agent's current
    position and velocity (``tnt_plan.tracking.Tracker`` fills it). The planner widens its collision
    margins by it (``planner.modes.stack_modes``); None means the states are exact.

    **Intent.** ``ego_plan`` is optional: the (T, 2) x, y the ego intends to be at, one row per
    ``dt`` from the next step on (``ego_plan[0]`` is at ``time + dt``). The planner fills it from its
    last plan (after a scenario tree, its most cautious branch), shifted to now; a predictor that reads
    it (TNT trained with ``TNTConfig.conditioned``) forecasts the others given what the ego will do,
    one that does not (constant velocity) ignores it. None: the ego's intent is unknown.
    """

    time: float
    dt: float
    agent_ids: np.ndarray  # (A,) int
    ego_id: int
    history: np.ndarray  # (A, H+1, 5) [x, y, vx, vy, heading]
    valid: np.ndarray  # (A, H+1) bool
    size: np.ndarray  # (A, 2) [length, width]
    lanes: list[Lane] = field(default_factory=list)
    lane_region: tuple[np.ndarray, float] | None = None  # (centre (2,), radius) where lanes are complete
    # (A, 4, 4) covariance of each agent's current [x, y, vx, vy] as a tracker estimates it; None: exact
    state_cov: np.ndarray | None = None
    # (T, 2) the ego's intended x, y at time + dt, time + 2 dt, ...; None: unknown
    ego_plan: np.ndarray | None = None

    def __post_init__(self) -> None:
        agent_ids = _checked_agent_ids(self.agent_ids, self.ego_id)
        if not np.isfinite(self.time):
            raise ValueError(f"time must be finite, got {self.time}")
        if not np.isfinite(self.dt) or self.dt <= 0:
            raise ValueError(f"dt must be positive, got {self.dt}")
        history, valid = _checked_history(self.history, self.valid, agent_ids)
        size = _checked_size(self.size, len(agent_ids))
        lanes = list(self.lanes)
        for lane in lanes:
            if not isinstance(lane, Lane):
                raise ValueError(f"lanes must hold Lane objects, got {type(lane).__name__}")
        if self.lane_region is not None:
            object.__setattr__(self, "lane_region", _checked_lane_region(self.lane_region))
        if self.state_cov is not None:
            object.__setattr__(self, "state_cov", _checked_state_cov(self.state_cov, len(agent_ids)))
        if self.ego_plan is not None:
            object.__setattr__(self, "ego_plan", _checked_ego_plan(self.ego_plan))
        # Keep the checked arrays, not what was passed (lists, other dtypes); frozen, hence object.__setattr__.
        object.__setattr__(self, "agent_ids", agent_ids.astype(np.int64))
        object.__setattr__(self, "ego_id", int(self.ego_id))
        object.__setattr__(self, "history", history)
        object.__setattr__(self, "valid", valid)
        object.__setattr__(self, "size", size)
        object.__setattr__(self, "lanes", lanes)

    @property
    def num_agents(self) -> int:
        return len(self.agent_ids)

    @property
    def history_steps(self) -> int:
        """H: the number of past steps before the current one."""
        return self.history.shape[1] - 1

    def index_of(self, agent_id: int) -> int:
        """Row of ``agent_id`` in the arrays; ValueError if absent."""
        rows = np.flatnonzero(self.agent_ids == int(agent_id))
        if len(rows) == 0:
            raise ValueError(f"agent {agent_id} is not in the scene (agents: {self.agent_ids.tolist()})")
        return int(rows[0])

    def covers(self, point: np.ndarray, radius: float) -> bool:
        """Whether ``lanes`` hold every lane point within ``radius`` of ``point`` (see Coverage)."""
        if self.lane_region is None:
            return True
        centre, region = self.lane_region
        return float(np.linalg.norm(np.asarray(point, dtype=float) - centre)) + radius <= region + 1e-6

    def covers_each(self, points: np.ndarray, radius: float) -> np.ndarray:
        """(N,) ``covers`` of each of ``points`` (N, 2), the same answers at once: the distances all together, and
        ``covers`` itself for any within ``COVER_MARGIN`` of the edge, where they might round otherwise."""
        points = np.asarray(points, dtype=float)
        if self.lane_region is None:
            return np.ones(len(points), dtype=bool)
        centre, region = self.lane_region
        offset = points - centre
        sure = np.sqrt(offset[:, 0] * offset[:, 0] + offset[:, 1] * offset[:, 1]) + radius <= region + 1e-6 - COVER_MARGIN
        for i in np.flatnonzero(~sure):  # near the edge, or NaN
            sure[i] = self.covers(points[i], radius)
        return sure

    def current(self, agent_id: int) -> np.ndarray:
        """State ``[x, y, vx, vy, heading]`` of ``agent_id`` now."""
        return self.history[self.index_of(agent_id), -1]
