import numpy as np
import pytest

from tnt_plan import Scene
from tnt_plan.forecast import AgentForecast, ConstantVelocity, Static, TargetSelection, forecast_agents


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


def stack(agents=3, modes=4, steps=30, seed=0):
    rng = np.random.default_rng(seed)
    probabilities = np.sort(rng.dirichlet(np.ones(modes), size=agents), axis=1)[:, ::-1]
    return rng.normal(size=(agents, modes, steps, 2)), probabilities, rng.uniform(0.1, 2.0, size=(agents, modes, steps, 2))


def test_stacked_forecasts_are_what_the_constructor_makes_of_each_row():
    trajectories, probabilities, std = stack()
    selection = TargetSelection(np.zeros((2, 2)), np.array([0.5, 0.5]), np.zeros((1, 2)), np.ones(1))
    made = AgentForecast.stacked([4, 5, 6], trajectories, probabilities, 0.1, std, [None, selection, None])
    for i, (agent, forecast) in enumerate(zip([4, 5, 6], made)):
        one = AgentForecast(agent, trajectories[i], probabilities[i], 0.1, target_selection=[None, selection, None][i], position_std=std[i])
        for name in ("agent_id", "dt", "target_selection"):
            assert getattr(forecast, name) == getattr(one, name) and type(getattr(forecast, name)) is type(getattr(one, name))
        for name in ("trajectories", "probabilities", "position_std"):
            array = getattr(forecast, name)
            assert array.dtype == getattr(one, name).dtype and array.tobytes() == getattr(one, name).tobytes()
            assert not array.flags.writeable, f"{name} is read-only"
            assert not np.shares_memory(array, {"trajectories": trajectories, "probabilities": probabilities, "position_std": std}[name])
        assert forecast.shifted(3).trajectories.tobytes() == one.shifted(3).trajectories.tobytes()
    assert AgentForecast.stacked([1, 2, 3], trajectories, probabilities)[2].position_std is None


@pytest.mark.parametrize(
    "spoil, message",
    [
        (lambda t, p, s: (t.__setitem__((1, 2, 3, 0), np.nan), p, s), "agent 2: trajectories contain NaN"),
        (lambda t, p, s: (t, p[:, ::-1], s), "agent 1: probabilities must be sorted"),
        (lambda t, p, s: (t, p * np.array([[1.0], [1.0], [0.9]]), s), "agent 3: probabilities must sum to 1"),
        (lambda t, p, s: (t, p, -s), "agent 1: position_std must be finite and non-negative"),
        (lambda t, p, s: (t[..., :1], p, s), "agent 1: trajectories must have shape"),
    ],
)
def test_a_bad_row_of_a_stack_is_named_as_the_constructor_names_it(spoil, message):
    trajectories, probabilities, std = stack()
    spoiled = spoil(trajectories, probabilities, std)
    trajectories = trajectories if spoiled[0] is None else spoiled[0]
    with pytest.raises(ValueError, match=message):
        AgentForecast.stacked([1, 2, 3], trajectories, spoiled[1], 0.1, spoiled[2])


def test_a_sum_near_the_tolerance_is_left_to_the_constructor():
    trajectories, probabilities, _ = stack(agents=2)
    probabilities[1, 0] += 0.7e-4  # within the constructor's 1e-4, outside the stack's sure half
    made = AgentForecast.stacked([1, 2], trajectories, probabilities)
    assert [f.agent_id for f in made] == [1, 2] and made[1].probabilities.tobytes() == probabilities[1].tobytes()


def test_stacked_forecasts_may_take_a_predictors_own_arrays_as_their_read_only_copies():
    trajectories, probabilities, std = stack()
    made = AgentForecast.stacked([1, 2, 3], trajectories, probabilities, 0.1, std, copy=False)
    assert np.shares_memory(made[1].trajectories, trajectories) and not trajectories.flags.writeable
    assert not made[0].position_std.flags.writeable and not made[2].probabilities.flags.writeable
    single = AgentForecast.stacked([1], np.zeros((1, 2, 5, 2), dtype=np.float32), np.array([[0.5, 0.5]]), copy=False)[0]
    assert single.trajectories.dtype == np.float64, "anything but float64 is copied, as the constructor copies it"
