"""A pure-pursuit lane tracker on the bicycle model: the planner's first guess and its fallback."""

from __future__ import annotations

import numpy as np

from planner.lanes import ReferencePath
from planner.model import CONTROL_SIZE, BicycleModel

# Pure pursuit's look-ahead distance is the speed times 1 s, within these bounds [m].
MIN_LOOKAHEAD = 4.0
MAX_LOOKAHEAD = 15.0
SPEED_TIME_CONSTANT = 1.0  # s; the tracker closes a speed error at (error / this), within +-comfort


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
    :return: (horizon, 2) controls
    """
    controls = np.zeros((horizon, CONTROL_SIZE))
    current = np.asarray(state, dtype=float).copy()
    for t in range(horizon):
        velocity = current[3]
        if braking is not None:
            acceleration = max(braking, -max(velocity, 0.0) / model.dt)
        else:
            acceleration = float(np.clip((speed - velocity) / SPEED_TIME_CONSTANT, -comfort_acceleration, comfort_acceleration))
        steering = 0.0
        if path is not None:
            s_now, _ = path.project(current[None, :2])
            lookahead = float(np.clip(velocity, MIN_LOOKAHEAD, MAX_LOOKAHEAD))
            target, _, _ = path.sample(s_now + lookahead)
            offset = target[0] - current[:2]
            alpha = np.arctan2(offset[1], offset[0]) - current[2]
            curvature = 2.0 * np.sin(alpha) / max(np.linalg.norm(offset), 1e-6)
            steering = float(np.clip(model.steering_for_curvature(curvature), -max_steering, max_steering))
        controls[t] = acceleration, steering
        current = model.step(current, controls[t])
    return controls
