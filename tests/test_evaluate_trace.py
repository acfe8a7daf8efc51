"""loop.trace: one episode step by step, and metrics.gap_ahead beneath it."""

from __future__ import annotations

import numpy as np
import pytest

from tnt_plan.evaluate.loop.metrics import gap_ahead, time_to_collision
from tnt_plan.evaluate.loop.trace import StepLog, episode_trace


def tracks(steps: int = 5):
    """The ego at 10 m/s along x from 0; a stopped car 20 m ahead in its lane, one 20 m behind, one 20 m ahead a lane over."""
    t = np.arange(steps) * 0.1
    ego = np.zeros((steps, 5))
    ego[:, 0], ego[:, 2] = 10.0 * t, 10.0
    others = np.zeros((3, steps, 5))
    others[0, :, 0], others[1, :, 0] = 20.0, -20.0
    others[2, :, 0], others[2, :, 1] = 20.0, 4.0
    return ego, others, np.ones((3, steps), bool), (np.array([5.0, 2.0]), np.tile([5.0, 2.0], (3, 1)))


def test_the_gap_ahead_is_to_the_nearest_car_in_front_in_the_lane_band():
    ego, others, valid, sizes = tracks()
    gap = gap_ahead(ego, others, valid, (5.0, sizes[1][:, 0]))
    np.testing.assert_allclose(gap, 15.0 - 10.0 * np.arange(5) * 0.1)  # bumper to bumper, closing at 10 m/s
    valid[0] = False
    assert np.all(np.isinf(gap_ahead(ego, others, valid, (5.0, sizes[1][:, 0]))))  # behind and beside do not count
    assert gap_ahead(ego, others[:0], valid[:0], (5.0, sizes[1][:0, 0])).shape == (5,)


class Vehicle:
    def __init__(self, action):
        self.action = action


class Env:
    def __init__(self, action):
        self.unwrapped = type("Unwrapped", (), {"vehicle": Vehicle(action)})()


class Plan:
    junction, fallback = "yield", False


def test_the_trace_holds_every_state_and_step_and_no_infinity():
    ego, others, valid, sizes = tracks()
    log = StepLog()
    for _ in range(4):
        log.add(Env({"acceleration": -1.5, "steering": 0.01}), Plan())
    trace = episode_trace(log, ego, others, valid, sizes, 0.1, time_to_collision(ego, sizes[0], others, sizes[1], valid))
    assert len(trace["time"]) == len(trace["speed"]) == len(trace["gap_ahead"]) == len(trace["ttc"]) == 5
    assert trace["acceleration"] == [-1.5] * 4 and trace["junction"] == ["yield"] * 4 and trace["fallback"] == [False] * 4
    assert trace["ttc"][0] == pytest.approx(1.5, abs=0.1)  # 15 m at 10 m/s closing, on nuPlan's 0.1 s grid
    assert trace["speed"] == [10.0] * 5
    valid[0] = False
    trace = episode_trace(log, ego, others, valid, sizes, 0.1, time_to_collision(ego, sizes[0], others, sizes[1], valid))
    assert trace["gap_ahead"] == [None] * 5 and trace["ttc"] == [None] * 5  # JSON holds no infinity
    idm = StepLog()
    idm.add(Env({"acceleration": 0.3}))
    assert idm.junction == [None] and idm.steering == [None]  # the IDM ego: no plan, and what highway-env did not say is None
    with pytest.raises(ValueError, match="steps logged"):
        episode_trace(StepLog(acceleration=[0.0] * 6), ego, others, valid, sizes, 0.1, np.full(5, np.inf))
    with pytest.raises(ValueError, match="one value per recorded state"):
        episode_trace(log, ego, others, valid, sizes, 0.1, np.full(4, np.inf))


def test_driving_metrics_read_a_given_ttc_as_their_own():
    from tnt_plan.evaluate.loop.metrics import driving_metrics

    ego, others, valid, sizes = tracks()
    ttc = time_to_collision(ego, sizes[0], others, sizes[1], valid)
    assert driving_metrics(ego, others, valid, 0.1, sizes=sizes, ttc=ttc) == driving_metrics(ego, others, valid, 0.1, sizes=sizes)
    with pytest.raises(ValueError, match="one value per ego state"):
        driving_metrics(ego, others, valid, 0.1, sizes=sizes, ttc=ttc[:-1])
