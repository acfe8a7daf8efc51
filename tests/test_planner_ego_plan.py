"""What the planner tells its predictor of the ego's intent: ``Scene.ego_plan``, its last plan shifted to now."""

import numpy as np
import pytest

from planner import Planner, PlannerConfig
from tnt_plan.forecast import AgentForecast, ConstantVelocity
from tnt_plan.scene import DT, Scene

from conftest import two_lane_scene

N = 30
AGENTS = {1: (30.0, 4.0, 20.0, 0.0, 0.0)}  # a slower car in the next lane: the plan is not trivially straight at 25 m/s


class Recording:
    """Keeps every scene it is asked about; forecasts ``forecasts`` where given, else constant velocity."""

    def __init__(self, forecasts=None, fail=False):
        self.scenes: list[Scene] = []
        self.forecasts, self.fail = forecasts, fail

    def predict(self, scene, agent_ids=None):
        self.scenes.append(scene)
        if self.fail:
            raise RuntimeError("no forecast today")
        return self.forecasts if self.forecasts is not None else ConstantVelocity().predict(scene, agent_ids)


def scene_after(scene: Scene, state: np.ndarray, steps: int = 1, **fields) -> Scene:
    """``scene`` ``steps`` later: the ego at ``state`` [x, y, heading, speed], every other agent on at its velocity."""
    history = scene.history.copy()
    history[:, :, :2] += steps * DT * history[:, -1:, 2:4]
    x, y, heading, speed = state
    ego = scene.index_of(scene.ego_id)
    back = (np.arange(history.shape[1]) - (history.shape[1] - 1))[:, None] * DT
    velocity = speed * np.array([np.cos(heading), np.sin(heading)])
    history[ego] = np.hstack([np.array([x, y]) + back * velocity, np.tile([*velocity, heading], (history.shape[1], 1))])
    return Scene(scene.time + steps * DT, scene.dt, scene.agent_ids, scene.ego_id, history, scene.valid, scene.size, scene.lanes,
                 **fields)  # fmt: skip


def two_steps(config=None, second=None, steps=1):
    """Plan at t = 0, then at ``steps`` dt later with the ego where the plan put it; the predictor and the first plan."""
    predictor = Recording()
    planner = Planner(predictor, config, strict=True)
    scene = two_lane_scene(AGENTS)
    first = planner.plan(scene)
    planner.plan(second or scene_after(scene, first.trajectory[steps], steps))
    return predictor, first


def test_the_first_plan_has_no_intent_to_tell():
    predictor, _ = two_steps()
    assert predictor.scenes[0].ego_plan is None


def test_the_second_plan_tells_the_first_shifted_by_one_step():
    predictor, first = two_steps()
    told = predictor.scenes[1].ego_plan
    assert told is not None and told.shape == (N, 2)
    # the ego followed the plan, so the shifted plan is the plan's positions from the step after now on ...
    np.testing.assert_allclose(told[: N - 1], first.trajectory[2:, :2], atol=1e-9)
    # ... and its last step goes on at the plan's last displacement
    np.testing.assert_allclose(told[-1], 2 * first.trajectory[-1, :2] - first.trajectory[-2, :2], atol=1e-9)
    ego_now = predictor.scenes[1].current(0)
    assert told[0, 0] - ego_now[0] > 1.0  # one step ahead of the ego at 25 m/s, not where it stands


def test_the_shifted_plan_starts_from_where_the_ego_is_not_where_it_was_meant_to_be():
    predictor = Recording()
    planner = Planner(predictor, strict=True)
    scene = two_lane_scene(AGENTS)
    first = planner.plan(scene)
    drifted = first.trajectory[1] + np.array([0.0, 0.5, 0.0, 0.0])  # half a metre to the left of the plan
    planner.plan(scene_after(scene, drifted))
    told = predictor.scenes[1].ego_plan
    expected = planner.model.rollout(drifted, np.vstack([first.controls[1:], np.zeros((1, 2))]))[1:N, :2]
    np.testing.assert_allclose(told[: N - 1], expected, atol=1e-9)
    assert abs(told[0, 1] - first.trajectory[2, 1]) > 0.4


def test_a_plan_several_steps_old_is_shifted_by_as_many_and_continued_at_constant_velocity():
    predictor, first = two_steps(steps=5)
    told = predictor.scenes[1].ego_plan
    assert told.shape == (N, 2)
    np.testing.assert_allclose(told[: N - 5], first.trajectory[6:, :2], atol=1e-9)
    step = first.trajectory[-1, :2] - first.trajectory[-2, :2]
    np.testing.assert_allclose(told[N - 5 :], first.trajectory[-1, :2] + np.arange(1, 6)[:, None] * step, atol=1e-9)


