"""Which agents are forecast: ``PlannerConfig.reach_acceleration`` skips those that cannot be where the ego's plan is."""

import pytest

from planner import Planner, PlannerConfig

from conftest import two_lane_scene
from test_planner_ego_plan import Recording, scene_after

AGENTS = {1: (30.0, 4.0, 20.0, 0.0, 0.0), 2: (-55.0, 0.0, 5.0, 0.0, 0.0)}  # a car ahead in the next lane; a slow one far behind


def test_an_agent_that_cannot_reach_the_plan_is_not_forecast():
    predictor = Recording()
    planner = Planner(predictor, PlannerConfig(reach_acceleration=5.0), strict=True)
    scene = two_lane_scene(AGENTS)
    first = planner.plan(scene)
    assert set(first.forecasts) == {1, 2}  # no plan yet to reach: every agent in range
    # 25 m/s away from a 5 m/s car 55 m behind: at 3 s the ego is 130 m ahead of it, and it reaches 43 m at most.
    second = planner.plan(scene_after(scene, first.trajectory[1]))
    assert set(second.forecasts) == {1}
    assert second.prediction_fault == ""  # skipped, not missing


def test_without_the_setting_every_agent_in_range_is_forecast():
    predictor = Recording()
    planner = Planner(predictor, PlannerConfig(), strict=True)
    scene = two_lane_scene(AGENTS)
    first = planner.plan(scene)
    assert set(planner.plan(scene_after(scene, first.trajectory[1])).forecasts) == {1, 2}


def test_reach_acceleration_is_checked():
    with pytest.raises(ValueError, match="reach_acceleration"):
        PlannerConfig(reach_acceleration=0.0)
