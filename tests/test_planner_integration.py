"""The Planner on hand-built scenes (real OSQP solves); closed loops in highway-env are in test_highway_driver.py."""

import re
import time

import numpy as np
import pytest

from planner import CollisionSettings, LaneChoiceSettings, Plan, Planner, PlannerConfig, PlanningError, SolverSettings
from tnt_plan.forecast import AgentForecast, ConstantVelocity  # each agent keeps its current velocity: one mode, p = 1
from tnt_plan.scene import Lane, Scene

from conftest import two_lane_scene

N, DT = 30, 0.1
SIZE = np.array([5.0, 2.0])


class Fixed:
    """Returns the forecasts it was given, whatever the scene."""

    def __init__(self, forecasts):
        self.forecasts = forecasts

    def predict(self, scene, agent_ids=None):
        return self.forecasts


def corners(centre, heading):
    u = np.array([np.cos(heading), np.sin(heading)])
    v = np.array([-np.sin(heading), np.cos(heading)])
    return np.array([centre + sx * 2.5 * u + sy * 1.0 * v for sx, sy in [(1, 1), (1, -1), (-1, -1), (-1, 1)]])


def overlap(a, b):
    for polygon in (a, b):
        for i in range(4):
            edge = polygon[(i + 1) % 4] - polygon[i]
            axis = np.array([-edge[1], edge[0]])
            if (a @ axis).max() < (b @ axis).min() or (b @ axis).max() < (a @ axis).min():
                return False
    return True


def clear_of(plan: Plan, positions: np.ndarray) -> bool:
    """Whether the planned ego rectangles miss an agent following ``positions`` (N, 2) at steps 1..N."""
    travel = np.diff(np.vstack([positions[:1] - (positions[1] - positions[0]), positions]), axis=0)
    headings = np.arctan2(travel[:, 1], travel[:, 0])
    ego = [corners(plan.trajectory[t, :2], plan.trajectory[t, 2]) for t in range(1, N + 1)]
    return not any(overlap(ego[t], corners(positions[t], headings[t])) for t in range(N))


def cut_in(start_x=10.0, speed=20.0, duration=1.0):
    """From (start_x, 4) at `speed`, into lane 0 over `duration` seconds."""
    t = np.arange(1, N + 1) * DT
    progress = np.clip(t / duration, 0.0, 1.0)
    return np.stack([start_x + speed * t, 4.0 - 4.0 * (3 * progress**2 - 2 * progress**3)], axis=1)


def stay(start_x=10.0, speed=20.0):
    return np.stack([start_x + speed * np.arange(1, N + 1) * DT, np.full(N, 4.0)], axis=1)


# -- hand-built scenes ------------------------------------------------------------------------


def test_plan_has_the_documented_shape():
    scene = two_lane_scene({1: (50.0, 4.0, 25.0, 0.0, 0.0), 2: (75.0, 4.0, 25.0, 0.0, 0.0)})
    plan = Planner(ConstantVelocity()).plan(scene)
    assert plan.trajectory.shape == (N + 1, 4) and plan.controls.shape == (N, 2)
    np.testing.assert_allclose(plan.trajectory[0], [0.0, 0.0, 0.0, 25.0])
    assert not plan.fallback and plan.status.startswith("solved")
    assert 0 < plan.qp_time <= plan.solve_time
    assert set(plan.forecasts) == {1}, "agent 2 is beyond forecast_range (60 m)"
    assert set(Planner(ConstantVelocity(), PlannerConfig(forecast_range=80.0)).plan(scene).forecasts) == {1, 2}
    assert plan.lane_id == "a:b:0"
    assert np.all(np.abs(plan.controls[:, 0]) <= 5.0) and np.all(np.abs(plan.controls[:, 1]) <= np.pi / 4)


