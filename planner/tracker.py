"""A pure-pursuit lane tracker on the bicycle model: the planner's first guess and its fallback."""

from __future__ import annotations

import math

import numpy as np

from planner.config import TrackerSettings
from planner.lanes import ReferencePath
from planner.model import CONTROL_SIZE, BicycleModel



def track(
    model: BicycleModel,
    state: np.ndarray,
    path: ReferencePath | None,
    speed: float,
    *,
    horizon: int,
    comfort_acceleration: float,
    max_steering: float,
    braking: float | None = None,
    settings: TrackerSettings | None = None,
) -> np.ndarray:
    """Controls of a pure-pursuit tracker along ``path`` (straight ahead without one), run on the model.

    :param model: the vehicle model the controls are rolled out on
    :param state: start state [x, y, heading, speed]
    :param path: lane to track, or None
    :param speed: speed to approach at up to ``comfort_acceleration`` (ignored when braking)
    :param horizon: controls to return
    :param comfort_acceleration: the largest speed change per second when not braking [m/s^2]
    :param max_steering: steering bound [rad]
    :param braking: brake to a stop at this (negative) acceleration instead [m/s^2]
    :param settings: the look-ahead bounds and the speed time constant
    :return: (horizon, 2) controls
    """
    s = settings or TrackerSettings()
    controls = np.zeros((horizon, CONTROL_SIZE))
    x, y, heading, velocity = (float(value) for value in np.asarray(state, dtype=float).reshape(4))
    vertex = None  # the path vertex nearest to the last state: each projection starts there
    for t in range(horizon):
        if braking is not None:
            acceleration = max(braking, -max(velocity, 0.0) / model.dt)
        else:
            acceleration = min(max((speed - velocity) / s.speed_time_constant, -comfort_acceleration), comfort_acceleration)
        steering = 0.0
        if path is not None:
            s_now, _, vertex = path.project_point(x, y, vertex)
            target_x, target_y = path.point_at(s_now + min(max(velocity, s.min_lookahead), s.max_lookahead))
            offset_x, offset_y = target_x - x, target_y - y
            alpha = math.atan2(offset_y, offset_x) - heading
            curvature = 2.0 * math.sin(alpha) / max(math.sqrt(offset_x * offset_x + offset_y * offset_y), 1e-6)
            steering = min(max(model.steering_for_curvature_value(curvature), -max_steering), max_steering)
        controls[t] = acceleration, steering
        x, y, heading, velocity = model.step_values(x, y, heading, velocity, acceleration, steering)
    return controls
