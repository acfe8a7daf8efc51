"""The forecast modes the planner constrains against: checked against the scene, pruned, stacked.

Pure numpy on the contracts (Scene, AgentForecast).
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from planner.config import CollisionSettings
from tnt_plan.forecast import AgentForecast
from tnt_plan.scene import Scene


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
    :param covariance: (M, N, 2, 2) world-frame covariance of the agent's position about the mode at each step,
        should it take that mode: the forecast's own ``position_std`` (along and across the mode) plus the
        tracker's state covariance carried forward at constant velocity; None where both are absent (exact)
    """

    agent_id: np.ndarray
    mode: np.ndarray
    probability: np.ndarray
    positions: np.ndarray
    headings: np.ndarray
    size: np.ndarray
    start: np.ndarray
    dropped_mass: dict[int, float] = field(default_factory=dict)
    covariance: np.ndarray | None = None

    @property
    def count(self) -> int:
        return len(self.agent_id)

    @functools.cached_property
    def agent_index(self) -> np.ndarray:
        """(M,) each mode's agent as 0..A-1 in increasing id order (``np.unique``'s inverse; the lane choice, rows and tree all ask)."""
        return np.unique(self.agent_id, return_inverse=True)[1]

    def subset(self, keep: np.ndarray) -> ForecastModes:
        """The modes selected by the boolean or index array ``keep`` (the dropped mass stays the whole forecast's)."""
        covariance = None if self.covariance is None else self.covariance[keep]
        return ForecastModes(self.agent_id[keep], self.mode[keep], self.probability[keep], self.positions[keep], self.headings[keep],
                             self.size[keep], self.start[keep], self.dropped_mass, covariance)  # fmt: skip


def position_covariance(headings: np.ndarray, std: np.ndarray | None, state_cov: np.ndarray | None, dt: float) -> np.ndarray | None:
    """(M, N, 2, 2) world-frame position covariance about each mode at steps 1..N, or None if both sources are None.

    The forecast's error is independent of the tracker's: their covariances add. A tracker's covariance of
    [x, y, vx, vy] now is carried to step t as constant velocity carries it: P_pp + t (P_pv + P_vp) + t^2 P_vv.

    :param headings: (M, N) each mode's direction of travel (``headings_along``)
    :param std: (M, N, 2) [along, across] standard deviation of the forecast's error, or None
    :param state_cov: (M, 4, 4) the tracker's covariance of the mode's agent now, or None
    :param dt: step [s]
    """
    if std is None and state_cov is None:
        return None
    count, steps = headings.shape
    covariance = np.zeros((count, steps, 2, 2))
    if std is not None:
        cos, sin = np.cos(headings), np.sin(headings)
        along, across = std[..., 0] ** 2, std[..., 1] ** 2
        covariance[..., 0, 0] = along * cos**2 + across * sin**2
        covariance[..., 1, 1] = along * sin**2 + across * cos**2
        covariance[..., 0, 1] = covariance[..., 1, 0] = (along - across) * cos * sin
    if state_cov is not None:
        t = (np.arange(1, steps + 1) * dt)[None, :, None, None]
        pp, pv, vv = state_cov[:, None, :2, :2], state_cov[:, None, :2, 2:], state_cov[:, None, 2:, 2:]
        covariance += pp + t * (pv + np.swapaxes(pv, 2, 3)) + t**2 * vv
    return covariance




def validate_forecasts(
    forecasts: Mapping[int, AgentForecast], scene: Scene, *, horizon: int, dt: float
) -> dict[int, AgentForecast]:
    """Check forecasts against the scene and the planner's horizon and step.

    An AgentForecast checked its own arrays when it was made (finite, shapes, probabilities
    summing to 1, sorted) and they are read-only since, so only what relates it to this plan is
    checked here.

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
        if abs(forecast.dt - dt) > 1e-9:
            raise ValueError(f"{name}: dt {forecast.dt} does not match the planner's dt {dt}")
        if forecast.horizon < horizon:
            raise ValueError(f"{name}: horizon {forecast.horizon} steps is shorter than the planner's {horizon} steps")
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


def headings_along(
    start: np.ndarray, start_heading: np.ndarray, positions: np.ndarray, min_travel: float = CollisionSettings.min_travel
) -> np.ndarray:
    """Heading of each mode at each step from its direction of travel.

    The direction at step t is that of ``p_{t+1} - p_{t-1}`` (one-sided at the ends, with
    ``p_0 = start``). Where a mode moves less than ``min_travel`` per step (a stopped car), the
    previous step's heading is kept, starting from ``start_heading``.

    :param start: (M, 2) current positions
    :param start_heading: (M,) current headings
    :param positions: (M, N, 2) positions at steps 1..N
    :param min_travel: ``CollisionSettings.min_travel`` [m per step]
    :return: (M, N) headings
    """
    path = np.concatenate([start[:, None], positions], axis=1)  # (M, N+1, 2)
    forward = np.concatenate([path[:, 2:], path[:, -1:]], axis=1)  # p_{t+1}, clamped at the end
    delta = forward - path[:, :-1]  # over steps t-1 -> t+1 (two steps, one at the end)
    span = np.where(np.arange(positions.shape[1]) < positions.shape[1] - 1, 2.0, 1.0)
    moving = np.linalg.norm(delta, axis=2) > min_travel * span
    raw = np.arctan2(delta[..., 1], delta[..., 0])
    # Carry the last moving step's heading forward; column 0 holds the current heading.
    values = np.concatenate([start_heading[:, None], raw], axis=1)
    index = np.where(np.concatenate([np.ones((len(start), 1), bool), moving], axis=1), np.arange(values.shape[1]), 0)
    index = np.maximum.accumulate(index, axis=1)
    return np.take_along_axis(values, index, axis=1)[:, 1:]


def stack_modes(
    scene: Scene, forecasts: Mapping[int, AgentForecast], horizon: int, *, epsilon: float, min_probability: float = 0.0,
    min_travel: float = CollisionSettings.min_travel,
) -> ForecastModes:
    """Prune each agent's modes and stack the kept ones over the planner's horizon.

    :param scene: the scene (current positions, headings and sizes of the agents)
    :param forecasts: validated forecasts (see ``validate_forecasts``), ego excluded
    :param horizon: N; forecast steps beyond N are ignored
    :param epsilon: probability mass each agent may lose to pruning
    :param min_probability: modes at or below this probability are dropped
    :param min_travel: a mode moving less than this per step keeps its last heading (``headings_along``) [m per step]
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
    headings = headings_along(start, scene.history[rows, -1, 4], positions, min_travel)
    std = None
    if any(forecasts[a].position_std is not None for a in ids):  # a forecast without one is taken as exact
        std = np.concatenate([np.zeros((forecasts[a].num_modes, horizon, 2)) if forecasts[a].position_std is None
                              else forecasts[a].position_std[:, :horizon] for a in ids])[keep]  # fmt: skip
    state_cov = None if scene.state_cov is None else scene.state_cov[rows]
    return ForecastModes(
        agent_id=agent_of_mode[keep],
        mode=mode[keep],
        probability=probability[keep],
        positions=positions,
        headings=headings,
        size=scene.size[rows],
        start=start,
        dropped_mass={agent: float(mass) for agent, mass in zip(ids, dropped)},
        covariance=position_covariance(headings, std, state_cov, scene.dt),
    )
