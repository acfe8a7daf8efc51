"""The go / yield decision at junctions: its timing tests, its hysteresis, and a yielding plan that stops at the line."""

import numpy as np
import pytest

from planner import Planner, PlannerConfig
from planner.config import JunctionSettings
from planner.junction import Conflicts, JunctionDecision, passes, time_to_travel
from tnt_plan.forecast import AgentForecast
from tnt_plan.scene import Lane, Scene

SETTINGS = JunctionSettings()


def conflicts(arrive, leave, s, stays=False):
    one = np.ones(1)
    return Conflicts(np.array([0]), arrive * one, leave * one, s * one, 2.0 * one, np.array([stays]))


def test_time_to_travel_matches_integrating_the_motion():
    dt, speed, acceleration, top = 1e-4, 3.0, 2.0, 10.0
    t = np.arange(0, 20, dt)
    v = np.minimum(speed + acceleration * t, top)
    travelled = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * dt)])
    for distance in (0.0, 5.0, 22.75, 60.0):
        assert time_to_travel(distance, speed, acceleration, top) == pytest.approx(t[np.searchsorted(travelled, distance)], abs=1e-3)
    assert time_to_travel(-3.0, speed, acceleration, top) == 0.0  # already past


def test_the_ego_goes_first_or_lets_the_mode_go_first_with_the_margin():
    # At 10 m/s, a conflict 20 m ahead is cleared when the rear is past it: 20 + 2.5 + 1 + 1 = 24.5 m, 2.45 s.
    kwargs = dict(s_ego=0.0, speed=10.0, top_speed=10.0, ego_length=5.0, settings=SETTINGS)
    assert passes(conflicts(3.45, 4.0, 20.0), margin=1.0, **kwargs).all()
    assert not passes(conflicts(3.40, 4.0, 20.0), margin=1.0, **kwargs).any()
    # The front reaches it at 20 - 4.5 = 15.5 m, 1.55 s: a mode gone 1 s before that goes first ...
    assert passes(conflicts(0.2, 0.55, 20.0), margin=1.0, **kwargs).all()
    # ... unless it stays on the path (it merges into the ego's lane).
    assert not passes(conflicts(0.2, 0.55, 20.0, stays=True), margin=1.0, **kwargs).any()


def test_a_yield_lasts_through_a_conflict_the_forecast_drops_for_a_step():
    decider = JunctionDecision(SETTINGS, yield_deceleration=3.0, ego_length=5.0)
    kwargs = dict(s_ego=0.0, speed=5.0, top_speed=10.0, entry=30.0)
    assert decider.decide(conflicts(2.0, 6.0, 35.0, stays=True), 1, time=0.0, **kwargs).action == "yield"
    none = Conflicts(*(np.zeros(0, dtype=int) for _ in range(3)), np.zeros(0), np.zeros(0), np.zeros(0, bool))
    held = decider.decide(none, 1, time=0.1, **kwargs)
    assert held.action == "yield" and held.stop == pytest.approx(30.0 - 2.5)
    assert decider.decide(none, 1, time=0.7, **kwargs).action == ""  # gone for longer than ``release``


def junction_scene(ego_x=-25.0, ego_speed=6.0, car_speed=2.5):
    """The approach lane a:b:0 (x <= -1), the junction's lane b:c:0 (0..30), then c:d:0; a car 12 m to the side of
    x = 15 crossing northwards at ``car_speed``."""
    x = np.arange(-80.0, 200.0)
    pieces = [("a:b:0", x <= -1), ("b:c:0", (x >= 0) & (x <= 30)), ("c:d:0", x > 30)]
    lanes = [Lane(name, np.stack([x[part], np.zeros(part.sum())], axis=1), 4.0, 10.0) for name, part in pieces]
    history = np.zeros((2, 11, 5))
    history[0, :, :4] = [ego_x, 0.0, ego_speed, 0.0]
    history[1, :, :4] = [15.0, -12.0, 0.0, car_speed]
    history[1, :, 4] = np.pi / 2
    scene = Scene(0.0, 0.1, np.array([0, 1]), 0, history, np.ones((2, 11), bool), np.tile([5.0, 2.0], (2, 1)), lanes)
    t = np.arange(1, 31)[:, None] * 0.1
    forecast = AgentForecast(1, (np.array([15.0, -12.0]) + t * np.array([0.0, car_speed]))[None], np.ones(1))
    return scene, {1: forecast}


def test_a_yielding_plan_stops_before_the_junction_and_a_going_one_crosses():
    planner = Planner(predictor=_NoPredictor(), strict=True)
    scene, forecasts = junction_scene()
    plan = planner.plan(scene, forecasts)
    assert plan.junction == "yield"
    assert plan.trajectory[:, 0].max() <= -2.5 + 0.3  # the front stays at the junction's lane start, to a QP tolerance
    assert plan.trajectory[-1, 3] < 1.0  # and it has (nearly) stopped there within the horizon
    planner.reset()
    scene, forecasts = junction_scene(car_speed=0.5)  # the car reaches the path after 18 s: no conflict in view
    plan = planner.plan(scene, forecasts)
    assert plan.junction == "" and plan.trajectory[-1, 0] > 0.0


class _NoPredictor:
    def predict(self, scene, agent_ids=None):
        raise AssertionError("the tests give the forecasts")


def test_junction_settings_are_checked():
    with pytest.raises(ValueError, match="go_acceleration"):
        JunctionSettings(go_acceleration=0.0)
    with pytest.raises(ValueError, match="time_margin"):
        JunctionSettings(time_margin=-1.0)
    with pytest.raises(ValueError, match="junction"):
        PlannerConfig(junction="fast")


def test_the_tree_branches_on_who_goes_first():
    """Two futures of the crossing car, one on the path when the ego arrives (0.3), one turning away (0.7): the
    yield branch stops before the junction, the go branch crosses, and they share their first controls."""
    scene, forecasts = junction_scene()
    crossing = forecasts[1].trajectories[0]
    away = crossing * np.array([1.0, -1.0]) + np.array([0.0, -24.0])  # the mirror image: southwards, off the path
    forecasts = {1: AgentForecast(1, np.stack([away, crossing]), np.array([0.7, 0.3]))}
    planner = Planner(predictor=_NoPredictor(), config=PlannerConfig(max_branches=2), strict=True)
    plan = planner.plan(scene, forecasts)
    tree = plan.tree
    assert tree is not None and tree.count == 2
    ends = tree.trajectories[:, -1, 0]
    stops = [b for b in range(2) if tree.keep[b][1]]  # the branch that keeps the crossing mode
    goes = [b for b in range(2) if not tree.keep[b][1]]
    assert tree.trajectories[stops[0], :, 0].max() <= -2.5 + 0.3 and ends[goes[0]] > ends[stops[0]] + 3.0
    np.testing.assert_array_equal(tree.controls[0, : tree.shared_steps], tree.controls[1, : tree.shared_steps])
