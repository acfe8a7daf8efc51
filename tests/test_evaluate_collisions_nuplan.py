"""The at-fault rule at each of its boundaries: nuPlan's no_ego_at_fault_collisions taxonomy and thresholds,
after the ego's last 2 s (docs/collisions.md). Real highway-env vehicles, stepped until the ego crashes."""

import numpy as np
import pytest
from highway_env.vehicle.kinematics import Vehicle
from test_evaluate_collisions import drive

from tnt_plan.evaluate.loop.collisions import (
    REAR_AXLE, STOPPED_SPEED, CollisionMonitor, front_bumper_on, is_behind, lane_occupancy,
)  # fmt: skip
from tnt_plan.highway import continuous_action, make_env


def braking_to_a_stop(deceleration):
    """The ego's command: brake at ``deceleration`` [m/s^2] and stop there (not roll back)."""
    return lambda ego: max(-deceleration, -ego.speed / 0.1)


def test_the_thresholds_are_nuplans():
    assert STOPPED_SPEED == 0.05  # stopped_speed_threshold of _get_collision_type and is_track_stopped
    assert REAR_AXLE == pytest.approx(1.461 / 5.176)  # is_agent_behind looks from the rear axle: the Pacifica's


@pytest.mark.parametrize("speed, at_fault, kind", [
    (0.04, False, "hit at the front while stopped by 1"),  # a stopped ego: nuPlan's first exemption
    (0.05, False, "hit at the front while stopped by 1"),  # nuPlan's <=
    (0.06, True, "front into stopped 1"),  # moving, into a stopped vehicle
])  # fmt: skip
def test_creeping_into_a_stopped_car_is_at_fault_above_nuplans_stopped_speed(speed, at_fault, kind):
    _, collision, env = drive((50.0, 0, speed), [(55.01, 0, 0.0)])  # 1 cm between the bumpers
    assert env.unwrapped.vehicle.speed == pytest.approx(speed), "the contact is judged at the creeping speed"
    assert (collision.at_fault, collision.kind) == (at_fault, kind)


@pytest.mark.parametrize("speed, at_fault, kind", [
    (0.04, True, "side into stopped 1"),  # a stopped vehicle: at fault, wherever the ego touches it
    (0.06, False, "hit on the side by 1 within its lane"),  # a moving one at the ego's side: lateral, the ego in its lane
])  # fmt: skip
def test_a_vehicle_below_nuplans_stopped_speed_is_stopped(speed, at_fault, kind):
    """The ego passes at 1 m/s, in the middle of its lane, a car that points at its side 2 mm away and creeps."""
    env = make_env("highway", seed=0, lanes_count=2, vehicles_count=0, duration=10)
    road, ego = env.unwrapped.road, env.unwrapped.vehicle
    lane = road.network.get_lane(("0", "1", 0))
    ego.position, ego.heading, ego.speed, ego.lane_index, ego.lane = lane.position(50.0, 0.0), 0.0, 1.0, ("0", "1", 0), lane
    other = Vehicle(road, lane.position(49.0, ego.WIDTH / 2 + Vehicle.LENGTH / 2 + 0.002), heading=-np.pi / 2, speed=speed)
    road.vehicles[:] = [ego, other]
    monitor = CollisionMonitor(env)
    env.step(continuous_action(0.0, 0.0, env))
    monitor.update(env)
    assert ego.crashed
    collision = monitor.classify(env)
    assert (collision.at_fault, collision.kind) == (at_fault, kind)


def test_into_a_moving_car_ahead_is_at_fault():
    _, collision, _ = drive((30.0, 0, 20.0), [(45.0, 0, 10.0)])
    assert collision.at_fault and collision.kind == "front into 1"  # nuPlan's active front


def test_rear_ended_while_driving_on_is_not_at_fault():
    _, collision, _ = drive((50.0, 0, 20.0), [(35.0, 0, 28.0)])
    assert not collision.at_fault and collision.kind == "rear-ended by 1"  # nuPlan's active rear


@pytest.mark.parametrize("braking, at_fault", [(2.0, False), (6.0, False), (6.5, True)])
def test_rear_ended_while_braking_is_at_fault_only_harder_than_the_follower_can(braking, at_fault):
    """The follower (a plain vehicle: the scenario's IDMVehicle.ACC_MAX of 6 m/s^2) hits after more than 1 s of braking."""
    _, collision, env = drive((50.0, 0, 20.0), [(20.0, 0, 28.0)], acceleration=-braking)
    assert env.unwrapped.vehicle.speed > 5.0, "still moving at contact"
    assert collision.at_fault is at_fault
    tail = "after braking {:.1f} m/s^2 (the follower brakes at most 6)" if at_fault else "while braking {:.1f} m/s^2"
    assert collision.kind == "rear-ended by 1 " + tail.format(braking)


