"""Collision constraints from multimodal forecasts: one linear half-plane per (agent, mode, step).

Pure numpy on the contracts (Scene, AgentForecast); nothing here touches the simulator.

Geometry (see docs/planner.md). Both vehicles are rectangles (length x width). With the ego's
heading frozen at its linearisation value, the ego centre ``p`` collides with agent rectangle A
exactly when ``p - c`` lies in the Minkowski sum ``A (+) E`` of the two rectangles (centred at the
origin). For ANY unit vector ``n`` the separating-axis theorem gives the sufficient condition

    n . (p - c) >= h_A(n) + h_E(n) + margin,     h_R(n) = l/2 |n . u_R| + w/2 |n . v_R|,

where ``h_R`` is the support function of rectangle R (half-length l/2 along its axis u_R, half-width
w/2 along v_R). The planner picks, per (agent, mode, step), the ``n`` that maximises the clearance
``n . (p_bar - c) - h_A(n) - h_E(n)`` at the linearisation point ``p_bar``: that is the signed
distance between the two rectangles (the maximum over all n; positive apart, minus the
penetration depth when overlapping), taken over a fixed set of candidate directions. The result
is a half-plane in the ego's (x, y) at step t that is exact for rectangles at the frozen headings,
so no circle cover inflates the footprint.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from tnt_plan.forecast import PROBABILITY_TOLERANCE, AgentForecast
from tnt_plan.scene import Scene

MIN_TRAVEL = 0.05  # m per step; below this a mode's heading is carried over from the previous step


@dataclass(frozen=True)
class ForecastModes:
    """The kept modes of every forecast agent, stacked: M = total kept modes.

    :param agent_id: (M,) agent of each mode
    :param mode: (M,) index of the mode in that agent's forecast
    :param probability: (M,) p_jk as forecast (not renormalised after pruning)
    :param positions: (M, N, 2) centre at ego steps 1..N (forecast step t = ego step t)
    :param headings: (M, N) heading along the mode, from its direction of travel
    :param size: (M, 2) [length, width] of the agent
    :param start: (M, 2) the agent's position now (step 0)
    :param dropped_mass: {agent_id: probability mass pruned away}
    """

    agent_id: np.ndarray
    mode: np.ndarray
    probability: np.ndarray
    positions: np.ndarray
    headings: np.ndarray
    size: np.ndarray
    start: np.ndarray
    dropped_mass: dict[int, float] = field(default_factory=dict)

    @property
    def count(self) -> int:
        return len(self.agent_id)


@dataclass
class CollisionConstraints:
    """Half-planes ``normal . p_t >= offset - slack`` on the ego centre p_t at step t (1..N).

    One row per (agent, mode, step) that passed the distance gate, sorted by step and then by
    clearance (closest first). ``active`` and ``slack`` are filled in after the QP is solved.

    :param agent_id: (C,) agent of the row
    :param mode: (C,) mode index within that agent's forecast (the tightest of those merged)
    :param step: (C,) ego step t in 1..N that the row constrains
    :param probability: (C,) p_jk of the mode (summed over the modes merged into the row)
    :param normal: (C, 2) unit normal n pointing from the agent to the ego
    :param offset: (C,) right-hand side b
    :param clearance: (C,) ``n . p_bar - b + margin``: signed rectangle distance at the linearisation point
    :param weight: (C,) slack penalty: ``soft_weight * p`` below ``hard_probability``, else
        ``hard_weight``; rows of agents following the ego: ``follower_factor * soft_weight * p``
    :param hard: (C,) whether the row is "hard": its slack penalty is the stiff ``hard_weight``
    :param active: (C,) whether the row binds at the solution (filled by the planner)
    :param slack: (C,) violation at the solution [m] (filled by the planner)
    :param overflow: rows that passed the gate but did not fit in the QP's rows for their step
    """

    agent_id: np.ndarray
    mode: np.ndarray
    step: np.ndarray
    probability: np.ndarray
    normal: np.ndarray
    offset: np.ndarray
    clearance: np.ndarray
    weight: np.ndarray
    hard: np.ndarray
    active: np.ndarray
    slack: np.ndarray
    overflow: int = 0

    @property
    def count(self) -> int:
        return len(self.agent_id)

    @classmethod
    def empty(cls) -> CollisionConstraints:
        """No rows (a fallback plan, or nothing near)."""
        return cls(
            np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0), np.zeros((0, 2)), np.zeros(0),
            np.zeros(0), np.zeros(0), np.zeros(0, bool), np.zeros(0, bool), np.zeros(0),
        )  # fmt: skip

    def satisfied(self, positions: np.ndarray, tolerance: float = 1e-6) -> np.ndarray:
        """Whether each row holds for ego positions (N+1, 2) indexed by step (row 0 = now)."""
        points = np.asarray(positions, dtype=float)[self.step]
        return np.einsum("ci,ci->c", self.normal, points) >= self.offset - tolerance

    def subset(self, keep: np.ndarray) -> CollisionConstraints:
        """The rows selected by the boolean or index array ``keep``."""
        return CollisionConstraints(
            *(getattr(self, name)[keep] for name in _ROW_FIELDS), overflow=self.overflow
        )


_ROW_FIELDS = ("agent_id", "mode", "step", "probability", "normal", "offset", "clearance", "weight", "hard", "active", "slack")


def validate_forecasts(
    forecasts: Mapping[int, AgentForecast], scene: Scene, horizon: int, dt: float
) -> dict[int, AgentForecast]:
    """Check forecasts against the scene and the planner's horizon and step.

    AgentForecast validates itself when built, but its arrays stay mutable and a predictor may
    return anything, so everything the constraints rely on is checked again here.

    :param forecasts: {agent_id: AgentForecast}, as a Predictor returns them
    :param scene: the scene they were predicted for
    :param horizon: N, the planner's horizon; a forecast must cover at least N steps
    :param dt: the planner's step [s]; a forecast must use the same one
    :return: the forecasts of agents other than the ego (the ego's own forecast is ignored)
    """
    if not isinstance(forecasts, Mapping):
        raise ValueError(f"forecasts must be a mapping agent_id -> AgentForecast, got {type(forecasts).__name__}")
    known = set(scene.agent_ids.tolist())
    result = {}
    for key, forecast in forecasts.items():
        if not isinstance(forecast, AgentForecast):
            raise ValueError(f"forecast for agent {key} must be an AgentForecast, got {type(forecast).__name__}")
        name = f"forecast for agent {forecast.agent_id}"
        if int(key) != forecast.agent_id:
            raise ValueError(f"{name} is stored under key {key}")
        if forecast.agent_id not in known:
            raise ValueError(f"{name}: agent is not in the scene (agents: {sorted(known)})")
        if forecast.agent_id == scene.ego_id:
            continue
        trajectories = np.asarray(forecast.trajectories)
        probabilities = np.asarray(forecast.probabilities)
        if trajectories.ndim != 3 or trajectories.shape[2] != 2 or 0 in trajectories.shape[:2]:
            raise ValueError(f"{name}: trajectories must have shape (K, T, 2), got {trajectories.shape}")
        if probabilities.shape != (trajectories.shape[0],):
            raise ValueError(f"{name}: probabilities must have shape ({trajectories.shape[0]},), got {probabilities.shape}")
        if not np.all(np.isfinite(trajectories)):
            raise ValueError(f"{name}: trajectories contain NaN or infinite values")
        if not np.all(np.isfinite(probabilities)) or np.any(probabilities < 0):
            raise ValueError(f"{name}: probabilities must be finite and non-negative, got {probabilities}")
        if abs(probabilities.sum() - 1.0) > PROBABILITY_TOLERANCE:
            raise ValueError(f"{name}: probabilities must sum to 1, got sum {probabilities.sum():.6f}")
        if abs(forecast.dt - dt) > 1e-9:
            raise ValueError(f"{name}: dt {forecast.dt} does not match the planner's dt {dt}")
        if trajectories.shape[1] < horizon:
            raise ValueError(f"{name}: horizon {trajectories.shape[1]} steps is shorter than the planner's {horizon} steps")
        result[forecast.agent_id] = forecast
    return result


def prune_modes(
    probabilities: np.ndarray, epsilon: float, min_probability: float = 0.0, group: np.ndarray | None = None
) -> np.ndarray:
    """Which modes to keep: per agent, the likeliest ones until at most ``epsilon`` of the mass is left out.

    A mode is kept when the modes of its agent likelier than it hold less than ``1 - epsilon`` of
    the mass and its own probability exceeds ``min_probability`` (so p = 0 modes are never kept).

    :param probabilities: (K,) non-negative, summing to 1 per agent (any order)
    :param epsilon: probability mass that may be dropped per agent, in [0, 1)
    :param min_probability: modes at or below this probability are always dropped
    :param group: (K,) agent of each mode, for several agents at once (default: one agent)
    :return: (K,) boolean mask
    """
    probabilities = np.asarray(probabilities, dtype=float)
    group = np.zeros(len(probabilities), dtype=np.int64) if group is None else np.asarray(group)
    order = np.lexsort((-probabilities, group))  # by agent, likeliest first
    sorted_p, sorted_group = probabilities[order], group[order]
    total = np.cumsum(sorted_p)
    first = np.flatnonzero(np.concatenate([[True], sorted_group[1:] != sorted_group[:-1]]))
    start_mass = np.repeat(total[first] - sorted_p[first], np.diff(np.append(first, len(order))))
    mass_before = total - sorted_p - start_mass
    keep = np.zeros(len(probabilities), dtype=bool)
    keep[order] = (mass_before < 1.0 - epsilon - 1e-12) & (sorted_p > min_probability)
    return keep


def headings_along(start: np.ndarray, start_heading: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """Heading of each mode at each step from its direction of travel.

    The direction at step t is that of ``p_{t+1} - p_{t-1}`` (one-sided at the ends, with
    ``p_0 = start``). Where a mode moves less than ``MIN_TRAVEL`` per step (a stopped car), the
    previous step's heading is kept, starting from ``start_heading``.

    :param start: (M, 2) current positions
    :param start_heading: (M,) current headings
    :param positions: (M, N, 2) positions at steps 1..N
    :return: (M, N) headings
    """
    path = np.concatenate([start[:, None], positions], axis=1)  # (M, N+1, 2)
    forward = np.concatenate([path[:, 2:], path[:, -1:]], axis=1)  # p_{t+1}, clamped at the end
    delta = forward - path[:, :-1]  # over steps t-1 -> t+1 (two steps, one at the end)
    span = np.where(np.arange(positions.shape[1]) < positions.shape[1] - 1, 2.0, 1.0)
    moving = np.linalg.norm(delta, axis=2) > MIN_TRAVEL * span
    raw = np.arctan2(delta[..., 1], delta[..., 0])
    # Carry the last moving step's heading forward; column 0 holds the current heading.
    values = np.concatenate([start_heading[:, None], raw], axis=1)
    index = np.where(np.concatenate([np.ones((len(start), 1), bool), moving], axis=1), np.arange(values.shape[1]), 0)
    index = np.maximum.accumulate(index, axis=1)
    return np.take_along_axis(values, index, axis=1)[:, 1:]


def stack_modes(
    scene: Scene, forecasts: Mapping[int, AgentForecast], horizon: int, epsilon: float, min_probability: float = 0.0
) -> ForecastModes:
    """Prune each agent's modes and stack the kept ones over the planner's horizon.

    :param scene: the scene (current positions, headings and sizes of the agents)
    :param forecasts: validated forecasts (see ``validate_forecasts``), ego excluded
    :param horizon: N; forecast steps beyond N are ignored
    :param epsilon: probability mass each agent may lose to pruning
    :param min_probability: modes at or below this probability are dropped
    :return: the kept modes
    """
    if not forecasts:
        empty = np.zeros(0, np.int64)
        nothing = np.zeros((0, 2))
        return ForecastModes(empty, empty, np.zeros(0), np.zeros((0, horizon, 2)), np.zeros((0, horizon)), nothing, nothing, {})
    ids = list(forecasts)
    counts = np.array([forecasts[a].num_modes for a in ids])
    agent_of_mode = np.repeat(np.array(ids, dtype=np.int64), counts)
    group = np.repeat(np.arange(len(ids)), counts)
    probability = np.concatenate([forecasts[a].probabilities for a in ids])
    mode = np.arange(len(group)) - np.repeat(np.cumsum(counts) - counts, counts)
    keep = prune_modes(probability, epsilon, min_probability, group)
    dropped = np.bincount(group, weights=np.where(keep, 0.0, probability), minlength=len(ids))
    row_of = {agent: row for row, agent in enumerate(scene.agent_ids.tolist())}
    rows = np.array([row_of[a] for a in ids])[group[keep]]
    positions = np.concatenate([forecasts[a].trajectories[:, :horizon] for a in ids])[keep]
    start = scene.history[rows, -1, :2]
    return ForecastModes(
        agent_id=agent_of_mode[keep],
        mode=mode[keep],
        probability=probability[keep],
        positions=positions,
        headings=headings_along(start, scene.history[rows, -1, 4], positions),
        size=scene.size[rows],
        start=start,
        dropped_mass={agent: float(mass) for agent, mass in zip(ids, dropped)},
    )


def _axes(heading: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit axes (Q, 2) along and across rectangles with the given headings."""
    cos, sin = np.cos(heading), np.sin(heading)
    return np.stack([cos, sin], axis=-1), np.stack([-sin, cos], axis=-1)


def _support(normals: np.ndarray, axis_u: np.ndarray, axis_v: np.ndarray, size: np.ndarray) -> np.ndarray:
    """Support function h(n) of centred rectangles: normals (Q, C, 2), axes (Q, 2), size (Q, 2) -> (Q, C)."""
    along = np.abs(np.einsum("qci,qi->qc", normals, axis_u))
    across = np.abs(np.einsum("qci,qi->qc", normals, axis_v))
    return 0.5 * (size[:, 0, None] * along + size[:, 1, None] * across)


def _support_points(normals: np.ndarray, axis_u: np.ndarray, axis_v: np.ndarray, size: np.ndarray) -> np.ndarray:
    """The corner of each centred rectangle farthest along each normal: normals (Q, C, 2) -> (Q, C, 2)."""
    along = 0.5 * size[:, 0, None] * np.sign(np.einsum("qci,qi->qc", normals, axis_u))
    across = 0.5 * size[:, 1, None] * np.sign(np.einsum("qci,qi->qc", normals, axis_v))
    return along[..., None] * axis_u[:, None] + across[..., None] * axis_v[:, None]


def separating_half_planes(
    offsets: np.ndarray,
    ego_heading: np.ndarray,
    ego_size: np.ndarray,
    agent_heading: np.ndarray,
    agent_size: np.ndarray,
    limit: float = np.inf,
) -> tuple[np.ndarray, np.ndarray]:
    """The best separating direction between two rectangles, and the clearance along it (exact).

    With d = ego centre - agent centre and K = A (+) E the Minkowski sum of the two centred
    rectangles (an octagon whose edge normals are the rectangles' face normals):

    - d inside K (overlap): the best direction is the face normal of least penetration (SAT);
    - d outside K: it is the direction from K's closest point to d, found among K's 8 edges.

    :param offsets: (Q, 2) ego centre minus agent centre
    :param ego_heading: (Q,) ego headings
    :param ego_size: (Q, 2) or (2,) ego [length, width]
    :param agent_heading: (Q,) agent headings
    :param agent_size: (Q, 2) agent [length, width]
    :param limit: pairs whose face-normal clearance already exceeds this are not refined (the
        exact clearance is at least as large; a caller gating at ``limit`` drops them anyway)
    :return: normals (Q, 2), unit, pointing from the agent towards the ego; clearance (Q,) along
        them: the signed distance between the rectangles (negative: penetration depth)
    """
    count = len(offsets)
    ego_size = np.broadcast_to(np.asarray(ego_size, dtype=float), (count, 2))
    ego_u, ego_v = _axes(ego_heading)
    agent_u, agent_v = _axes(agent_heading)
    faces = np.stack([ego_u, ego_v, agent_u, agent_v], axis=1)  # (Q, 4, 2)
    faces = faces * np.where(np.einsum("qci,qi->qc", faces, offsets) >= 0, 1.0, -1.0)[..., None]
    face_score = (
        np.einsum("qci,qi->qc", faces, offsets)
        - _support(faces, ego_u, ego_v, ego_size)
        - _support(faces, agent_u, agent_v, agent_size)
    )
    rows = np.arange(count)
    best = np.argmax(face_score, axis=1)
    normal, value = faces[rows, best], face_score[rows, best]

    # Outside: distance to K's boundary. K's corners lie between consecutive edge normals.
    outside = (value > 0) & (value <= limit)
    if outside.any():
        d = offsets[outside]
        eu, ev, au, av = ego_u[outside], ego_v[outside], agent_u[outside], agent_v[outside]
        es, ags = ego_size[outside], agent_size[outside]
        normals = np.stack([eu, ev, -eu, -ev, au, av, -au, -av], axis=1)  # (P, 8, 2)
        order = np.argsort(np.arctan2(normals[..., 1], normals[..., 0]), axis=1)
        normals = np.take_along_axis(normals, order[..., None], axis=1)
        between = normals + np.roll(normals, -1, axis=1)
        between = np.where(np.linalg.norm(between, axis=2, keepdims=True) > 1e-9, between, normals)
        # Nudge off exact face normals so each corner is well defined for parallel rectangles.
        between = between + 1e-7 * np.stack([-between[..., 1], between[..., 0]], axis=2)
        corners = _support_points(between, eu, ev, es) + _support_points(between, au, av, ags)
        start, edge = corners, np.roll(corners, -1, axis=1) - corners
        along = np.einsum("pki,pki->pk", d[:, None] - start, edge) / np.maximum(np.einsum("pki,pki->pk", edge, edge), 1e-12)
        foot = start + np.clip(along, 0.0, 1.0)[..., None] * edge
        gap = d[:, None] - foot
        distance = np.linalg.norm(gap, axis=2)
        nearest = np.argmin(distance, axis=1)
        picked = np.arange(len(d))
        exact = distance[picked, nearest]
        direction = gap[picked, nearest] / np.maximum(exact, 1e-12)[:, None]
        normal[outside] = direction
        value[outside] = exact
    return normal, value


def collision_constraints(
    ego_positions: np.ndarray,
    ego_headings: np.ndarray,
    ego_size: np.ndarray,
    modes: ForecastModes,
    margin: float,
    gate: float,
    hard_probability: float,
    soft_weight: float,
    hard_weight: float,
    merge_angle: float = 0.0,
    follower_factor: float = 1.0,
) -> CollisionConstraints:
    """Linearised collision constraints of the ego against every kept mode at every step.

    :param ego_positions: (N+1, 2) linearisation positions of the ego centre; row t = step t
    :param ego_headings: (N+1,) linearisation headings (frozen in the ego's footprint)
    :param ego_size: (2,) ego [length, width]
    :param modes: the kept forecast modes, positions at steps 1..N
    :param margin: extra clearance required between the footprints [m]
    :param gate: rows whose clearance at the linearisation point exceeds this are left out [m]
    :param hard_probability: modes at or above this probability get hard rows (stiff penalty)
    :param soft_weight: penalty weight on a soft row's squared slack, per unit probability [1/m^2]
    :param hard_weight: penalty weight on a hard row's squared slack [1/m^2]
    :param merge_angle: rows of one agent at one step whose normals fall in the same bin of this
        width [rad] are merged into the tightest of them, with their summed probability (0: off)
    :param follower_factor: weight factor for agents that start behind the ego (centre behind its
        rear) heading its way within 45 degrees; their rows are never hard
    :return: the rows, sorted by step then clearance
    """
    ego_positions = np.asarray(ego_positions, dtype=float)
    ego_headings = np.asarray(ego_headings, dtype=float)
    horizon = len(ego_positions) - 1
    if ego_positions.shape != (horizon + 1, 2) or ego_headings.shape != (horizon + 1,) or horizon < 1:
        raise ValueError(
            f"ego_positions must be (N+1, 2) and ego_headings (N+1,), got {ego_positions.shape} and {ego_headings.shape}"
        )
    if modes.count and modes.positions.shape[1] != horizon:
        raise ValueError(f"forecast modes cover {modes.positions.shape[1]} steps, the ego trajectory {horizon}")
    ego_size = np.asarray(ego_size, dtype=float)

    # Cheap gate on centre distance first: only nearby (mode, step) pairs get the full geometry.
    offsets = ego_positions[None, 1:] - modes.positions  # (M, N, 2)
    reach = 0.5 * (np.hypot(*ego_size) + np.hypot(modes.size[:, 0], modes.size[:, 1]))  # (M,) circumscribed radii
    near_mode, near_step = np.nonzero(np.linalg.norm(offsets, axis=2) <= gate + margin + reach[:, None])
    normal, clearance = separating_half_planes(
        offsets[near_mode, near_step],
        ego_headings[near_step + 1],
        ego_size,
        modes.headings[near_mode, near_step],
        modes.size[near_mode],
        limit=gate,
    )
    within = clearance <= gate
    near_mode, near_step, normal, clearance = near_mode[within], near_step[within], normal[within], clearance[within]
    probability = modes.probability[near_mode]
    agent_row = np.unique(modes.agent_id, return_inverse=True)[1][near_mode]
    if merge_angle > 0 and len(near_mode):
        # The modes of one agent often give nearly the same half-plane at a step (they all start
        # where the agent is): keep the tightest row per (agent, step, normal direction bin) and
        # give it the summed probability of the modes it stands for. With parallel normals the
        # tightest row implies the others.
        bins = int(np.ceil(2 * np.pi / merge_angle))
        direction = np.floor((np.arctan2(normal[:, 1], normal[:, 0]) + np.pi) / merge_angle).astype(np.int64) % bins
        key = (agent_row * (horizon + 1) + near_step) * bins + direction
        order = np.lexsort((clearance, key))
        key_sorted = key[order]
        first = np.flatnonzero(np.concatenate([[True], key_sorted[1:] != key_sorted[:-1]]))
        group = np.cumsum(np.concatenate([[True], key_sorted[1:] != key_sorted[:-1]])) - 1
        probability = np.bincount(group, weights=probability[order])
        keep = order[first]
        near_mode, near_step, normal, clearance = near_mode[keep], near_step[keep], normal[keep], clearance[keep]
    order = np.lexsort((clearance, near_step))
    near_mode, near_step, normal, clearance, probability = (
        near_mode[order], near_step[order], normal[order], clearance[order], probability[order]
    )
    # Traffic closing in from behind is its driver's to avoid: its rows stay soft and weak, so the
    # ego never swerves off the road or floors it for a car that would run into its back.
    ego_direction = np.array([np.cos(ego_headings[0]), np.sin(ego_headings[0])])
    behind = (modes.start - ego_positions[0]) @ ego_direction < -0.5 * ego_size[0]
    same_way = np.cos(modes.headings[:, 0] - ego_headings[0]) > np.cos(np.pi / 4)
    follower = (behind & same_way)[near_mode]
    hard = (probability >= hard_probability) & ~follower
    weight = np.where(hard, hard_weight, soft_weight * probability * np.where(follower, follower_factor, 1.0))
    # n . (p - c) >= h_A(n) + h_E(n) + margin, and n . (p_bar - c) - h_A - h_E = clearance.
    offset = np.einsum("ci,ci->c", normal, ego_positions[near_step + 1]) - clearance + margin
    count = len(near_mode)
    return CollisionConstraints(
        agent_id=modes.agent_id[near_mode],
        mode=modes.mode[near_mode],
        step=near_step + 1,
        probability=probability,
        normal=normal,
        offset=offset,
        clearance=clearance,
        weight=weight,
        hard=hard,
        active=np.zeros(count, dtype=bool),
        slack=np.zeros(count),
    )


def rank_within_step(step: np.ndarray) -> np.ndarray:
    """Position of each row among the rows of its step, for rows already sorted by step."""
    if len(step) == 0:
        return np.zeros(0, dtype=np.int64)
    first = np.searchsorted(step, step, side="left")
    return np.arange(len(step)) - first