def test_behind_a_slower_car_it_brakes_or_changes_lane():
    scene = two_lane_scene({1: (25.0, 0.0, 15.0, 0.0, 0.0)})
    plan = Planner(ConstantVelocity()).plan(scene)
    assert not plan.fallback
    braked = plan.trajectory[-1, 3] < 21.0
    changed = plan.trajectory[-1, 1] > 2.0
    assert braked or changed
    assert clear_of(plan, ConstantVelocity().predict(scene)[1].trajectories[0])


def test_behind_a_slower_car_with_the_other_lane_taken_it_brakes():
    scene = two_lane_scene({1: (25.0, 0.0, 15.0, 0.0, 0.0), 2: (-2.0, 4.0, 25.0, 0.0, 0.0)})
    planner = Planner(ConstantVelocity())
    plan = planner.plan(scene)
    assert not plan.fallback
    assert plan.lane_id == "a:b:0"
    assert plan.trajectory[-1, 3] < 21.0 and abs(plan.trajectory[:, 1]).max() < 1.0
    for forecast in ConstantVelocity().predict(scene).values():
        assert clear_of(plan, forecast.trajectories[0])


def test_with_a_free_lane_beside_it_overtakes():
    scene = two_lane_scene({1: (30.0, 0.0, 12.0, 0.0, 0.0)})
    planner = Planner(ConstantVelocity())
    plan = planner.plan(scene)
    assert plan.lane_id == "a:b:1" and plan.trajectory[-1, 1] > 2.0
    assert plan.lane_costs["a:b:1"] < plan.lane_costs["a:b:0"]


class Braking:
    """Agent ``braking`` brakes at ``deceleration`` from its current velocity (to a stop), the
    others keep theirs: one mode each, p = 1."""

    def __init__(self, braking, deceleration):
        self.braking, self.deceleration = braking, deceleration

    def predict(self, scene, agent_ids=None):
        ids = [a for a in scene.agent_ids.tolist() if a != scene.ego_id] if agent_ids is None else list(agent_ids)
        t = np.arange(1, N + 1) * DT
        forecasts = {}
        for agent in ids:
            x, y, vx, _, _ = scene.current(agent)
            deceleration = self.deceleration if agent == self.braking else 0.0
            moving = np.minimum(t, vx / deceleration) if deceleration else t
            path = np.stack([x + vx * moving - 0.5 * deceleration * moving**2, np.full(N, y)], axis=1)
            forecasts[agent] = AgentForecast(agent, path[None], np.ones(1), DT)
        return forecasts


def test_a_slower_car_well_ahead_in_the_other_lane_does_not_block_an_escape():
    # Seed 1070's start: the leader 5.4 m ahead brakes at 6 m/s^2, as hard as the ego can, so
    # braking in lane cannot avoid it. A car 21 m ahead in the other lane at 17 m/s does not make
    # that lane unsafe: the ego can stay behind it braking at 3 m/s^2.
    scene = two_lane_scene({1: (10.4, 0.0, 21.3, 0.0, 0.0), 2: (31.6, 4.0, 17.0, 0.0, 0.0)})
    plan = Planner(Braking(1, 6.0)).plan(scene)
    assert plan.lane_id == "a:b:1", plan.lane_costs
    assert np.isfinite(plan.lane_costs["a:b:1"])


def test_a_faster_car_close_behind_in_the_other_lane_blocks_the_change():
    # Beside the free lane's gap, a car 8 m behind closing at 5 m/s: a change would cut it off.
    scene = two_lane_scene({1: (30.0, 0.0, 12.0, 0.0, 0.0), 2: (-8.0, 4.0, 30.0, 0.0, 0.0)})
    plan = Planner(ConstantVelocity()).plan(scene)
    assert plan.lane_id == "a:b:0"
    assert plan.lane_costs["a:b:1"] == np.inf


