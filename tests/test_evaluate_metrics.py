import numpy as np
import pytest

from tnt_plan.evaluate.loop.metrics import driving_metrics, max_lateral_acceleration, min_gap, min_time_to_collision, rms_jerk

DT = 0.1


def straight(x0, speed, steps=50, y=0.0):
    t = np.arange(steps) * DT
    states = np.zeros((steps, 5))
    states[:, 0] = x0 + speed * t
    states[:, 1] = y
    states[:, 2] = speed
    return states


def test_jerk_zero_for_constant_acceleration_and_known_for_a_jerk_ramp():
    t = np.arange(60) * DT
    states = np.zeros((60, 5))
    states[:, 2] = 10 + 2.0 * t  # constant acceleration
    assert rms_jerk(states, DT) == pytest.approx(0.0, abs=1e-9)
    states[:, 2] = 10 + 0.5 * 3.0 * t**2  # jerk 3 m/s^3
    assert rms_jerk(states, DT) == pytest.approx(3.0, rel=1e-6)


def test_lateral_acceleration_on_a_circle():
    radius, speed = 50.0, 10.0
    heading = np.arange(100) * DT * speed / radius
    states = np.zeros((100, 5))
    states[:, 2], states[:, 3], states[:, 4] = speed * np.cos(heading), speed * np.sin(heading), heading
    assert max_lateral_acceleration(states, DT) == pytest.approx(speed**2 / radius, rel=1e-6)


CARS = (5.0, np.array([5.0]))  # ego and other lengths [m]: highway-env's cars


def test_gap_and_ttc_to_a_slower_car_ahead():
    ego = straight(0.0, 20.0)
    lead = straight(30.0, 10.0)[None]
    valid = np.ones((1, 50), dtype=bool)
    # The bumper gap closes from 25 m at 10 m/s: after 9 steps (0.9 s) it is 16 m, so TTC = 1.6 s.
    assert min_gap(ego[:10], lead[:, :10], valid[:, :10], CARS) == pytest.approx(16.0)
    assert min_time_to_collision(ego[:10], lead[:, :10], valid[:, :10], CARS) == pytest.approx(1.6)
    # Driving through the car is an overlap: a negative gap.
    assert min_gap(ego, lead, valid, CARS) == pytest.approx(-5.0)


def test_gaps_use_the_vehicles_own_lengths():
    ego = straight(0.0, 20.0)
    lead = straight(30.0, 20.0)[None]
    valid = np.ones((1, 50), dtype=bool)
    assert min_gap(ego, lead, valid, CARS) == pytest.approx(25.0)
    assert min_gap(ego, lead, valid, (5.0, np.array([12.0]))) == pytest.approx(30.0 - 8.5), "a truck ahead: half of 5 m + half of 12 m"


def test_neighbour_lane_and_opening_gaps_do_not_count():
    ego = straight(0.0, 20.0)
    beside = straight(2.0, 20.0, y=4.0)[None]  # next lane, alongside
    faster_ahead = straight(20.0, 30.0)[None]  # pulling away
    valid = np.ones((1, 50), dtype=bool)
    assert min_gap(ego, beside, valid, CARS) == float("inf")
    assert min_time_to_collision(ego, faster_ahead, valid, CARS) == float("inf")
    assert min_gap(ego, faster_ahead, valid, CARS) == pytest.approx(15.0)
    invalid = np.zeros((1, 50), dtype=bool)
    assert min_gap(ego, straight(10.0, 20.0)[None], invalid, CARS) == float("inf")


def test_driving_metrics_summary_and_bad_shapes():
    ego = straight(0.0, 20.0)
    result = driving_metrics(ego, np.zeros((0, 50, 5)), np.zeros((0, 50), dtype=bool), DT, lengths=(5.0, np.zeros(0)))
    assert result["mean_speed"] == pytest.approx(20.0) and result["distance"] == pytest.approx(20.0 * 4.9)
    assert result["min_ttc"] == float("inf")
    with pytest.raises(ValueError, match="ego"):
        driving_metrics(ego[:, :4], np.zeros((0, 50, 5)), np.zeros((0, 50), dtype=bool), DT, lengths=(5.0, np.zeros(0)))
