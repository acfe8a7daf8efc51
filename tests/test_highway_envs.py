import numpy as np
import pytest

from tnt_plan.highway import DT, SCENARIOS, continuous_action, ego_destination, ego_route, find_scenario, hand_ego_to_idm, make_env


@pytest.mark.parametrize("scenario", list(SCENARIOS))
def test_every_scenario_steps_with_continuous_actions(scenario):
    env = make_env(scenario, seed=0)
    unwrapped = env.unwrapped
    assert unwrapped.config["policy_frequency"] == 10
    assert unwrapped.config["simulation_frequency"] % 10 == 0
    assert type(unwrapped.action_type).__name__ == "ContinuousAction"
    start = unwrapped.vehicle.position.copy()
    for action in ([0.5, 0.0], [0.0, 0.1], [-0.2, -0.1]):
        env.step(np.array(action, dtype=np.float32))
    assert unwrapped.time == pytest.approx(3 * DT)
    assert not np.allclose(unwrapped.vehicle.position, start)
    frame = env.render()
    assert frame.ndim == 3 and len(np.unique(frame.reshape(-1, 3), axis=0)) > 3, "a drawn frame, not a blank one"
    env.close()


def test_unknown_scenario_lists_known_ones():
    with pytest.raises(ValueError, match="highway.*merge.*roundabout.*intersection.*exit"):
        make_env("parking")


def test_a_misspelt_scenario_or_setting_is_refused_with_the_close_matches():
    with pytest.raises(ValueError, match="'roundabot'.*did you mean 'roundabout'"):
        make_env("roundabot")
    with pytest.raises(ValueError, match="'lanes_cont'.*did you mean lanes_count"):
        make_env("highway", lanes_cont=4)


def test_every_scenario_keeps_its_settings_in_the_registry():
    """One home per scenario: its env, its closed-loop traffic, its data-generation length and ranges, its screen."""
    for name, scenario in SCENARIOS.items():
        assert find_scenario(name) is scenario and scenario.name == name
        assert scenario.closed_loop["duration"] > 0 and scenario.data_duration > 0
        assert {"screen_width", "screen_height"} <= set(scenario.screen)
        env = make_env(name, **scenario.closed_loop, **scenario.screen)  # every setting is one the env takes
        assert isinstance(env.unwrapped, scenario.env_class)
        env.close()
    assert [n for n, s in SCENARIOS.items() if s.data_ranges] == ["highway", "exit"]


def test_config_overrides_and_frequency_check():
    env = make_env("highway", seed=1, lanes_count=2, vehicles_count=5, duration=3)
    assert env.unwrapped.config["lanes_count"] == 2
    assert len(env.unwrapped.road.network.graph["0"]["1"]) == 2
    with pytest.raises(ValueError, match="simulation_frequency"):
        make_env("highway", simulation_frequency=15)


def test_seed_reproduces_traffic():
    a = make_env("highway", seed=5).unwrapped
    b = make_env("highway", seed=5).unwrapped
    np.testing.assert_allclose([v.position for v in a.road.vehicles], [v.position for v in b.road.vehicles])


def test_intersection_destination_is_kept_and_routable():
    env = make_env("intersection", seed=2)
    destination = ego_destination(env)
    assert destination in {"o1", "o2", "o3"}
    route = ego_route(env)
    assert route[0] == env.unwrapped.vehicle.lane_index and route[-1][1] == destination


def test_idm_ego_drives_itself_along_its_route():
    env = make_env("roundabout", seed=0)
    ego = hand_ego_to_idm(env)
    assert env.unwrapped.vehicle is ego and ego in env.unwrapped.road.vehicles
    assert ego.route[-1][1] == "nxr"
    for _ in range(30):
        env.step(np.array([-1.0, 1.0], dtype=np.float32))  # ignored: IDM decides
    assert ego.speed > 1.0 and not ego.crashed