def test_a_car_just_ahead_in_the_other_lane_blocks_the_change():
    # 6 m ahead, centre to centre: less than a car length and the minimum gap.
    scene = two_lane_scene({1: (30.0, 0.0, 12.0, 0.0, 0.0), 2: (6.0, 4.0, 25.0, 0.0, 0.0)})
    plan = Planner(ConstantVelocity()).plan(scene)
    assert plan.lane_id == "a:b:0"
    assert plan.lane_costs["a:b:1"] == np.inf


def test_a_follower_close_behind_does_not_slow_the_ego():
    # Its future positions pass the ego's current one, but it is behind: no leader, no lost speed.
    scene = two_lane_scene({1: (-8.0, 0.0, 25.0, 0.0, 0.0)})
    plan = Planner(ConstantVelocity()).plan(scene)
    assert not plan.fallback and plan.lane_id == "a:b:0"
    assert plan.lane_costs["a:b:0"] == pytest.approx(0.0)
    assert plan.trajectory[-1, 3] >= 25.0


def test_it_yields_to_a_crossing_car_it_can_stop_for_and_commits_when_it_cannot():
    # A car crossing both lanes at 8 m/s, 1 s from the ego's lane; the ego at 10 m/s needs 17 m to stop at 3 m/s^2.
    def lost_speed(x):
        scene = two_lane_scene({1: (x, 10.0, 0.0, -8.0, -np.pi / 2)}, ego_speed=10.0)
        plan = Planner(ConstantVelocity()).plan(scene)
        assert not plan.fallback
        return plan.lane_costs["a:b:0"]

    assert lost_speed(30.0) > 10.0  # 23 m of room: it slows to let the car pass
    assert lost_speed(12.0) == pytest.approx(0.0)  # 5 m: stopping would leave it in the car's way


def test_a_one_step_horizon_plans_with_forecasts_around():
    # One step is shorter than the lane choice's 0.2 s sampling: no crossing test, and no fallback.
    scene = two_lane_scene({1: (30.0, 10.0, 0.0, -8.0, -np.pi / 2)}, ego_speed=10.0)
    forecast = ConstantVelocity().predict(scene)[1]
    short = {1: AgentForecast(1, forecast.trajectories[:, :1], forecast.probabilities, DT)}
    plan = Planner(Fixed(short), PlannerConfig(horizon=1)).plan(scene)
    assert not plan.fallback and plan.status.startswith("solved"), plan.status


def test_it_does_not_swerve_for_nothing():
    # A car ahead just a little slower (1 m/s): not worth a lane change (hysteresis).
    scene = two_lane_scene({1: (60.0, 0.0, 24.0, 0.0, 0.0)})
    plan = Planner(ConstantVelocity()).plan(scene)
    assert plan.lane_id == "a:b:0" and abs(plan.trajectory[:, 1]).max() < 0.3


def cut_in_forecast(p_cut: float) -> dict:
    if p_cut == 0.0:
        return {1: AgentForecast(1, np.stack([stay(), cut_in()]), np.array([1.0, 0.0]))}
    return {1: AgentForecast(1, np.stack([cut_in(), stay()]), np.array([p_cut, 1.0 - p_cut]))}


def test_a_likely_cut_in_keeps_the_plan_clear_of_it():
    scene = two_lane_scene({1: (10.0, 4.0, 20.0, 0.0, 0.0)})
    config = PlannerConfig(lanes=LaneChoiceSettings(change_cost=1e3))  # stay in lane: this is about yielding to the cut-in
    plan = Planner(Fixed(cut_in_forecast(0.9)), config).plan(scene)
    assert not plan.fallback
    assert clear_of(plan, cut_in())
    assert plan.controls[0, 0] < -1.5  # brakes harder than the comfortable speed ramp (-0.84) would
    mine = plan.constraints.mode == 0
    assert plan.constraints.hard[mine].all() and plan.constraints.active[mine].any()
    assert plan.constraints.slack.max() < 0.05


