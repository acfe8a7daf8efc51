"""planner.forecasting: whom the planner asks about, and the fallback when its predictor fails."""

from __future__ import annotations

import numpy as np
import pytest

from planner import PlannerConfig
from planner.errors import PlanningError
from planner.forecasting import agents_to_forecast, check_forecasts_reach, predict_or_fall_back
from tnt_plan.forecast import ConstantVelocity
from tnt_plan.scene import Scene


def scene_with_agents_at(xs: list[float]) -> Scene:
    """The ego at x = 0 and one agent at each x, all at 10 m/s along x."""
    history = np.zeros((1 + len(xs), 11, 5))
    history[:, :, 0] = (np.arange(11) - 10.0) + np.array([0.0, *xs])[:, None]
    history[:, :, 2] = 10.0
    return Scene(0.0, 0.1, np.arange(1 + len(xs)), 0, history, np.ones(history.shape[:2], bool), np.tile([5.0, 2.0], (1 + len(xs), 1)), [])


def test_only_agents_within_the_forecast_range_are_asked_about():
    scene = scene_with_agents_at([20.0, -59.0, 61.0, 200.0])
    assert agents_to_forecast(scene, scene.current(0), None, PlannerConfig(forecast_range=60.0)) == [1, 2]


def test_an_agent_that_cannot_reach_the_ego_plan_is_left_out():
    scene = scene_with_agents_at([20.0, -59.0])
    intended = np.stack([10.0 + np.arange(1, 31), np.zeros(30)], axis=1)  # the ego ahead, at 10 m/s
    config = PlannerConfig(reach_acceleration=5.0)
    assert agents_to_forecast(scene, scene.current(0), intended, config) == [1]  # 59 m behind at the same speed: never there
    assert agents_to_forecast(scene, scene.current(0), None, config) == [1, 2]  # no last plan: everyone in range


class Raising:
    def predict(self, scene, agent_ids=None):
        raise RuntimeError("no GPU")


def test_a_failing_predictor_is_replaced_by_the_fallback_and_the_reason_kept():
    scene, config = scene_with_agents_at([20.0]), PlannerConfig()
    forecasts, fault = predict_or_fall_back(Raising(), ConstantVelocity(), scene, [1], config, strict=False)
    assert fault == "RuntimeError: no GPU" and list(forecasts) == [1]
    with pytest.raises(PlanningError, match="no GPU"):
        predict_or_fall_back(Raising(), ConstantVelocity(), scene, [1], config, strict=True)
    forecasts, fault = predict_or_fall_back(ConstantVelocity(), Raising(), scene, [1], config, strict=False)
    assert fault == "" and list(forecasts) == [1]


def test_a_predictor_that_forecasts_too_short_is_refused_at_construction():
    with pytest.raises(ValueError, match="horizon is 30 steps but predictor ConstantVelocity forecasts 20"):
        check_forecasts_reach("predictor", ConstantVelocity(horizon=20), PlannerConfig())
