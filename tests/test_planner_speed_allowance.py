"""The speed allowance and gap acceptance on hand-made mode samples (the lane choice around them: test_planner_lane_choice)."""

import numpy as np

from planner.config import LaneChoiceSettings
from planner.gap_acceptance import gap_is_safe
from planner.modes import ForecastModes
from planner.speed_allowance import expected_allowance, speed_allowed

SETTINGS = LaneChoiceSettings()
TIMES = np.arange(16) * 0.2  # the lane choice's samples: now and every 0.2 s for 3 s
LENGTH = 5.0


def modes_at(s_items: np.ndarray, probability, agent_id) -> ForecastModes:
    """Modes whose samples sit at arc lengths ``s_items`` (M, S) along a straight path (only the fields these read)."""
    m = len(s_items)
    return ForecastModes(np.asarray(agent_id), np.arange(m), np.asarray(probability, float), np.zeros((m, 30, 2)), np.zeros((m, 30)),
                         np.tile([5.0, 2.0], (m, 1)), np.zeros((m, 2)))  # fmt: skip


def allow(s_items, modes, speed=25.0, crossing=None, entry=np.inf):
    in_lane = np.ones(s_items.shape, bool)
    crossing = np.zeros(s_items.shape, bool) if crossing is None else crossing
    return speed_allowed(s_items, in_lane, crossing, TIMES, s_ego=0.0, speed=speed, lane_desired=30.0, modes=modes, settings=SETTINGS,
                         vehicle_length=LENGTH, entry=entry)  # fmt: skip


def test_a_leader_allows_the_speed_that_keeps_min_gap_plus_headway_behind_it():
    leader = 40.0 + 20.0 * TIMES[None]  # 40 m ahead at 20 m/s
    modes = modes_at(leader, [1.0], [7])
    # the tightest sample: v = (s(t) - L - min_gap) / (t + headway)
    expected = ((leader[0, 1:] - LENGTH - SETTINGS.min_gap) / (TIMES[1:] + SETTINGS.headway)).min()
    assert allow(leader, modes)[0] == expected and expected < 30.0
    far = 400.0 + 20.0 * TIMES[None]
    assert allow(far, modes_at(far, [1.0], [7]))[0] == 30.0  # too far to limit: the lane's speed


def test_an_agents_allowance_is_the_expectation_over_its_modes_and_the_lane_takes_the_least_agent():
    modes = modes_at(np.zeros((3, 16)), [0.7, 0.3, 1.0], [1, 1, 2])
    assert expected_allowance(np.array([20.0, 10.0, 25.0]), modes, 30.0) == 0.7 * 20.0 + 0.3 * 10.0
    assert expected_allowance(np.array([20.0, 10.0, 25.0]), modes, 30.0, keep=np.array([True, False, True])) == 20.0  # a tree branch


def test_a_crossing_car_beyond_the_entry_is_the_junction_decisions_not_the_allowance():
    crossing_car = np.full((1, 16), 30.0)
    crossing = np.ones((1, 16), bool)
    modes = modes_at(crossing_car, [1.0], [3])
    assert allow(crossing_car, modes, speed=10.0, crossing=crossing)[0] < 30.0  # before any junction it limits the ego
    assert allow(crossing_car, modes, speed=10.0, crossing=crossing, entry=20.0)[0] == 30.0


def test_a_gap_is_unsafe_with_a_likely_car_alongside_and_safe_with_an_unlikely_one():
    alongside = (2.0 + 25.0 * TIMES)[None]  # beside the ego, at its speed
    in_lane = np.ones((1, 16), bool)
    likely, unlikely = modes_at(alongside, [0.9], [4]), modes_at(alongside, [0.05], [4])
    kwargs = dict(s_ego=0.0, speed=25.0, settings=SETTINGS, vehicle_length=LENGTH, dt=0.1)
    assert not gap_is_safe(alongside, in_lane, TIMES, modes=likely, **kwargs)
    assert gap_is_safe(alongside, in_lane, TIMES, modes=unlikely, **kwargs)
    ahead = (60.0 + 25.0 * TIMES)[None]
    assert gap_is_safe(ahead, in_lane, TIMES, modes=modes_at(ahead, [0.9], [4]), **kwargs)
