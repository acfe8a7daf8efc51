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

from dataclasses import dataclass

import numpy as np

from planner.config import CollisionSettings
from planner.modes import ForecastModes


@dataclass
class CollisionConstraints:
    """Half-planes ``normal . p_t >= offset - slack`` on the ego centre p_t at step t (1..N).

    One row per (agent, mode, step) that passed the distance gate, sorted by step and then by
    clearance less the row's uncertainty margin (tightest first). ``active`` and ``slack`` are filled in after the QP is solved.

    :param agent_id: (C,) agent of the row
    :param mode: (C,) mode index within that agent's forecast (the tightest of those merged)
    :param step: (C,) ego step t in 1..N that the row constrains
    :param probability: (C,) p_jk of the mode (summed over the modes merged into the row: ``CollisionSettings.merge_tolerance``)
    :param normal: (C, 2) unit normal n pointing from the agent to the ego
    :param offset: (C,) right-hand side b
    :param clearance: (C,) ``n . p_bar - b + margin``: signed rectangle distance at the linearisation point
    :param margin: (C,) the row's margin: the base margin plus kappa times the mode's position uncertainty along
        ``normal`` at that step (``CollisionSettings.risk_level``)
    :param weight: (C,) slack penalty: ``soft_weight * p`` below ``hard_probability``, else
        ``hard_weight``; rows of agents following the ego: ``follower_factor * soft_weight * p``
    :param hard: (C,) whether the row is "hard": its slack penalty is the stiff ``hard_weight``
    :param active: (C,) whether the row binds at the solution (filled by the planner)
    :param slack: (C,) violation at the solution [m] (filled by the planner)
    :param overflow: rows that passed the gate but did not fit in the QP's rows for their step
    :param branch: (C,) the scenario tree's branch whose plan the row constrains (all 0 for one plan)
    :param mode_clearance: (M,) each kept mode's least clearance over the horizon at the
        linearisation point (inf beyond the gate), in the order of the ``ForecastModes`` the rows
        were built from; None for a subset or a union of rows
    """

    agent_id: np.ndarray
    mode: np.ndarray
    step: np.ndarray
    probability: np.ndarray
    normal: np.ndarray
    offset: np.ndarray
    clearance: np.ndarray
    margin: np.ndarray
    weight: np.ndarray
    hard: np.ndarray
    active: np.ndarray
    slack: np.ndarray
    overflow: int = 0
    branch: np.ndarray | None = None
    mode_clearance: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.branch is None:
            self.branch = np.zeros(len(self.agent_id), dtype=np.int64)

    @property
    def count(self) -> int:
        return len(self.agent_id)

    @classmethod
    def empty(cls) -> CollisionConstraints:
        """No rows (a fallback plan, or nothing near)."""
        return cls(
            np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0), np.zeros((0, 2)), np.zeros(0),
            np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0, bool), np.zeros(0, bool), np.zeros(0),
        )  # fmt: skip

    def satisfied(self, positions: np.ndarray, tolerance: float = 1e-6) -> np.ndarray:
        """Whether each row holds for ego positions (N+1, 2) indexed by step (row 0 = now)."""
        points = np.asarray(positions, dtype=float)[self.step]
        return np.einsum("ci,ci->c", self.normal, points) >= self.offset - tolerance

    def subset(self, keep: np.ndarray) -> CollisionConstraints:
        """The rows selected by the boolean or index array ``keep``."""
        return CollisionConstraints(**{name: getattr(self, name)[keep] for name in _ROW_FIELDS}, overflow=self.overflow)

    @classmethod
    def union(cls, parts: list[CollisionConstraints]) -> CollisionConstraints:
        """The rows of several sets (a scenario tree's branches) in one, in the given order."""
        if not parts:
            return cls.empty()
        return cls(**{name: np.concatenate([getattr(p, name) for p in parts]) for name in _ROW_FIELDS},
                   overflow=sum(p.overflow for p in parts))  # fmt: skip


_ROW_FIELDS = ("agent_id", "mode", "step", "probability", "normal", "offset", "clearance", "margin", "weight", "hard", "active", "slack", "branch")



