"""The speed the traffic ahead allows in a lane: per mode, then per agent and lane (the lane choice's speed reference).

Works on the mode samples projected onto a lane's reference path (``planner.lane_choice``).
"""

from __future__ import annotations

import numpy as np

from planner.config import LaneChoiceSettings
from planner.junction import stopping_distance
from planner.modes import ForecastModes


def speed_allowed(s_items, in_lane, crossing, times, *, s_ego: float, speed: float, lane_desired: float, modes: ForecastModes,
                  settings: LaneChoiceSettings, vehicle_length: float, entry: float = np.inf, forecast: int | None = None) -> np.ndarray:  # fmt: skip
    """The speed each kept mode allows in a lane (M,); ``expected_allowance`` combines them per agent.

    A mode of an agent ahead of the ego now that is in the lane ahead of the ego's current
    position at forecast time t (0.2 s, 0.4 s, ...) allows the
    constant speed that brings the ego to ``min_gap + headway * v`` behind it at t:
    ``v = (s_item(t) - s_ego - L - min_gap) / (t + headway)``. A leader at speed v_l settles at
    a gap ``min_gap + headway * v_l``; a car crossing the path only limits the ego at the
    times it is on it, and only while the ego can still stop before it at ``yield_deceleration``.
    The agent's allowance is the expectation over its kept modes (modes never in the lane allow the
    lane's desired speed); the lane's is the smallest over agents.

    A car crossing beyond ``entry``, where the lane the ego is in ends (a junction), is the go / yield
    decision's (``planner.junction``), not the allowance's; nor are the samples after the first
    ``forecast`` (the modes carried on past the forecast, which only that decision reads).

    :param s_items, in_lane, crossing: (M, S) the mode samples' arc length along the path, whether each is in the
        lane, whether it moves across the path; :param times: (S,) the samples' times [s]
    :param vehicle_length: the ego's length [m]
    """
    if modes.count == 0 or len(times) < 2:
        return np.full(modes.count, lane_desired)
    later = slice(1, None)  # t = 0 is the collision constraints' business
    # Only agents ahead now lead: a follower's future positions pass the ego's current one too.
    ahead = in_lane[:, later] & (s_items[:, later] > s_ego) & (s_items[:, :1] > s_ego)
    ahead &= np.arange(1, len(times)) < (len(times) if forecast is None else forecast)
    ahead &= ~(crossing[:, later] & (s_items[:, later] > entry))
    room = s_items[:, later] - s_ego - vehicle_length - settings.min_gap
    stopping = stopping_distance(speed, settings.yield_deceleration)
    # Yield to a crossing car only while the ego can still stop before it at a firm rate;
    # past that point, stopping would leave it in the crossing car's way: it commits.
    ahead &= ~crossing[:, later] | (room >= stopping)
    reach = room / (times[later] + settings.headway)
    return np.clip(np.where(ahead, reach, lane_desired).min(axis=1), 0.0, lane_desired)


def expected_allowance(allowed: np.ndarray, modes: ForecastModes, lane_desired: float, keep: np.ndarray | None = None) -> float:
    """A lane's speed from its modes' allowances (M,): per agent the expectation over its modes
    (those in ``keep``, when given), then the least over agents, at most ``lane_desired``."""
    if modes.count == 0:
        return lane_desired
    keep = np.ones(modes.count, dtype=bool) if keep is None else keep
    agent = modes.agent_index
    mass = np.bincount(agent, weights=modes.probability * keep, minlength=agent.max() + 1)
    expected = np.bincount(agent, weights=modes.probability * allowed * keep, minlength=agent.max() + 1) / np.maximum(mass, 1e-12)
    return float(min(lane_desired, expected[mass > 0].min(initial=lane_desired)))
