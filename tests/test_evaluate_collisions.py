import json
from pathlib import Path

import numpy as np
import pytest
from highway_env.vehicle.kinematics import Vehicle

from tnt_plan.cli import main
from tnt_plan.evaluate.loop.aggregate import aggregate
from tnt_plan.evaluate.loop.closed_loop import EpisodeTask, run_episode
from tnt_plan.evaluate.loop.collisions import CollisionMonitor, follower_braking_limit, polygon_gap
from tnt_plan.highway import continuous_action, make_env

OLD_REPORT = Path(__file__).resolve().parents[1] / "docs" / "results" / "drive_previous" / "intersection_mpc_tnt.json"  # driven before the split
NEW_KEYS = ("collision_at_fault", "collision_kind", "collision_with", "background_collision", "background_crashed_vehicles")


def drive(ego: tuple, others: list[tuple], acceleration=0.0, steering=0.0, steps=40, lanes_count=2, others_steering=(),
          control=None):  # fmt: skip
    """A straight highway of ``lanes_count`` lanes with only the ego and ``others`` (plain vehicles: they hold
    their speed and steering), each placed as (x [m], lane, speed [m/s][, lateral offset from the lane's
    centre, m]); the ego acts until it crashes: ``acceleration`` is a number or a function of the ego.
    The ego may brake at up to 10 m/s^2 here (the project's ego: 6).

    :param others_steering: the others' constant steering [rad], in their order (none: straight)
    :param control: a function of the ego giving its (acceleration, steering), instead of the two
    :return: (the monitor, its Collision or None, the env)
    """
    env = make_env("highway", seed=0, lanes_count=lanes_count, vehicles_count=0, duration=10)
    env.unwrapped.action_type.acceleration_range = (-10.0, 5.0)
    road, ego_vehicle = env.unwrapped.road, env.unwrapped.vehicle

    def place(vehicle, x, lane_id, speed, offset=0.0):
        lane = road.network.get_lane(("0", "1", lane_id))
        vehicle.position, vehicle.heading, vehicle.speed = lane.position(x, offset), lane.heading_at(x), speed
        vehicle.lane_index, vehicle.lane = ("0", "1", lane_id), lane
        return vehicle

    place(ego_vehicle, *ego)
    road.vehicles[:] = [ego_vehicle] + [place(Vehicle(road, np.zeros(2)), *other) for other in others]
    for vehicle, steer in zip(road.vehicles[1:], others_steering):
        vehicle.act({"acceleration": 0.0, "steering": steer})  # a plain Vehicle repeats its last action
    monitor = CollisionMonitor(env)
    for _ in range(steps):
        if control is not None:
            command = control(ego_vehicle)
        else:
            command = (acceleration(ego_vehicle) if callable(acceleration) else acceleration, steering)
        env.step(continuous_action(*command, env))
        monitor.update(env)
        if ego_vehicle.crashed:
            return monitor, monitor.classify(env), env
    return monitor, None, env


def test_rear_ended_while_stopped_is_not_at_fault():
    monitor, collision, _ = drive((50.0, 0, 0.0), [(35.0, 0, 15.0)])
    assert collision is not None and not collision.at_fault
    assert collision.kind == "rear-ended while stopped by 1" and collision.others == (1,)
    assert monitor.background_crashed_vehicles == 0, "the car that hit the ego is no background crash"


def test_front_into_a_stopped_car_is_at_fault():
    _, collision, _ = drive((30.0, 0, 15.0), [(50.0, 0, 0.0)])
    assert collision.at_fault and collision.kind == "front into stopped 1"


def test_changing_lane_into_a_car_beside_is_at_fault():
    # The car 2 m behind: its front meets the ego's side, which the ego steers into its lane.
    _, collision, env = drive((50.0, 0, 20.0), [(48.0, 1, 20.0)], steering=0.05)
    assert collision.at_fault and collision.kind == "hit on the side by 1 while changing lane"
    assert polygon_gap(env.unwrapped.vehicle.polygon(), env.unwrapped.road.vehicles[1].polygon()) < 0.25