def test_continuous_action_mapping():
    env = make_env("highway", seed=0)
    assert env.unwrapped.action_type.acceleration_range == (-6.0, 5.0), "the ego brakes as hard as highway-env's drivers"
    np.testing.assert_allclose(continuous_action(0.0, 0.0, env), [1.0 / 11.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(continuous_action(-6.0, 0.0, env), [-1.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(continuous_action(5.0, np.pi / 4, env), [1.0, 1.0], atol=1e-6)
    np.testing.assert_allclose(continuous_action(100.0, -10.0, env), [1.0, -1.0])


def test_intersection_ego_predicts_its_path_like_highway_env_without_copying_the_road():
    from highway_env.vehicle.kinematics import Vehicle

    env = make_env("intersection", seed=3)
    ego = env.unwrapped.vehicle
    times = np.arange(0.25, 3.0, 0.25)
    for _ in range(3):
        for _ in range(5):
            env.step(np.array([0.4, 0.3], dtype=np.float32))
        fast, reference = ego.predict_trajectory_constant_speed(times), Vehicle.predict_trajectory_constant_speed(ego, times)
        np.testing.assert_array_equal(np.array(fast[0]), np.array(reference[0]))
        np.testing.assert_array_equal(np.array(fast[1]), np.array(reference[1]))
        assert abs(reference[1][-1] - ego.heading) > 0.01, "the steering is held, so the path turns"
    position = ego.position.copy()
    ego.predict_trajectory_constant_speed(times)
    np.testing.assert_array_equal(ego.position, position)
    env.close()


def test_the_intersection_tunes_its_own_drivers_not_every_later_envs():
    from highway_env.vehicle.behavior import IDMVehicle

    before = (IDMVehicle.DISTANCE_WANTED, IDMVehicle.COMFORT_ACC_MAX, IDMVehicle.COMFORT_ACC_MIN)
    env = make_env("intersection", seed=0)
    traffic = [v for v in env.unwrapped.road.vehicles if v is not env.unwrapped.vehicle]
    assert traffic and all(v.DISTANCE_WANTED == 7 and v.COMFORT_ACC_MIN == -3 for v in traffic)
    assert (IDMVehicle.DISTANCE_WANTED, IDMVehicle.COMFORT_ACC_MAX, IDMVehicle.COMFORT_ACC_MIN) == before
    assert hand_ego_to_idm(env).DISTANCE_WANTED == 7, "the IDM ego drives like the intersection's traffic"
    env.close()


@pytest.mark.parametrize("scenario", list(SCENARIOS))
def test_the_connected_lanes_neighbour_search_is_on_by_default_and_can_be_switched_off(scenario):
    env = make_env(scenario, seed=0)
    assert env.unwrapped.config["neighbour_vehicles_connected_lanes"] is True
    assert env.unwrapped.road.neighbour_vehicles_connected_lanes is True, "highway-env's reset sets it on the road"
    env.close()
    env = make_env(scenario, seed=0, neighbour_vehicles_connected_lanes=False)
    assert env.unwrapped.road.neighbour_vehicles_connected_lanes is False
    env.reset(seed=1)
    assert env.unwrapped.road.neighbour_vehicles_connected_lanes is False, "a new episode keeps the caller's choice"
    env.close()


@pytest.mark.parametrize("driver", ["IDMVehicle", "DefensiveVehicle"])
def test_a_drawn_intersection_driver_is_tuned_on_a_subclass_of_its_own(driver):
    """``tnt-plan generate`` draws the intersection's driver class: highway-env's tuning must stay on the intersection's."""
    from highway_env import utils

    base = utils.class_from_path(f"highway_env.vehicle.behavior.{driver}")
    before = (base.DISTANCE_WANTED, base.COMFORT_ACC_MAX, base.COMFORT_ACC_MIN)
    env = make_env("intersection", seed=0, other_vehicles_type=f"highway_env.vehicle.behavior.{driver}")
    traffic = [v for v in env.unwrapped.road.vehicles if v is not env.unwrapped.vehicle]
    assert traffic and all(isinstance(v, base) and v.DISTANCE_WANTED == 7 and v.COMFORT_ACC_MIN == -3 for v in traffic)
    assert (base.DISTANCE_WANTED, base.COMFORT_ACC_MAX, base.COMFORT_ACC_MIN) == before
    env.close()
