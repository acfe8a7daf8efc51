import numpy as np
import pytest

from tnt_plan import Lane, Scene
from tnt_plan.evaluate.prediction.baselines import ConstantSpeedLane, ConstantVelocity


def scene_on_arc():
    # A quarter circle of radius 30 m, then a straight lane continuing it.
    theta = np.linspace(-np.pi / 2, 0.0, 48)
    arc = np.stack([30 * np.cos(theta), 30 + 30 * np.sin(theta)], axis=1)
    straight = np.stack([np.full(60, 30.0), 30.0 + np.arange(60.0)], axis=1)
    history = np.zeros((2, 11, 5))
    history[1, -1] = [0.0, 0.0, 10.0, 0.0, 0.0]  # on the arc's start, heading along it
    return Scene(0.0, 0.1, np.array([0, 1]), 0, history, np.ones((2, 11), bool), np.ones((2, 2)), [Lane("arc", arc), Lane("up", straight)])


def test_constant_velocity_is_exact():
    forecast = ConstantVelocity().predict(scene_on_arc())[1]
    np.testing.assert_allclose(forecast.trajectories[0, -1], [30.0, 0.0])
    np.testing.assert_allclose(forecast.probabilities, [1.0])


def test_constant_velocity_says_its_error_grows_as_an_unknown_acceleration():
    forecast = ConstantVelocity(acceleration_std=2.0).predict(scene_on_arc())[1]
    t = np.arange(1, 31) * 0.1
    np.testing.assert_allclose(forecast.position_std[0], np.stack([t**2, t**2], axis=1))
    assert ConstantVelocity(acceleration_std=0.0).predict(scene_on_arc())[1].position_std.max() == 0.0
    with pytest.raises(ValueError, match="acceleration_std"):
        ConstantVelocity(acceleration_std=-1.0)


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


def test_oracle_matches_the_real_future_when_the_ego_repeats_its_action():
    from tnt_plan.evaluate.prediction.baselines import Oracle
    from tnt_plan.highway import SceneRecorder, make_env

    env = make_env("highway", seed=3, vehicles_count=20)
    recorder = SceneRecorder()
    recorder.reset(env)
    oracle, everyone = Oracle(horizon=10), Oracle(horizon=10, copy_range=1e9)
    oracle.bind(env)
    everyone.bind(env)
    scene = recorder.scene()
    forecasts, exact = oracle.predict(scene), everyone.predict(scene)
    action = np.array([0.0, 0.0], dtype=np.float32)  # zero acceleration and steering, as the copy assumes
    for _ in range(10):
        env.step(action)
        recorder.record(env)
    assert oracle.predict(scene, []) == {}
    ego = scene.current(scene.ego_id)[:2]
    for agent, forecast in forecasts.items():
        np.testing.assert_allclose(exact[agent].trajectories[0, -1], recorder.vehicle(agent).position, atol=1e-9)
        if np.linalg.norm(scene.current(agent)[:2] - ego) <= 60.0:  # the planner's forecast range
            # Leaving out vehicles beyond 200 m of the ego changes the IDM decisions of those near it by millimetres.
            np.testing.assert_allclose(forecast.trajectories[0, -1], recorder.vehicle(agent).position, atol=0.05)
        assert forecast.position_std is not None and forecast.position_std.max() == 0.0  # the true future: no error