def test_no_intent_without_a_recent_plan():
    scene = two_lane_scene(AGENTS)
    # older than the horizon: nothing of it lies ahead
    predictor, first = two_steps(second=scene_after(scene, np.array([75.0, 0.0, 0.0, 25.0]), N))
    assert predictor.scenes[1].ego_plan is None
    # after reset: another episode
    predictor = Recording()
    planner = Planner(predictor, strict=True)
    first = planner.plan(scene)
    planner.reset()
    planner.plan(scene_after(scene, first.trajectory[1]))
    assert predictor.scenes[1].ego_plan is None


def test_unconditioned_forecasts_get_no_intent():
    predictor, _ = two_steps(PlannerConfig(condition_forecasts=False))
    assert predictor.scenes[1].ego_plan is None


def test_the_callers_own_ego_plan_is_kept():
    scene = two_lane_scene(AGENTS)
    own = np.stack([np.arange(1, N + 1) * 2.0, np.full(N, 1.0)], axis=1)
    predictor = Recording()
    planner = Planner(predictor, strict=True)
    first = planner.plan(scene)
    planner.plan(scene_after(scene, first.trajectory[1], ego_plan=own))
    np.testing.assert_array_equal(predictor.scenes[1].ego_plan, own)


def test_the_fallback_predictor_is_told_the_same_intent():
    failing, fallback = Recording(fail=True), Recording()
    planner = Planner(failing, fallback_predictor=fallback)
    scene = two_lane_scene(AGENTS)
    first = planner.plan(scene)
    second = planner.plan(scene_after(scene, first.trajectory[1]))
    assert second.prediction_fault.startswith("RuntimeError")
    assert fallback.scenes[1] is failing.scenes[1] and fallback.scenes[1].ego_plan is not None


def test_after_a_tree_the_intent_is_the_cautious_branch_the_next_step_starts_from():
    times = np.arange(1, N + 1)[:, None] * DT
    stay = np.array([10.0, 4.0]) + times * [20.0, 0.0]
    progress = np.clip(times / 1.0, 0.0, 1.0)
    cut_in = stay - np.hstack([np.zeros_like(times), 4.0 * (3 * progress**2 - 2 * progress**3)])
    forecasts = {1: AgentForecast(1, np.stack([stay, cut_in]), np.array([0.7, 0.3]), DT)}
    predictor = Recording(forecasts)
    planner = Planner(predictor, PlannerConfig(max_branches=2), strict=True)
    scene = two_lane_scene({1: (10.0, 4.0, 20.0, 0.0, 0.0)})
    first = planner.plan(scene)
    tree = first.tree
    assert tree is not None and tree.cautious != tree.likeliest
    predictor.forecasts = None
    planner.plan(scene_after(scene, first.trajectory[1]))  # the branches share their first controls
    told = predictor.scenes[1].ego_plan
    np.testing.assert_allclose(told[: N - 1], tree.trajectories[tree.cautious, 2:, :2], atol=1e-9)
    assert np.abs(told[: N - 1] - first.trajectory[2:, :2]).max() > 0.1  # not the likeliest branch reported


def test_condition_forecasts_is_a_setting_as_the_others_are():
    assert PlannerConfig().condition_forecasts is True
    off = PlannerConfig().with_overrides(["condition_forecasts=false"])
    assert off.condition_forecasts is False and PlannerConfig.from_dict(off.to_dict()) == off
    for bad in ("no", 0, None):
        with pytest.raises(ValueError, match=r"PlannerConfig\.condition_forecasts"):
            PlannerConfig(condition_forecasts=bad)


def test_drive_unconditioned_is_its_own_cell():
    from tnt_plan.cli import build_parser, planner_config_of
    from tnt_plan.evaluate.loop.drive_cell import DriveCell

    parser = build_parser()
    assert planner_config_of(parser.parse_args(["drive", "--scenario", "highway"])).condition_forecasts is True
    assert planner_config_of(parser.parse_args(["drive", "--scenario", "highway", "--unconditioned"])).condition_forecasts is False
    conditioned = DriveCell("highway", "mpc", "cv")
    unconditioned = DriveCell("highway", "mpc", "cv", planner={"condition_forecasts": False})
    assert conditioned.identity() != unconditioned.identity()
    # a report from before the setting: its predictors ignored ego_plan, so it reads as the default
    old = {"scenario": "highway", "policy": "mpc", "predictor": "cv", "planner_config": {"max_branches": 1}}
    assert DriveCell.identity_of(old) == conditioned.identity() != unconditioned.identity()