def test_an_impossible_cut_in_changes_nothing():
    scene = two_lane_scene({1: (10.0, 4.0, 20.0, 0.0, 0.0)})
    config = PlannerConfig(lanes=LaneChoiceSettings(change_cost=1e3))
    at_zero = Planner(Fixed(cut_in_forecast(0.0)), config).plan(scene)
    without = Planner(Fixed({1: AgentForecast(1, stay()[None], np.ones(1))}), config).plan(scene)
    likely = Planner(Fixed(cut_in_forecast(0.9)), config).plan(scene)
    np.testing.assert_allclose(at_zero.trajectory, without.trajectory, atol=1e-9)
    np.testing.assert_allclose(at_zero.controls, without.controls, atol=1e-9)
    assert set(at_zero.constraints.mode.tolist()) <= {0}  # the p = 0 mode made no rows
    assert not clear_of(at_zero, cut_in())  # it really ignores the cut-in...
    assert np.abs(likely.trajectory[:, 0] - at_zero.trajectory[:, 0]).max() > 1.0  # ...which p = 0.9 does not


def test_a_solver_failure_falls_back_to_braking_in_lane():
    scene = two_lane_scene({1: (10.0, 4.0, 20.0, 0.0, 0.0)})
    plan = Planner(Fixed(cut_in_forecast(0.9)), PlannerConfig(solver=SolverSettings(max_iter=1))).plan(scene)
    assert plan.fallback and plan.status.startswith("fallback") and "QP" in plan.status
    assert np.all(plan.controls[:, 0] <= 0.0) and plan.trajectory[-1, 3] < 25.0 - 10.0
    assert abs(plan.trajectory[:, 1]).max() < 0.5
    with pytest.raises(PlanningError, match="QP"):  # strict: the failure itself, not a fallback
        Planner(Fixed(cut_in_forecast(0.9)), PlannerConfig(solver=SolverSettings(max_iter=1)), strict=True).plan(scene)


def test_a_bug_is_not_a_fallback():
    scene = two_lane_scene({1: (10.0, 4.0, 20.0, 0.0, 0.0)})
    planner = Planner(ConstantVelocity())
    planner.lanes.choose = lambda *args: [][0]  # an IndexError in lane code
    with pytest.raises(IndexError):
        planner.plan(scene)


def test_no_lane_in_the_egos_direction_falls_back_with_the_reason():
    scene = two_lane_scene({})
    reversed_lanes = [Lane(lane.id, lane.centerline[::-1], lane.width, lane.speed_limit) for lane in scene.lanes]
    scene = Scene(scene.time, scene.dt, scene.agent_ids, scene.ego_id, scene.history, scene.valid, scene.size, reversed_lanes)
    plan = Planner(ConstantVelocity()).plan(scene)
    assert plan.fallback and "no lane in the scene runs in the ego's direction" in plan.status
    with pytest.raises(PlanningError, match="no lane"):
        Planner(ConstantVelocity(), strict=True).plan(scene)


def test_bad_input_raises():
    scene = two_lane_scene({1: (30.0, 0.0, 20.0, 0.0, 0.0)})
    planner = Planner(ConstantVelocity())
    with pytest.raises(ValueError, match="Scene"):
        planner.plan("not a scene")
    with pytest.raises(ValueError, match="dt"):
        planner.plan(Scene(0.0, 0.2, scene.agent_ids, 0, scene.history, scene.valid, scene.size, scene.lanes))
    with pytest.raises(ValueError, match="lane"):
        planner.plan(Scene(0.0, DT, scene.agent_ids, 0, scene.history, scene.valid, scene.size, []))
    scene.history[0, -1, 3] = np.nan  # arrays stay mutable after validation
    with pytest.raises(ValueError, match="NaN"):
        planner.plan(scene)
    short = {1: AgentForecast(1, np.zeros((1, 10, 2)), np.ones(1))}
    with pytest.raises(ValueError, match="shorter"):  # the caller's own forecasts: an error
        Planner(ConstantVelocity()).plan(two_lane_scene({1: (30.0, 0.0, 20.0, 0.0, 0.0)}), forecasts=short)
    with pytest.raises(ValueError, match="predict"):
        Planner(object())
    with pytest.raises(ValueError, match="mode_epsilon"):
        CollisionSettings(mode_epsilon=1.0)
    with pytest.raises(ValueError, match="horizon"):
        PlannerConfig(horizon=0)