@pytest.mark.parametrize("braking, x, at_fault, kind", [
    (4.0, 20.0, False, "rear-ended while stopped by 1"),
    (8.0, 26.5, True, "rear-ended while stopped by 1 after braking 8.0 m/s^2 (the follower brakes at most 6)"),
])  # fmt: skip
def test_rear_ended_after_braking_to_a_stop_is_at_fault_after_a_hard_brake(braking, x, at_fault, kind):
    """From 8 m/s to a stop, then hit about 0.5 s later: the brake is read before the stopped ego's exemption."""
    _, collision, env = drive((50.0, 0, 8.0), [(x, 0, 15.0)], acceleration=braking_to_a_stop(braking))
    assert env.unwrapped.vehicle.speed == pytest.approx(0.0, abs=1e-9)
    assert (collision.at_fault, collision.kind) == (at_fault, kind)


def steering_into_lane_1(ego, y: float = 4.0, within: float = 1.0):
    """Steer from lane 0 (y = 0) towards ``y`` (lane 1's centre: 4), and brake to a stop at 6 m/s^2 (the
    follower's limit, no harder) once ``within`` metres of it: (acceleration, steering)."""
    steering = float(np.clip(0.3 * (y - ego.position[1]) - 1.5 * ego.heading, -0.6, 0.6))
    return (max(-6.0, -ego.speed / 0.1) if abs(y - ego.position[1]) < within else 0.0), steering


@pytest.mark.parametrize("x, at_fault, kind", [
    (24.0, True, "rear-ended while stopped by 1 after cutting into its lane (changing lane)"),  # into lane 1 1.7 s before
    (16.0, False, "rear-ended while stopped by 1"),  # the same cut-in, more than 2 s before the contact
])  # fmt: skip
def test_stopped_just_after_cutting_in_and_rear_ended_is_at_fault(x, at_fault, kind):
    _, collision, env = drive((50.0, 0, 5.0), [(x, 1, 12.0)], control=steering_into_lane_1, steps=60)
    ego = env.unwrapped.vehicle
    assert abs(ego.speed) <= STOPPED_SPEED and ego.lane_index == ("0", "1", 1), "stopped, in lane 1"
    assert (collision.at_fault, collision.kind) == (at_fault, kind)


@pytest.mark.parametrize("ego, x, control, at_fault, kind", [
    ((50.0, 0, 0.0, 1.5), 30.0, None, False, "rear-ended while stopped by 1"),  # there all along: it entered nothing
    ((50.0, 0, 5.0), 22.0, "steer", True, "hit on the side while stopped by 1 after cutting into its lane (changing lane)"),
    ((50.0, 0, 5.0), 10.0, "steer", False, "hit on the side while stopped by 1"),  # the same, more than 2 s before
])  # fmt: skip
def test_stopped_half_in_the_next_lane_is_at_fault_when_it_got_there_within_2_s(ego, x, control, at_fault, kind):
    """The ego stops with 0.5 m of its body in lane 1, its lane index still lane 0's; a car of lane 1 hits it."""
    half_way = (lambda vehicle: steering_into_lane_1(vehicle, y=1.5, within=0.6)) if control else None
    _, collision, env = drive(ego, [(x, 1, 15.0, -0.8)], control=half_way, steps=60)
    assert abs(env.unwrapped.vehicle.speed) <= STOPPED_SPEED and env.unwrapped.vehicle.lane_index == ("0", "1", 0)
    assert (collision.at_fault, collision.kind) == (at_fault, kind)


@pytest.mark.parametrize("ego, other, lanes_count, at_fault, kind", [
    ((50.0, 0, 20.0), (46.0, 1, 20.0), 2, False, "hit on the side by 1 within its lane"),
    ((50.0, 0, 20.0, -1.5), (46.0, 1, 20.0), 2, True, "hit on the side by 1 while off the road"),  # 0.5 m over the edge
    ((50.0, 1, 20.0, 1.5), (46.0, 1, 20.0, -1.0), 3, True, "hit on the side by 1 while across lanes"),  # a car of its own lane
])  # fmt: skip
def test_hit_on_the_side_is_at_fault_when_across_lanes_or_off_the_road(ego, other, lanes_count, at_fault, kind):
    """A car steers into the ego's side; the ego drives straight where it was placed: it entered no lane."""
    steering = -0.03 if other[1] > ego[1] else 0.03
    _, collision, _ = drive(ego, [other], lanes_count=lanes_count, others_steering=[steering])
    assert (collision.at_fault, collision.kind) == (at_fault, kind)


