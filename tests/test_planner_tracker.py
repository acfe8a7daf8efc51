"""The pure-pursuit tracker: its one-point loop against the same law on the array API, and what it drives."""

import numpy as np
import pytest

from planner.lanes import ReferencePath
from planner.model import BicycleModel
from planner.config import TrackerSettings
from planner.tracker import track

TRACKER = TrackerSettings()


def arc_path(radius=30.0):
    straight = np.stack([np.arange(-30.0, 0.0), np.zeros(30)], axis=1)
    theta = np.linspace(0.0, np.pi, int(radius * np.pi) + 1)
    arc = np.stack([radius * np.sin(theta), radius - radius * np.cos(theta)], axis=1)
    points = np.vstack([straight, arc])
    return ReferencePath(points, np.full(len(points), np.inf), np.full(len(points), 4.0), ("l",))


def pure_pursuit_on_arrays(model, state, path, speed, horizon, comfort, max_steering):
    """The tracker's law written on project / sample / steering_for_curvature, one rollout state at a time."""
    controls, current = np.zeros((horizon, 2)), np.asarray(state, float)
    for t in range(horizon):
        acceleration = float(np.clip((speed - current[3]) / TRACKER.speed_time_constant, -comfort, comfort))
        s_now, _ = path.project(current[None, :2])
        target = path.sample(s_now + float(np.clip(current[3], TRACKER.min_lookahead, TRACKER.max_lookahead)))[0][0]
        offset = target - current[:2]
        alpha = np.arctan2(offset[1], offset[0]) - current[2]
        curvature = 2.0 * np.sin(alpha) / max(np.linalg.norm(offset), 1e-6)
        controls[t] = acceleration, float(np.clip(model.steering_for_curvature(curvature), -max_steering, max_steering))
        current = model.step(current, controls[t])
    return controls


@pytest.mark.parametrize("start", [[-20.0, 1.5, 0.0, 20.0], [-5.0, -2.0, 0.2, 8.0], [10.0, 3.0, 0.5, 30.0]])
def test_tracker_equals_pure_pursuit_on_the_k_d_tree_projection(start):
    model, path = BicycleModel(), arc_path()
    controls = track(model, np.array(start), path, 15.0, horizon=30, comfort_acceleration=2.0, max_steering=0.5)
    np.testing.assert_allclose(controls, pure_pursuit_on_arrays(model, start, path, 15.0, 30, 2.0, 0.5), rtol=0, atol=1e-12)


def test_tracker_returns_to_the_path_and_braking_stops():
    model, path = BicycleModel(horizon=60), arc_path()
    state = np.array([-25.0, 2.0, 0.0, 12.0])
    trajectory = model.rollout(state, track(model, state, path, 12.0, horizon=60, comfort_acceleration=2.0, max_steering=0.5))
    _, lateral = path.project(trajectory[-10:, :2])
    assert np.abs(lateral).max() < 1.0  # 2 m off at the start; on the arc pure pursuit cuts the curve by L_d^2 / 2R or so
    braking = model.rollout(state, track(model, state, path, 12.0, horizon=60, comfort_acceleration=2.0, max_steering=0.5, braking=-5.0))
    assert braking[-1, 3] == pytest.approx(0.0, abs=1e-12) and np.all(np.diff(braking[:, 3]) <= 0)
