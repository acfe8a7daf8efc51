"""The go / yield decision at junctions: its timing tests, its hysteresis, and a yielding plan that stops at the line."""

from dataclasses import fields, replace

import numpy as np
import pytest

from planner import Planner, PlannerConfig
from planner.config import JunctionSettings
from planner.junction import Approach, Conflicts, JunctionDecision, JunctionRule, SpeedProfile, passes
from tnt_plan.forecast import AgentForecast
from tnt_plan.scene import Lane, Scene

SETTINGS = JunctionSettings()


def conflicts(arrive, leave, s, stays=False, merges=False):
    one = np.ones(1)
    return Conflicts(np.array([0]), arrive * one, leave * one, s * one, 2.0 * one, np.array([stays or merges]), np.array([merges]), one, np.zeros(1, int))


def straight(speed, top, acceleration=SETTINGS.go_acceleration, length=300.0):
    """The profile along a straight path at ``top`` everywhere, from s = 0 at ``speed``."""
    arc = np.arange(0.0, length, 0.5)
    return SpeedProfile.along(arc, np.full(len(arc), top), s_ego=0.0, speed=speed, acceleration=acceleration)


def integrated(speed, acceleration, caps, dt=1e-4):
    """(times, distances) of driving at most ``caps(s)``, accelerating at ``acceleration`` from ``speed``, by Euler steps."""
    t = np.arange(0, 30, dt)
    s, v = np.zeros(len(t)), np.zeros(len(t))
    v[0] = min(speed, caps(0.0))
    for i in range(1, len(t)):
        s[i] = s[i - 1] + v[i - 1] * dt
        v[i] = min(v[i - 1] + acceleration * dt, caps(s[i]))
    return t, s


def test_the_profile_on_a_straight_road_is_constant_acceleration_up_to_the_top_speed():
    profile = straight(3.0, 10.0, acceleration=2.0)
    t, travelled = integrated(3.0, 2.0, lambda s: 10.0)
    for distance in (0.0, 5.0, 22.75, 60.0):
        assert profile.time_to(np.array([distance]))[0] == pytest.approx(t[np.searchsorted(travelled, distance)], abs=2e-3)
    assert profile.time_to(np.array([-3.0]))[0] == 0.0  # already past
    assert profile.time_to(np.array([400.0]))[0] == pytest.approx(profile.time_to(np.array([299.5]))[0] + 100.5 / 10.0)


def test_the_profile_on_a_left_turn_drives_the_curve_cap_not_the_lane_limit():
    """The approach (20 m straight), then a left turn of radius 12 m, then straight on: 10 m/s limit everywhere. The
    QP's speed reference is capped in the arc by sqrt(4 / (1 / 12)) = 6.9 m/s; so is the go test's profile now."""
    from planner.config import PlannerConfig
    from planner.lanes import ReferencePath
    from planner.step_data import curve_speeds

    radius = 12.0
    approach = np.stack([np.arange(-20.0, 0.0, 0.5), np.zeros(40)], axis=1)
    angles = np.arange(0.0, np.pi / 2, 0.5 / radius)
    arc = np.stack([radius * np.sin(angles), radius * (1 - np.cos(angles))], axis=1)
    exit_ = np.stack([np.full(40, radius), radius + np.arange(0.0, 20.0, 0.5)], axis=1)
    points = np.concatenate([approach, arc, exit_])
    path = ReferencePath(points, np.full(len(points), 10.0), np.full(len(points), 4.0), ("approach",))
    config = PlannerConfig()
    cap = np.minimum(path.speed_limit, curve_speeds(config, path, 5.0))
    profile = SpeedProfile.along(path.arc, cap, s_ego=0.0, speed=5.0, acceleration=SETTINGS.go_acceleration)
    in_turn = (path.arc > 25.0) & (path.arc < 35.0)
    assert np.sqrt(4.0 * radius) - 0.5 < np.interp(30.0, profile.s, profile.speed) < np.sqrt(4.0 * radius) + 0.3
    assert cap[in_turn].max() < 7.5
    # Through the turn's end (20 + 18.8 m) it is later than the lane's limit alone says, by what the cap costs.
    end = np.array([20.0 + radius * np.pi / 2])
    limit_only = SpeedProfile.along(path.arc, path.speed_limit, s_ego=0.0, speed=5.0, acceleration=SETTINGS.go_acceleration)
    t, travelled = integrated(5.0, SETTINGS.go_acceleration, lambda s: float(np.interp(s, path.arc, cap)))
    assert profile.time_to(end)[0] == pytest.approx(t[np.searchsorted(travelled, end[0])], abs=0.05)
    assert profile.time_to(end)[0] > limit_only.time_to(end)[0] + 0.3