class Raising:
    def predict(self, scene, agent_ids=None):
        raise RuntimeError("model server unreachable")


class Slow(ConstantVelocity):
    def predict(self, scene, agent_ids=None):
        time.sleep(0.05)
        return super().predict(scene, agent_ids)


@pytest.mark.parametrize(
    "predictor, config, fault",
    [
        (Raising(), PlannerConfig(), "RuntimeError: model server unreachable"),
        (Fixed({1: AgentForecast(1, np.zeros((1, 10, 2)), np.ones(1))}), PlannerConfig(), "shorter than the planner's 30"),
        (Fixed({}), PlannerConfig(), r"missing: no forecast for agents \[1\]"),
        (Fixed([1, 2]), PlannerConfig(), "mapping"),
        (Slow(), PlannerConfig(prediction_budget=0.01), "late: "),
    ],
)
def test_a_failing_predictor_is_replaced_by_the_fallback_for_the_step(predictor, config, fault):
    scene = two_lane_scene({1: (30.0, 0.0, 20.0, 0.0, 0.0)})
    plan = Planner(predictor, config).plan(scene)
    assert re.search(fault, plan.prediction_fault), plan.prediction_fault
    assert not plan.fallback, "the plan itself is made, from the fallback's forecasts"
    expected = ConstantVelocity().predict(scene)[1].trajectories
    np.testing.assert_allclose(plan.forecasts[1].trajectories, expected)
    with pytest.raises(PlanningError, match="predictor failed"):
        Planner(predictor, config, strict=True).plan(scene)


def test_the_fallback_predictor_is_a_setting():
    class Still:
        def predict(self, scene, agent_ids=None):
            return {a: AgentForecast(a, np.repeat(scene.current(a)[None, None, :2], N, axis=1), np.ones(1)) for a in agent_ids}

    scene = two_lane_scene({1: (30.0, 0.0, 20.0, 0.0, 0.0)})
    plan = Planner(Raising(), fallback_predictor=Still()).plan(scene)
    assert plan.prediction_fault and np.allclose(plan.forecasts[1].trajectories[0], [30.0, 0.0])
    assert Planner(ConstantVelocity()).plan(scene).prediction_fault == ""
    with pytest.raises(ValueError, match="fallback_predictor"):
        Planner(ConstantVelocity(), fallback_predictor=object())


def test_a_horizon_the_predictor_cannot_cover_is_refused_when_the_planner_is_built():
    from predictor import TNT

    with pytest.raises(ValueError, match=r"PlannerConfig.horizon is 40 steps but predictor TNT forecasts 30"):
        Planner(TNT(), PlannerConfig(horizon=40))
    with pytest.raises(ValueError, match=r"fallback_predictor ConstantVelocity forecasts 30"):
        Planner(ConstantVelocity(horizon=40), PlannerConfig(horizon=40), fallback_predictor=ConstantVelocity())
    with pytest.raises(ValueError, match=r"dt 0.2 s but PlannerConfig.dt is 0.1 s"):
        Planner(ConstantVelocity(dt=0.2))
    assert Planner(TNT(), PlannerConfig(horizon=20)).config.horizon == 20  # a shorter plan reads the first 20 steps

    class Unsaid:  # a predictor that does not say its horizon is taken on trust, and checked forecast by forecast
        def predict(self, scene, agent_ids=None):
            return {}

    assert Planner(Unsaid(), PlannerConfig(horizon=40)).fallback_predictor.horizon == 40
