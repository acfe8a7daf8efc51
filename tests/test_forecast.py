import numpy as np
import pytest

from tnt_plan import Scene
from tnt_plan.forecast import ConstantVelocity, Static, forecast_agents


def moving_scene():
    history = np.zeros((3, 11, 5))
    history[1, -1] = [0.0, 0.0, 10.0, 0.0, 0.0]
    history[2, -1] = [5.0, 4.0, 0.0, -2.0, -np.pi / 2]
    return Scene(0.0, 0.1, np.array([7, 8, 9]), 7, history, np.ones((3, 11), bool), np.ones((3, 2)), [])


def test_forecast_agents_are_all_but_the_ego_unless_named():
    scene = moving_scene()
    assert forecast_agents(scene, None) == [8, 9]
    assert forecast_agents(scene, [9]) == [9]
    assert forecast_agents(scene, []) == []


def test_constant_velocity_is_exact():
    forecast = ConstantVelocity().predict(moving_scene())[8]
    np.testing.assert_allclose(forecast.trajectories[0, -1], [30.0, 0.0])
    np.testing.assert_allclose(forecast.probabilities, [1.0])


def test_constant_velocity_says_its_error_grows_as_an_unknown_acceleration():
    forecast = ConstantVelocity(acceleration_std=2.0).predict(moving_scene())[8]
    t = np.arange(1, 31) * 0.1
    np.testing.assert_allclose(forecast.position_std[0], np.stack([t**2, t**2], axis=1))
    assert ConstantVelocity(acceleration_std=0.0).predict(moving_scene())[8].position_std.max() == 0.0
    with pytest.raises(ValueError, match="acceleration_std"):
        ConstantVelocity(acceleration_std=-1.0)


def test_static_holds_every_vehicle_where_it_is():
    forecasts = Static(horizon=5).predict(moving_scene())
    assert sorted(forecasts) == [8, 9]
    np.testing.assert_array_equal(forecasts[9].trajectories[0], np.tile([5.0, 4.0], (5, 1)))
    np.testing.assert_array_equal(forecasts[8].probabilities, [1.0])