def test_the_ego_goes_first_or_lets_the_mode_go_first_with_the_margin():
    # At 10 m/s, a conflict 20 m ahead is cleared when the rear is past it: 20 + 2.5 + 1 + 1 = 24.5 m, 2.45 s.
    kwargs = dict(ego_length=5.0, settings=SETTINGS)
    profile = straight(10.0, 10.0)
    assert passes(conflicts(3.45, 4.0, 20.0), profile, margin=1.0, **kwargs).all()
    assert not passes(conflicts(3.40, 4.0, 20.0), profile, margin=1.0, **kwargs).any()
    # The front reaches it at 20 - 4.5 = 15.5 m, 1.55 s: a mode gone 1 s before that goes first ...
    assert passes(conflicts(0.2, 0.55, 20.0), profile, margin=1.0, **kwargs).all()
    # ... unless it is still crossing at the last sample; but one that has merged into the ego's lane, on it 1 s
    # before the ego's front, goes first and the ego follows (on it only 0.55 s before, it does not).
    assert not passes(conflicts(0.2, 0.55, 20.0, stays=True), profile, margin=1.0, **kwargs).any()
    assert passes(conflicts(0.2, 5.0, 20.0, merges=True), profile, margin=1.0, **kwargs).all()
    assert not passes(conflicts(1.0, 5.0, 20.0, merges=True), profile, margin=1.0, **kwargs).any()


def approach(conflict, held="", lane="a:b:0"):
    return Approach(lane, 30.0, 0.0, 5.0, straight(5.0, 10.0), conflict, held)


def test_a_yield_lasts_through_a_conflict_the_forecast_drops_for_a_step():
    decider = JunctionDecision(JunctionRule(SETTINGS, yield_deceleration=3.0, ego_length=5.0))
    assert decider.decide(approach(conflicts(2.0, 6.0, 35.0)), time=0.0).action == "yield"
    none = Conflicts(*(np.zeros(0, dtype=int) for _ in range(3)), np.zeros(0), np.zeros(0), np.zeros(0, bool), np.zeros(0, bool), np.zeros(0), np.zeros(0, int))
    held = decider.decide(approach(none), time=0.1)
    assert held.action == "yield" and held.stop == pytest.approx(30.0 - 2.5)
    assert decider.decide(approach(none), time=0.7).action == ""  # gone for longer than ``release``


def test_a_decision_belongs_to_its_junction():
    decider = JunctionDecision(JunctionRule(SETTINGS, yield_deceleration=3.0, ego_length=5.0))
    assert decider.decide(approach(conflicts(2.0, 6.0, 35.0)), time=0.0).action == "yield"
    # The next lane: a yield is not carried over, and a conflict there is decided afresh.
    none = Conflicts(*(np.zeros(0, dtype=int) for _ in range(3)), np.zeros(0), np.zeros(0), np.zeros(0, bool), np.zeros(0, bool), np.zeros(0), np.zeros(0, int))
    assert decider.decide(approach(none, lane="b:c:0"), time=0.1).action == ""
    # A commitment carries into the next lane as a commitment: a conflict that passes with no margin (but not with
    # the 0.5 s of a fresh decision) keeps it going there; in the lane after, the decision is fresh.
    decider.reset()
    tight = conflicts(4.5, 6.0, 35.0)  # from s = 0 at 5 m/s the rear clears it at 4.37 s
    assert decider.decide(replace(approach(tight), s_ego=25.0, speed=10.0), time=0.0).action == "go"  # too close to stop
    assert decider.decide(approach(tight, lane="b:c:0"), time=0.1).action == "go"
    assert decider.decide(approach(tight, lane="c:d:0"), time=0.2).action == "yield"


def test_an_ego_stopped_at_its_line_can_still_yield_there():
    rule = JunctionRule(SETTINGS, yield_deceleration=3.0, ego_length=5.0)
    stopped = Approach("a:b:0", 30.0, 27.51, 0.0, straight(0.0, 10.0), conflicts(2.0, 6.0, 35.0))  # 1 cm past its stop
    assert rule.can_stop(stopped) and rule.action(stopped, stopped.conflicts) == "yield"
    rolling = Approach("a:b:0", 30.0, 20.0, 8.0, straight(8.0, 10.0), conflicts(2.0, 6.0, 35.0))  # needs 10.7 m, has 7.5
    assert not rule.can_stop(rolling) and rule.action(rolling, rolling.conflicts) == "go"


