"""Gap acceptance: whether a lane change leaves every likely mode its gap (the lane choice refuses a change otherwise)."""

from __future__ import annotations

import numpy as np

from planner.config import LaneChoiceSettings
from planner.modes import ForecastModes


def gap_is_safe(s_items, in_lane, times, *, s_ego: float, speed: float, modes: ForecastModes, settings: LaneChoiceSettings,
                vehicle_length: float, dt: float) -> bool:  # fmt: skip
    """Whether no likely mode in the lane comes within the required gap of the ego.

    A mode that starts ahead of the ego need only stay ahead of the ego braking at
    ``yield_deceleration`` (the lane's speed allowance then slows the ego behind it); one
    beside or behind must keep its gap from the ego at constant speed, ``headway`` times the
    speed it closes at, as a follower must not be made to brake hard.

    :param s_items, in_lane: (M, S) the mode samples' arc length along the path and whether each overlaps the lane;
        :param times: (S,) the samples' times [s]
    :param vehicle_length: the ego's length [m]; :param dt: the planner's step [s]
    """
    if modes.count == 0:
        return True
    s = settings
    bumpers = vehicle_length + s.min_gap
    gap = s_items - (s_ego + speed * times)  # centre to centre, the ego at constant speed
    braking_time = np.minimum(times, speed / s.yield_deceleration)
    braked = s_items - (s_ego + speed * braking_time - 0.5 * s.yield_deceleration * braking_time**2)
    item_speed = (s_items[:, -1] - s_items[:, 0]) / max(times[-1], dt)
    rear = bumpers + s.headway * np.maximum(item_speed - speed, 0.0)
    leads = gap[:, :1] >= bumpers  # ahead now, bumper to bumper
    close = np.where(leads, braked < bumpers, (gap < bumpers) & (gap > -rear[:, None]))
    likely = modes.probability >= s.check_probability
    return not np.any(close & in_lane & likely[:, None])