def _axes(heading: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit axes (Q, 2) along and across rectangles with the given headings."""
    cos, sin = np.cos(heading), np.sin(heading)
    return np.stack([cos, sin], axis=-1), np.stack([-sin, cos], axis=-1)


def _rectangle_support(nx: np.ndarray, ny: np.ndarray, axis_u: np.ndarray, axis_v: np.ndarray, size: np.ndarray) -> np.ndarray:
    """Support function h(n) of centred rectangles, for normals given by their components nx, ny (Q, C);
    axes (Q, 2), size (Q, 2) -> (Q, C). (Components, not (Q, C, 2) arrays: numpy is faster on them.)"""
    along = np.abs(nx * axis_u[:, 0, None] + ny * axis_u[:, 1, None])
    across = np.abs(nx * axis_v[:, 0, None] + ny * axis_v[:, 1, None])
    return 0.5 * (size[:, 0, None] * along + size[:, 1, None] * across)


def _farthest_corner(nx: np.ndarray, ny: np.ndarray, axis_u: np.ndarray, axis_v: np.ndarray, size: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The corner of each centred rectangle farthest along each normal (nx, ny (Q, C)): its x and y (Q, C)."""
    along = 0.5 * size[:, 0, None] * np.sign(nx * axis_u[:, 0, None] + ny * axis_u[:, 1, None])
    across = 0.5 * size[:, 1, None] * np.sign(nx * axis_v[:, 0, None] + ny * axis_v[:, 1, None])
    return along * axis_u[:, 0, None] + across * axis_v[:, 0, None], along * axis_u[:, 1, None] + across * axis_v[:, 1, None]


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
    ego_size = np.broadcast_to(np.asarray(ego_size, dtype=float), (len(offsets), 2))
    ego_u, ego_v = _axes(ego_heading)
    agent_u, agent_v = _axes(agent_heading)
    normal, value = _best_face_normal(offsets, ego_u, ego_v, ego_size, agent_u, agent_v, agent_size)
    # Apart: the face normals only bound the distance from below; the exact one is to K's boundary. Pairs already
    # farther than ``limit`` are left at the bound.
    outside = (value > 0) & (value <= limit)
    if outside.any():
        corner_x, corner_y = _minkowski_corners(ego_u[outside], ego_v[outside], ego_size[outside], agent_u[outside], agent_v[outside],
                                                agent_size[outside])  # fmt: skip
        normal[outside], value[outside] = _nearest_on_polygon(offsets[outside], corner_x, corner_y)
    return normal, value


def _best_face_normal(offsets, ego_u, ego_v, ego_size, agent_u, agent_v, agent_size) -> tuple[np.ndarray, np.ndarray]:
    """The separating-axis step: of the four face normals (Q, 2), each turned towards the ego, the one with the
    largest clearance, and that clearance (Q,): the penetration depth when the rectangles overlap, a lower bound
    on their distance when apart."""
    count = len(offsets)
    ox, oy = offsets[:, 0, None], offsets[:, 1, None]
    fx = np.stack([ego_u[:, 0], ego_v[:, 0], agent_u[:, 0], agent_v[:, 0]], axis=1)  # (Q, 4) the face normals' x ...
    fy = np.stack([ego_u[:, 1], ego_v[:, 1], agent_u[:, 1], agent_v[:, 1]], axis=1)  # ... and y
    towards = np.where(fx * ox + fy * oy >= 0, 1.0, -1.0)
    fx, fy = fx * towards, fy * towards
    face_score = (fx * ox + fy * oy) - _rectangle_support(fx, fy, ego_u, ego_v, ego_size) - _rectangle_support(fx, fy, agent_u, agent_v, agent_size)
    rows = np.arange(count)
    best = np.argmax(face_score, axis=1)
    return np.stack([fx[rows, best], fy[rows, best]], axis=1), face_score[rows, best]


def _minkowski_corners(eu, ev, es, au, av, ags) -> tuple[np.ndarray, np.ndarray]:
    """The 8 corners of K = A (+) E, x and y (P, 8), in the angular order of the edge normals they lie between.

    A corner of K is the sum of the two rectangles' corners farthest along a direction between two consecutive edge
    normals (the rectangles' face normals, both signs)."""
    nx = np.stack([eu[:, 0], ev[:, 0], -eu[:, 0], -ev[:, 0], au[:, 0], av[:, 0], -au[:, 0], -av[:, 0]], axis=1)  # (P, 8)
    ny = np.stack([eu[:, 1], ev[:, 1], -eu[:, 1], -ev[:, 1], au[:, 1], av[:, 1], -au[:, 1], -av[:, 1]], axis=1)
    order = np.argsort(np.arctan2(ny, nx), axis=1)
    nx, ny = np.take_along_axis(nx, order, axis=1), np.take_along_axis(ny, order, axis=1)
    bx, by = nx + np.roll(nx, -1, axis=1), ny + np.roll(ny, -1, axis=1)  # between consecutive edge normals
    defined = np.sqrt(bx * bx + by * by) > 1e-9
    bx, by = np.where(defined, bx, nx), np.where(defined, by, ny)
    # Nudge off exact face normals so each corner is well defined for parallel rectangles.
    bx, by = bx + 1e-7 * -by, by + 1e-7 * bx
    ego_x, ego_y = _farthest_corner(bx, by, eu, ev, es)
    agent_x, agent_y = _farthest_corner(bx, by, au, av, ags)
    return ego_x + agent_x, ego_y + agent_y


def _nearest_on_polygon(d: np.ndarray, cx: np.ndarray, cy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For points d (P, 2) outside the closed polygons with corners cx, cy (P, 8): the unit direction (P, 2) from each
    polygon's closest boundary point to d, and the distance (P,)."""
    edx, edy = np.roll(cx, -1, axis=1) - cx, np.roll(cy, -1, axis=1) - cy
    rx, ry = d[:, 0, None] - cx, d[:, 1, None] - cy
    along = (rx * edx + ry * edy) / np.maximum(edx * edx + edy * edy, 1e-12)
    t = np.clip(along, 0.0, 1.0)
    gx, gy = d[:, 0, None] - (cx + t * edx), d[:, 1, None] - (cy + t * edy)
    distance = np.sqrt(gx * gx + gy * gy)
    nearest = np.argmin(distance, axis=1)
    picked = np.arange(len(d))
    exact = distance[picked, nearest]
    return np.stack([gx[picked, nearest], gy[picked, nearest]], axis=1) / np.maximum(exact, 1e-12)[:, None], exact


def _near_pairs(ego_positions, ego_headings, ego_size, modes: ForecastModes, settings: CollisionSettings):
    """The (mode, step) pairs within the gate once each row's uncertainty margin is kept: their modes and steps (0-based),
    separating normals, clearances and uncertainty margins (kappa sigma along the normal, capped)."""
    margin, gate, kappa = settings.margin, settings.gate, settings.kappa
    # Cheap gate on centre distance first: only nearby (mode, step) pairs get the full geometry.
    offsets = ego_positions[None, 1:] - modes.positions  # (M, N, 2)
    reach = 0.5 * (np.hypot(*ego_size) + np.hypot(modes.size[:, 0], modes.size[:, 1]))  # (M,) circumscribed radii
    # A row's uncertainty margin kappa sqrt(n' S n) is at most kappa sqrt(trace S): the gate widens by that bound.
    cap = settings.max_uncertainty_margin
    widest = 0.0 if modes.covariance is None or kappa == 0 or cap == 0 else np.minimum(kappa * np.sqrt(np.trace(modes.covariance, axis1=2, axis2=3)), cap)
    near_mode, near_step = np.nonzero(np.linalg.norm(offsets, axis=2) <= gate + margin + reach[:, None] + widest)
    normal, clearance = separating_half_planes(
        offsets[near_mode, near_step],
        ego_headings[near_step + 1],
        ego_size,
        modes.headings[near_mode, near_step],
        modes.size[near_mode],
        limit=gate + (np.max(widest, initial=0.0) if np.ndim(widest) else 0.0),
    )
    extra = np.zeros(len(near_mode))
    if np.ndim(widest):
        covariance = modes.covariance[near_mode, near_step]
        extra = np.minimum(kappa * np.sqrt(np.maximum(np.einsum("ci,cij,cj->c", normal, covariance, normal), 0.0)), cap)
    within = clearance - extra <= gate
    return near_mode[within], near_step[within], normal[within], clearance[within], extra[within]


def _merge_parallel(near_mode, near_step, normal, room, probability, agent_row, horizon: int, merge_angle: float, tolerance: float | None):
    """Which rows to keep, and their summed probabilities: one per (agent, step, normal direction bin, room band).

    The modes of one agent often give nearly the same half-plane at a step (they all start where the agent is): the
    tightest row (the least ``room`` once its own margin is kept) stands for those whose normal is in its bin and
    whose room is within ``tolerance`` of the tightest row of their bin's band (None: all of the bin), with their
    summed probability. With
    parallel normals the tightest row then implies the others to within ``tolerance``; a mode farther off keeps a row,
    and a probability, of its own.
    """
    bins = int(np.ceil(2 * np.pi / merge_angle))
    direction = np.floor((np.arctan2(normal[:, 1], normal[:, 0]) + np.pi) / merge_angle).astype(np.int64) % bins
    key = (agent_row * (horizon + 1) + near_step) * bins + direction
    order = np.lexsort((room, key))
    key_sorted, room_sorted = key[order], room[order]
    starts = np.concatenate([[True], key_sorted[1:] != key_sorted[:-1]])
    tightest = room_sorted[np.maximum.accumulate(np.where(starts, np.arange(len(order)), 0))]
    band = np.zeros(len(order), dtype=np.int64) if tolerance is None else np.floor((room_sorted - tightest) / tolerance).astype(np.int64)
    new = starts | np.concatenate([[False], band[1:] != band[:-1]])
    return order[new], np.bincount(np.cumsum(new) - 1, weights=probability[order])


def collision_constraints(
    ego_positions: np.ndarray, ego_headings: np.ndarray, ego_size: np.ndarray, modes: ForecastModes, *, settings: CollisionSettings
) -> CollisionConstraints:
    """Linearised collision constraints of the ego against every kept mode at every step.

    :param ego_positions: (N+1, 2) linearisation positions of the ego centre; row t = step t
    :param ego_headings: (N+1,) linearisation headings (frozen in the ego's footprint)
    :param ego_size: (2,) ego [length, width]
    :param modes: the kept forecast modes, positions at steps 1..N
    :param settings: margin, gate, hard/soft weights, merging and the follower factor (see
        ``CollisionSettings``); followers are agents that start behind the ego (centre behind its
        rear) heading its way within ``follower_angle``, and their rows are never hard
    :return: the rows, sorted by step then clearance
    """
    ego_positions, ego_headings = _checked_ego_trajectory(ego_positions, ego_headings, modes)
    horizon = len(ego_positions) - 1
    ego_size = np.asarray(ego_size, dtype=float)
    near_mode, near_step, normal, clearance, extra = _near_pairs(ego_positions, ego_headings, ego_size, modes, settings)
    # Each mode's least clearance is taken before merging: the scenario tree reads it per mode.
    mode_clearance = np.full(modes.count, np.inf)
    np.minimum.at(mode_clearance, near_mode, clearance)
    near_mode, near_step, normal, clearance, probability, extra = _merged_and_sorted(near_mode, near_step, normal, clearance, extra,
                                                                                      modes, horizon, settings)  # fmt: skip
    hard, weight = _row_weights(modes, near_mode, probability, ego_positions, ego_headings, ego_size, settings)
    # n . (p - c) >= h_A(n) + h_E(n) + margin, and n . (p_bar - c) - h_A - h_E = clearance.
    row_margin = settings.margin + extra
    offset = np.einsum("ci,ci->c", normal, ego_positions[near_step + 1]) - clearance + row_margin
    count = len(near_mode)
    return CollisionConstraints(
        agent_id=modes.agent_id[near_mode],
        mode=modes.mode[near_mode],
        step=near_step + 1,
        probability=probability,
        normal=normal,
        offset=offset,
        clearance=clearance,
        margin=row_margin,
        weight=weight,
        hard=hard,
        active=np.zeros(count, dtype=bool),
        slack=np.zeros(count),
        mode_clearance=mode_clearance,
    )


def _checked_ego_trajectory(ego_positions, ego_headings, modes: ForecastModes) -> tuple[np.ndarray, np.ndarray]:
    """The ego's linearisation positions (N+1, 2) and headings (N+1,) as float arrays; ValueError when their shapes
    disagree or the modes cover another horizon."""
    ego_positions = np.asarray(ego_positions, dtype=float)
    ego_headings = np.asarray(ego_headings, dtype=float)
    horizon = len(ego_positions) - 1
    if ego_positions.shape != (horizon + 1, 2) or ego_headings.shape != (horizon + 1,) or horizon < 1:
        raise ValueError(
            f"ego_positions must be (N+1, 2) and ego_headings (N+1,), got {ego_positions.shape} and {ego_headings.shape}"
        )
    if modes.count and modes.positions.shape[1] != horizon:
        raise ValueError(f"forecast modes cover {modes.positions.shape[1]} steps, the ego trajectory {horizon}")
    return ego_positions, ego_headings


def _merged_and_sorted(near_mode, near_step, normal, clearance, extra, modes: ForecastModes, horizon: int, settings: CollisionSettings):
    """The near pairs as rows: an agent's nearly parallel rows at a step merged (``_merge_parallel``), then sorted by
    step and by room left once each row's uncertainty margin is kept (tightest first, the order the QP's rows per
    step are filled in). Returns the pairs' arrays and each row's probability, all in that order."""
    probability = modes.probability[near_mode]
    if settings.merge_angle > 0 and len(near_mode):
        agent_row = modes.agent_index[near_mode]
        keep, probability = _merge_parallel(near_mode, near_step, normal, clearance - extra, probability, agent_row, horizon,
                                            settings.merge_angle, settings.merge_tolerance)  # fmt: skip
        near_mode, near_step, normal, clearance, extra = near_mode[keep], near_step[keep], normal[keep], clearance[keep], extra[keep]
    order = np.lexsort((clearance - extra, near_step))
    return near_mode[order], near_step[order], normal[order], clearance[order], probability[order], extra[order]


def _row_weights(modes: ForecastModes, near_mode, probability, ego_positions, ego_headings, ego_size,
                 settings: CollisionSettings) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Whether each row is hard, and its slack weight: ``hard_weight`` for likely modes, else ``soft_weight`` times
    the probability."""
    # Traffic closing in from behind is its driver's to avoid: its rows stay soft and weak, so the
    # ego never swerves off the road or floors it for a car that would run into its back.
    follower = followers(modes, ego_positions[0], float(ego_headings[0]), float(ego_size[0]), settings.follower_angle)[near_mode]
    hard = (probability >= settings.hard_probability) & ~follower
    soft = settings.soft_weight * probability * np.where(follower, settings.follower_factor, 1.0)
    return hard, np.where(hard, settings.hard_weight, soft)


def followers(modes: ForecastModes, ego_position: np.ndarray, ego_heading: float, ego_length: float, angle: float) -> np.ndarray:
    """(M,) whether each mode's agent follows the ego: its centre starts behind the ego's rear,
    heading the ego's way within ``angle`` (``CollisionSettings.follower_angle``)."""
    ego_direction = np.array([np.cos(ego_heading), np.sin(ego_heading)])
    behind = (modes.start - ego_position) @ ego_direction < -0.5 * ego_length
    same_way = np.cos(modes.headings[:, 0] - ego_heading) > np.cos(angle)
    return behind & same_way


def rank_within_step(step: np.ndarray) -> np.ndarray:
    """Position of each row among the rows of its step, for rows already sorted by step."""
    if len(step) == 0:
        return np.zeros(0, dtype=np.int64)
    first = np.searchsorted(step, step, side="left")
    return np.arange(len(step)) - first