def test_reversing_into_a_car_driving_behind_is_at_fault_unlike_nuplan():
    # nuPlan: the ego not stopped, the other behind and moving: an active rear collision, not at fault.
    _, collision, _ = drive((50.0, 0, -3.0), [(42.0, 0, 1.0)])
    assert collision.at_fault and collision.kind == "back into 1 while reversing at 3.0 m/s"


@pytest.mark.parametrize("angle, behind", [(149.0, False), (151.0, True)])
def test_behind_is_more_than_150_degrees_off_the_heading_from_the_rear_axle(angle, behind):
    env = make_env("highway", seed=0, lanes_count=2, vehicles_count=0)
    ego = env.unwrapped.vehicle
    ego.position, ego.heading = np.array([50.0, 0.0]), 0.3
    axle = ego.position - REAR_AXLE * ego.LENGTH * np.array([np.cos(0.3), np.sin(0.3)])
    other = Vehicle(env.unwrapped.road, axle + 6.0 * np.array([np.cos(0.3 + np.deg2rad(angle)), np.sin(0.3 + np.deg2rad(angle))]))
    assert is_behind(ego, other) is behind
    to_other = other.position - ego.position
    from_the_centre = np.degrees(np.arccos(np.dot([np.cos(0.3), np.sin(0.3)], to_other) / np.linalg.norm(to_other)))
    assert from_the_centre > 150.0, "seen from the centre both are behind: the rear axle decides"


@pytest.mark.parametrize("scenario, lane, x, offset, occupancy", [
    ("highway", ("0", "1", 1), 50.0, 0.99, "in one lane"),  # its corners 1 cm inside the lane's edge
    ("highway", ("0", "1", 1), 50.0, 1.01, "across lanes"),  # 1 cm over, into lane 2
    ("highway", ("0", "1", 0), 50.0, -1.01, "off the road"),  # 1 cm over the road's edge
    ("merge", ("a", "b", 0), 229.0, 0.0, "in one lane"),  # on a lane and the next segment of it
    ("merge", ("a", "b", 0), 229.0, 1.01, "across lanes"),  # ... and on the next segment of the lane beside
])  # fmt: skip
def test_lane_occupancy_reads_the_corners_on_the_lanes(scenario, lane, x, offset, occupancy):
    env = make_env(scenario, seed=0, **({"lanes_count": 3, "vehicles_count": 0} if scenario == "highway" else {}))
    road, ego = env.unwrapped.road, env.unwrapped.vehicle
    on = road.network.get_lane(lane)
    ego.position, ego.heading, ego.lane_index, ego.lane = on.position(x, offset), on.heading_at(x), lane, on
    assert lane_occupancy(env, ego) == occupancy


@pytest.mark.parametrize("place, front", [
    ((5.03, 0.0, 0.0), True),  # 3 cm ahead, as highway-env leaves two cars it pushed apart
    ((5.03, 1.5, 0.0), True),  # ahead, offset: the bumper's corner is the closest part
    ((-2.0, 2.03, 0.0), False),  # 3 cm beside its rear half: the side, not the bumper
    ((0.0, 2.03, 0.0), True),  # beside and level with it: the bumper's end (its front corner) is as close (nuPlan too)
])  # fmt: skip
def test_the_front_bumper_is_on_the_other_when_no_part_of_the_ego_is_closer(place, front):
    env = make_env("highway", seed=0, lanes_count=2, vehicles_count=0)
    ego = env.unwrapped.vehicle
    ego.position, ego.heading = np.array([50.0, 0.0]), 0.0
    x, y, heading = place
    assert front_bumper_on(ego, Vehicle(env.unwrapped.road, np.array([50.0 + x, y]), heading=heading)) is front


def test_a_leader_rolling_back_into_an_ego_that_changed_lane_behind_it_is_not_the_egos_fault():
    # The ego steers into lane 1 behind a car there, stops, and that car rolls back into its front within 2 s of the
    # change: the ego came into the lane behind it, so it cut in front of no one; a stopped ego (nuPlan's first case).
    _, collision, env = drive((50.0, 0, 5.0), [(70.0, 1, -2.0)], control=steering_into_lane_1, steps=60)
    assert env.unwrapped.vehicle.lane_index == ("0", "1", 1) and env.unwrapped.time < 3.0
    assert (collision.at_fault, collision.kind) == (False, "hit at the front while stopped by 1")
