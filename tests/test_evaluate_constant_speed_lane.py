import numpy as np

from tnt_plan import Lane, Scene
from tnt_plan.evaluate.prediction.constant_speed_lane import ConstantSpeedLane


def scene_on_arc():
    # A quarter circle of radius 30 m, then a straight lane continuing it.
    theta = np.linspace(-np.pi / 2, 0.0, 48)
    arc = np.stack([30 * np.cos(theta), 30 + 30 * np.sin(theta)], axis=1)
    straight = np.stack([np.full(60, 30.0), 30.0 + np.arange(60.0)], axis=1)
    history = np.zeros((2, 11, 5))
    history[1, -1] = [0.0, 0.0, 10.0, 0.0, 0.0]  # on the arc's start, heading along it
    return Scene(0.0, 0.1, np.array([0, 1]), 0, history, np.ones((2, 11), bool), np.ones((2, 2)), [Lane("arc", arc), Lane("up", straight)])


def test_constant_speed_lane_follows_the_curve_and_its_successor():
    forecast = ConstantSpeedLane().predict(scene_on_arc())[1]
    path = forecast.trajectories[0]
    travelled = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    assert abs(travelled[-1] - 29.0) < 1.0, "30 m at 10 m/s in 3 s, measured along the path"
    assert np.all(np.abs(np.linalg.norm(path[:25] - [0.0, 30.0], axis=1) - 30.0) < 0.3), "on the arc"


def test_constant_speed_lane_falls_back_off_lane():
    scene = scene_on_arc()
    history = scene.history.copy()
    history[1, -1] = [100.0, -50.0, 5.0, 0.0, 0.0]
    far = Scene(0.0, 0.1, scene.agent_ids, 0, history, scene.valid, scene.size, scene.lanes)
    np.testing.assert_allclose(ConstantSpeedLane().predict(far)[1].trajectories[0, -1], [115.0, -50.0])