def test_backing_into_a_car_behind_is_at_fault():
    _, collision, _ = drive((50.0, 0, -3.0), [(42.0, 0, 0.0)])
    assert collision.at_fault and collision.kind == "back into 1 while reversing at 3.0 m/s"


def test_background_cars_touching_are_counted_and_the_ego_is_not_crashed():
    monitor, collision, env = drive((0.0, 0, 20.0), [(120.0, 1, 0.0), (100.0, 1, 15.0)], steps=20)
    assert collision is None and not env.unwrapped.vehicle.crashed
    assert monitor.background_collision and monitor.background_crashed_vehicles == 2


def test_a_follower_brakes_at_most_at_its_acc_max_not_at_idms_comfortable_deceleration():
    highway, intersection = make_env("highway", seed=0), make_env("intersection", seed=0)
    assert follower_braking_limit(highway) == 6.0  # the scenario's IDMVehicle.ACC_MAX, not -COMFORT_ACC_MIN (5)
    assert follower_braking_limit(intersection) == 6.0  # the intersection's drivers: COMFORT_ACC_MIN -3, ACC_MAX 6
    car = intersection.unwrapped.road.vehicles[1]
    assert follower_braking_limit(intersection, car) == type(car).ACC_MAX == 6.0 and type(car).COMFORT_ACC_MIN == -3.0
    assert follower_braking_limit(highway, Vehicle(highway.unwrapped.road, np.zeros(2))) == 6.0  # no ACC_MAX: the scenario's


@pytest.mark.parametrize("policy, predictor", [("idm", "none"), ("mpc", "cv")])
def test_run_episode_reports_the_collision_keys(policy, predictor):
    result = run_episode(EpisodeTask("highway", 0, policy, predictor, steps=2))
    assert {key: result[key] for key in NEW_KEYS} == {
        "collision_at_fault": False, "collision_kind": None, "collision_with": None, "background_collision": False,
        "background_crashed_vehicles": 0,
    }  # fmt: skip
    summary = aggregate([result])
    assert summary["at_fault_collision_rate"] == summary["not_at_fault_collision_rate"] == summary["background_collision_rate"] == 0.0


def test_an_intersection_crash_of_the_idm_ego_is_classified_with_the_recorders_ids():
    # Seed 2: the IDM ego turns left across a car coming straight from its left and hits its side.
    result = run_episode(EpisodeTask("intersection", 2, "idm", "none"))
    assert result["collision"] and result["collision_at_fault"]
    assert result["collision_kind"] == f"front into {result['collision_with'][0]}" and result["collision_with"] == [6]
    assert json.loads(json.dumps(result))["collision_with"] == [6], "the report's ids survive JSON"


def test_reports_from_before_the_split_read_as_unknown(tmp_path, capsys):
    old = json.loads(OLD_REPORT.read_text())  # driven before collisions were classified
    assert "collision_at_fault" not in old["episodes"][0] and old["aggregate"]["collision_rate"] > 0
    summary = aggregate(old["episodes"])
    assert summary["collision_rate"] == old["aggregate"]["collision_rate"]
    assert summary["at_fault_collision_rate"] is None and summary["background_collision_rate"] is None
    # A report extended after the change mixes old and new episodes: unknown, not a rate over some of them.
    new = [{**e, "collision": False, **dict.fromkeys(NEW_KEYS, False)} for e in old["episodes"][:2]]
    assert aggregate([*old["episodes"], *new])["at_fault_collision_rate"] is None
    assert aggregate(new)["at_fault_collision_rate"] == 0.0
    assert main(["drive-report", str(OLD_REPORT), "--plot", str(tmp_path / "old.png")]) == 0
    row = capsys.readouterr().out.splitlines()[-1]
    assert f"| n/a / {100 * summary['collision_rate']:.0f} % | n/a |" in row
