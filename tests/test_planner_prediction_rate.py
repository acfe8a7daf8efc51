"""A prediction rate apart from the planning rate: ``PlannerConfig.predict_every`` and ``AgentForecast.shifted``."""

import numpy as np
import pytest

from planner import Planner, PlannerConfig
from tnt_plan.forecast import AgentForecast

from conftest import two_lane_scene
from test_planner_ego_plan import AGENTS, Recording, scene_after


def drive(config, steps=4):
    """Plan ``steps`` steps, the ego where each plan put it; the predictor and the plans."""
    predictor = Recording()
    planner = Planner(predictor, config, strict=True)
    scene, plans = two_lane_scene(AGENTS), []
    for _ in range(steps):
        plans.append(planner.plan(scene))
        scene = scene_after(scene, plans[-1].trajectory[1])
    return predictor, plans


def test_forecasts_are_asked_for_every_n_steps_and_shifted_between():
    every_step, _ = drive(PlannerConfig())
    assert [s.time for s in every_step.scenes] == pytest.approx([0.0, 0.1, 0.2, 0.3])
    predictor, plans = drive(PlannerConfig(predict_every=3), steps=5)
    assert [s.time for s in predictor.scenes] == pytest.approx([0.0, 0.3])  # asked at steps 0 and 3 only
    made = plans[0].forecasts[1]
    for step in (1, 2):
        np.testing.assert_array_equal(plans[step].forecasts[1].trajectories, made.shifted(step).trajectories)


def test_an_agent_the_last_forecasts_lack_is_forecast_at_once():
    predictor = Recording()
    planner = Planner(predictor, PlannerConfig(predict_every=4), strict=True)
    first = planner.plan(two_lane_scene(AGENTS))
    joined = two_lane_scene({**AGENTS, 2: (40.0, 4.0, 20.0, 0.0, 0.0)})  # a second car comes into range
    second = planner.plan(scene_after(joined, first.trajectory[1]))
    assert [s.time for s in predictor.scenes] == pytest.approx([0.0, 0.1]) and set(second.forecasts) == {1, 2}


def test_a_failed_prediction_is_not_reused():
    class FailsOnce(Recording):
        def predict(self, scene, agent_ids=None):
            self.fail = len(self.scenes) == 0
            return super().predict(scene, agent_ids)

    predictor = FailsOnce()
    planner = Planner(predictor, PlannerConfig(predict_every=5))
    scene = two_lane_scene(AGENTS)
    first = planner.plan(scene)
    assert first.prediction_fault.startswith("RuntimeError")
    planner.plan(scene_after(scene, first.trajectory[1]))
    assert len(predictor.scenes) == 2  # asked again at once: the fallback's forecasts are not kept


def test_predict_every_is_checked():
    with pytest.raises(ValueError, match="predict_every"):
        PlannerConfig(predict_every=0)


def test_a_shifted_forecast_drops_its_first_points_and_carries_on_at_its_last_velocity():
    t = np.arange(1, 31)[:, None] * 0.1
    forecast = AgentForecast(7, np.stack([t * [10.0, 0.0], t * [10.0, 1.0] + [0.0, t[-1, 0] ** 2]]).reshape(2, 30, 2), [0.6, 0.4],
                             position_std=np.ones((2, 30, 2)) * t[None])  # fmt: skip
    later = forecast.shifted(5)
    assert later.trajectories.shape == (2, 30, 2) and later.probabilities.tolist() == [0.6, 0.4]
    np.testing.assert_array_equal(later.trajectories[:, :25], forecast.trajectories[:, 5:])
    step = forecast.trajectories[:, -1] - forecast.trajectories[:, -2]
    np.testing.assert_allclose(later.trajectories[:, 25:], forecast.trajectories[:, -1:] + np.arange(1, 6)[None, :, None] * step[:, None])
    np.testing.assert_array_equal(later.position_std[:, 25:], np.repeat(forecast.position_std[:, -1:], 5, axis=1))
    assert forecast.shifted(0) is forecast
    with pytest.raises(ValueError, match="steps"):
        forecast.shifted(-1)


def test_at_a_junction_the_predictor_is_asked_every_step():
    """The crossing car of the junction scene makes the plan yield: the next step asks for fresh forecasts."""
    from test_planner_junction import junction_scene

    scene, forecasts = junction_scene()
    predictor = Recording(forecasts=forecasts)
    planner = Planner(predictor, PlannerConfig(predict_every=5), strict=True)
    first = planner.plan(scene)
    assert first.junction == "yield"
    planner.plan(scene_after(scene, first.trajectory[1]))
    assert len(predictor.scenes) == 2