def test_the_risk_budget_lets_the_ego_go_past_unlikely_failing_modes():
    """A crossing car's two modes that arrive with the ego: 0.15 and 0.25 of its mass. Risk 0 yields to either; a
    budget of 0.2 goes past the 0.15 one alone, not past both (0.4). Another car's 0.15 adds to no one's."""
    def two(agents):
        pair = np.ones(2)
        return Conflicts(np.array([0, 1]), 2.0 * pair, 6.0 * pair, 35.0 * pair, 2.0 * pair, np.zeros(2, bool), np.zeros(2, bool),
                         np.array([0.15, 0.25]) if agents == [0, 0] else np.array([0.15, 0.15]), np.array(agents))  # fmt: skip

    strict = JunctionRule(JunctionSettings(risk=0.0), yield_deceleration=3.0, ego_length=5.0)
    budget = JunctionRule(JunctionSettings(risk=0.2), yield_deceleration=3.0, ego_length=5.0)
    one_car = two([0, 0])
    first = Conflicts(**{f.name: getattr(one_car, f.name)[:1] for f in fields(Conflicts)})  # the 0.15 mode alone
    assert strict.action(approach(first), first) == "yield"
    assert budget.action(approach(first), first) == "go"
    assert budget.action(approach(one_car), one_car) == "yield"
    two_cars = two([0, 1])
    assert budget.risk(two_cars, approach(two_cars).profile, 0.5) == pytest.approx(0.15)
    assert budget.action(approach(two_cars), two_cars) == "go"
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
    assert plan.trajectory[:, 0].max() <= -2.5 + 0.02  # the front stays at the junction's lane start: the QP's stop line
    assert plan.trajectory[-1, 3] < 1.0  # and it has (nearly) stopped there within the horizon
    planner.reset()
    scene, forecasts = junction_scene(car_speed=0.5)  # the car reaches the path after 18 s: no conflict in view
    plan = planner.plan(scene, forecasts)
    assert plan.junction == "" and plan.trajectory[-1, 0] > 0.0


def test_the_stop_line_admits_only_what_full_braking_cannot_avoid():
    """The QP's bound on progress (``StepData.progress_bounds``): the stop where the ego can brake to it at
    ``min_acceleration`` (-6 m/s^2), else where that braking gets it, and never behind the linearisation point, so
    that the QP stays feasible."""
    from planner.step_data import _progress_bounds

    config = PlannerConfig()
    times = np.arange(1, 31) * 0.1
    s = 5.0 * times  # a linearisation point that slows to stop at s = 15: 5 m/s for 3 s
    room = _progress_bounds(config, 0.0, s, 5.0, 20.0, times)
    np.testing.assert_allclose(room, 20.0 - s)  # 20 m away: 25 / 12 = 2.1 m of braking reach it
    close = _progress_bounds(config, 0.0, s, 10.0, 1.0, times)  # 1 m away at 10 m/s: braking stops the ego at 8.33 m
    assert close[5] == pytest.approx(10.0 * 0.6 - 3.0 * 0.36 + config.bounds.admit - s[5])
    assert (close >= 0).all() and close[-1] == 0.0  # past 8.33 m the linearisation point itself
    assert np.isinf(_progress_bounds(config, 0.0, s, 10.0, np.inf, times)).all()
    branches = _progress_bounds(config, 0.0, s, 5.0, np.array([np.inf, 20.0]), times)  # the tree: one row a branch
    assert branches.shape == (2, 30) and np.isinf(branches[0]).all() and np.allclose(branches[1], room)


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


def test_the_tree_does_not_branch_on_who_goes_first():
    """Two futures of the crossing car, one on the path when the ego arrives (0.4, over the 0.3 risk budget), one
    turning away (0.6): crossing traffic does not branch the tree, so it plans what one plan does, bit for bit,
    and stops before the junction (a yield and a go branch changed nothing in the closed loop: docs/planner.md, section 9)."""
    scene, forecasts = junction_scene()
    crossing = forecasts[1].trajectories[0]
    away = crossing * np.array([1.0, -1.0]) + np.array([0.0, -24.0])  # the mirror image: southwards, off the path
    forecasts = {1: AgentForecast(1, np.stack([away, crossing]), np.array([0.6, 0.4]))}
    tree = Planner(predictor=_NoPredictor(), config=PlannerConfig(max_branches=2), strict=True).plan(scene, forecasts)
    single = Planner(predictor=_NoPredictor(), strict=True).plan(scene, forecasts)
    assert tree.tree is None and tree.junction == single.junction == "yield"
    np.testing.assert_array_equal(tree.controls, single.controls)
    assert tree.trajectory[:, 0].max() <= -2.5 + 0.02
