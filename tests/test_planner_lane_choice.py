"""planner.lane_choice: LaneSelector's costs, hysteresis, gap check and target, on a hand-built two-lane road."""

import numpy as np
import pytest
from test_planner_integration import two_lane_scene  # lanes a:b:0 (y = 0) and a:b:1 (y = 4), the ego at the origin in lane 0

from planner.config import JunctionSettings, LaneChoiceSettings
from planner.errors import PlanningError
from planner.lane_choice import LaneSelector
from planner.lanes import LaneGraph
from planner.modes import stack_modes
from tnt_plan.forecast import AgentForecast
from tnt_plan.scene import Lane, Scene

N, DT = 30, 0.1
SIZE = np.array([5.0, 2.0])
EGO = np.array([0.0, 0.0, 0.0, 25.0])  # [x, y, heading, speed]: at the origin in lane a:b:0


def constant_velocity(scene):
    """Each other agent keeps its velocity: one mode, p = 1."""
    t = np.arange(1, N + 1)[:, None] * DT
    forecasts = {}
    for agent in scene.agent_ids.tolist():
        if agent != scene.ego_id:
            x, y, vx, vy, _ = scene.current(agent)
            forecasts[agent] = AgentForecast(agent, (np.array([x, y]) + t * np.array([vx, vy]))[None], np.ones(1), DT)
    return forecasts


def road(agents: dict):
    """(LaneGraph, ForecastModes) of a two-lane scene with these agents."""
    scene = two_lane_scene(agents)
    return LaneGraph(scene.lanes), stack_modes(scene, constant_velocity(scene), N, epsilon=0.0)


# The junction tests' arithmetic assumes a 1 s time margin, a 2 m/s^2 go acceleration, a 3 m/s^2 approach and no
# risk budget (not the defaults).
JUNCTION = JunctionSettings(time_margin=1.0, hysteresis=0.5, go_acceleration=2.0, approach_deceleration=3.0, risk=0.0)


def selector(**settings):
    return LaneSelector(LaneChoiceSettings(**settings), desired_speed=30.0, horizon=N, dt=DT, vehicle_length=5.0, junction=JUNCTION)


SLOW_AHEAD = {1: (30.0, 0.0, 12.0, 0.0, 0.0)}  # 12 m/s, 30 m ahead in the ego's lane


def test_a_slower_car_ahead_makes_it_choose_the_free_lane():
    """Behind a 12 m/s car with lane 1 free, lane 1 is chosen and costs less (only the change cost)."""
    graph, modes = road(SLOW_AHEAD)
    choice = selector().choose(graph, EGO, modes, None, 0.0)
    assert choice.lane_id == "a:b:1" and choice.changed
    assert choice.costs["a:b:1"] < choice.costs["a:b:0"]
    # Lane 0 loses 30 - (30 + 12 * 3 - 7) / (3 + 1) = 15.25 m/s; lane 1 only the change cost, 2.
    assert choice.costs == pytest.approx({"a:b:0": 15.25, "a:b:1": 2.0})
    assert choice.path.lane_ids[0] == "a:b:1"
    # Until it has left lane 0 the ego stays behind that lane's car: 14.75 m/s.
    assert choice.speed == pytest.approx(14.75)


def test_hysteresis_keeps_the_new_lane_during_the_dwell_time():
    """After a change, the old lane is not taken back before dwell_time, even once it is cheaper; after it, it is."""
    lanes = selector(dwell_time=2.0)
    graph, modes = road(SLOW_AHEAD)
    assert lanes.choose(graph, EGO, modes, None, 0.0).lane_id == "a:b:1"
    again = lanes.choose(graph, EGO, modes, None, 0.1)  # same scene, 0.1 s later
    assert again.lane_id == "a:b:1" and not again.changed
    assert again.costs["a:b:0"] == np.inf
    # Now lane 0 is free and lane 1 has an 18 m/s car: lane 0 is 3.75 m/s cheaper even with the change cost.
    graph, modes = road({1: (50.0, 4.0, 18.0, 0.0, 0.0)})
    for time in (0.5, 0.9, 1.3, 1.7):
        choice = lanes.choose(graph, EGO, modes, None, time)
        assert choice.lane_id == "a:b:1" and not choice.changed and choice.costs["a:b:0"] == np.inf
    choice = lanes.choose(graph, EGO, modes, None, 2.1)  # 2.1 s after the change
    assert choice.lane_id == "a:b:0" and choice.changed
    assert choice.costs == pytest.approx({"a:b:1": 5.75, "a:b:0": 2.0})


def test_a_change_gaining_less_than_change_cost_is_not_made():
    """A 20 m/s car ahead costs lane 0 4.25 m/s: with change_cost 5 the ego stays, with 3 it changes."""
    graph, modes = road({1: (50.0, 0.0, 20.0, 0.0, 0.0)})
    stay = selector(change_cost=5.0).choose(graph, EGO, modes, None, 0.0)
    assert stay.lane_id == "a:b:0" and not stay.changed
    assert stay.costs == pytest.approx({"a:b:0": 4.25, "a:b:1": 5.0})
    change = selector(change_cost=3.0).choose(graph, EGO, modes, None, 0.0)
    assert change.lane_id == "a:b:1" and change.changed


def test_a_faster_car_close_behind_in_the_target_lane_blocks_the_change():
    """A 30 m/s car 8 m behind in lane 1 makes lane 1 cost inf and the ego stays; 40 m behind it does not."""
    graph, modes = road({**SLOW_AHEAD, 2: (-8.0, 4.0, 30.0, 0.0, 0.0)})
    blocked = selector().choose(graph, EGO, modes, None, 0.0)
    assert blocked.costs["a:b:1"] == np.inf
    assert blocked.lane_id == "a:b:0" and not blocked.changed
    graph, modes = road({**SLOW_AHEAD, 2: (-40.0, 4.0, 30.0, 0.0, 0.0)})
    free = selector().choose(graph, EGO, modes, None, 0.0)
    assert free.lane_id == "a:b:1" and free.costs["a:b:1"] == pytest.approx(2.0)


def test_no_lane_in_the_ego_direction_raises_planning_error():
    """An ego heading pi on lanes along +x cannot be planned."""
    graph, modes = road({})
    with pytest.raises(PlanningError, match="direction"):
        selector().choose(graph, np.array([0.0, 0.0, np.pi, 25.0]), modes, None, 0.0)


def test_remember_makes_that_path_the_target_next_step():
    """A remembered lane-1 path is kept next step (no change, lane 0 pays the change cost); without it lane 0 is kept."""
    graph, modes = road({})
    lanes = selector()
    lanes.remember(graph.path(graph.index("a:b:1"), np.array([0.0, 4.0]), 50.0, 10.0, None), 0.0)
    choice = lanes.choose(graph, EGO, modes, None, 0.1)
    assert choice.lane_id == "a:b:1" and not choice.changed
    assert choice.costs == pytest.approx({"a:b:1": 0.0, "a:b:0": 2.0})
    fresh = selector().choose(graph, EGO, modes, None, 0.1)
    assert fresh.lane_id == "a:b:0" and fresh.costs == pytest.approx({"a:b:0": 0.0, "a:b:1": 2.0})


def three_lane_road(agents: dict):
    """Like ``road``, with a third lane a:b:2 at y = 8."""
    scene = two_lane_scene(agents)
    x = np.arange(-50.0, 300.0)
    lanes = [*scene.lanes, Lane("a:b:2", np.stack([x, np.full_like(x, 8.0)], axis=1), 4.0, 30.0)]
    scene = Scene(scene.time, scene.dt, scene.agent_ids, scene.ego_id, scene.history, scene.valid, scene.size, lanes)
    return LaneGraph(scene.lanes), stack_modes(scene, constant_velocity(scene), N, epsilon=0.0)


def test_one_lane_change_at_a_time():
    """Mid-change (still in lane 0, target lane 1), a car closing in lane 1 makes it abort to lane 0, not hop on to lane 2."""
    lanes = selector(dwell_time=0.0)
    graph, modes = three_lane_road(SLOW_AHEAD)
    assert lanes.choose(graph, EGO, modes, None, 0.0).lane_id == "a:b:1"  # the change starts; the ego is still in lane 0
    graph, modes = three_lane_road({**SLOW_AHEAD, 2: (-6.0, 4.0, 32.0, 0.0, 0.0)})  # a fast car right behind in lane 1
    choice = lanes.choose(graph, EGO, modes, None, 0.1)
    assert set(choice.costs) == {"a:b:0", "a:b:1"}, "lane 2 is not a candidate before the ego has left lane 0"
    assert choice.lane_id == "a:b:0" and choice.costs["a:b:1"] == np.inf


def test_the_speed_given_some_modes_is_the_expectation_over_them():
    """A branch of the scenario tree that only answers some modes gets the speed they allow."""
    graph, modes = road(SLOW_AHEAD)
    choice = selector().choose(graph, EGO, modes, None, 0.0)
    assert choice.speed_given(np.ones(modes.count, bool)) == choice.speed  # every mode: the lane choice's own
    assert choice.limiting_modes().tolist() == [True]  # the slow car takes speed off lane 0, which limits the ego
    assert choice.speed_given(np.zeros(modes.count, bool)) == pytest.approx(30.0)  # without it: the desired speed


# A junction on a straight road: the approach lane a:b:0 ends at x = -1, the junction's lane b:c:0 runs
# from x = 0 to 30, then c:d:0; 10 m/s everywhere. Agent 1 stands 12 m to the side of x = 15 and crosses
# northwards: its modes overlap the path (|y| < 2 m + 1 m) from 9 / v to 15 / v seconds.
CROSSING = np.array([0.0, 8.0])  # on the path from 1.1 s to 1.9 s
TURNING_AWAY = np.array([0.0, -8.0])
HOLD = 0.0 - 2.5  # a yielding ego's centre stops with its front where the junction's lane starts


def stop_x(choice, stop=None) -> float:
    """x of the point where the choice's path says the ego stops."""
    return float(choice.path.sample(np.array([choice.stop if stop is None else stop]))[0][0, 0])


def junction_choice(ego_x: float, ego_speed: float, modes: dict, split: bool = True, lanes=None, time: float = 0.0):
    """The lane choice with agent 1's modes {velocity: probability}, likeliest first (``split=False``: one lane, no junction)."""
    x = np.arange(-60.0, 200.0)
    if split:
        pieces = [("a:b:0", x <= -1), ("b:c:0", (x >= 0) & (x <= 30)), ("c:d:0", x > 30)]
    else:
        pieces = [("a:d:0", x == x)]
    road = [Lane(name, np.stack([x[part], np.zeros(part.sum())], axis=1), 4.0, 10.0) for name, part in pieces]
    history = np.zeros((2, 11, 5))
    history[0, :, :4] = [ego_x, 0.0, ego_speed, 0.0]
    history[1, :, :2] = [15.0, -12.0]
    scene = Scene(time, DT, np.array([0, 1]), 0, history, np.ones((2, 11), bool), np.tile(SIZE, (2, 1)), road)
    t = np.arange(1, N + 1)[:, None] * DT
    velocities, probabilities = zip(*sorted(modes.items(), key=lambda item: -item[1]))
    trajectories = np.stack([np.array([15.0, -12.0]) + t * np.asarray(v) for v in velocities])
    forecast = AgentForecast(1, trajectories, np.array(probabilities), DT)
    ego = np.array([ego_x, 0.0, 0.0, ego_speed])
    return (lanes or selector()).choose(LaneGraph(road), ego, stack_modes(scene, {1: forecast}, N, epsilon=0.0), None, time)


def test_a_car_that_crosses_before_the_ego_arrives_lets_it_go_at_the_lanes_speed():
    # From -10 at 2 m/s the ego's front reaches the car's path at about 3.6 s, 1.7 s after the car has left it.
    choice = junction_choice(-10.0, 2.0, {tuple(CROSSING): 1.0})
    assert choice.junction.action == "go" and choice.stop == np.inf and choice.speed == pytest.approx(10.0)


def test_a_car_that_arrives_with_the_ego_makes_it_yield_at_the_line():
    # At 2.5 m/s the car is on the path from 3.6 s on (the forecast carried on past 3 s), when the ego gets there.
    choice = junction_choice(-30.0, 8.0, {(0.0, 2.5): 1.0})
    assert choice.junction.action == "yield" and stop_x(choice) == pytest.approx(HOLD)
    assert choice.speed == pytest.approx(min(10.0, np.sqrt(2 * 3.0 * (HOLD + 30.0))))
    # Nearer the line the speed is the one that stops it there at yield_deceleration (3 m/s^2).
    near = junction_choice(-8.0, 2.0, {(0.0, 2.5): 1.0})
    assert near.junction.action == "yield" and near.speed == pytest.approx(np.sqrt(2 * 3.0 * (HOLD + 8.0)))
    # Without a junction there is no line to wait at and no decision: the crossing only limits the speed while on the lane.
    assert junction_choice(-30.0, 8.0, {(0.0, 2.5): 1.0}, split=False).junction is None


def test_too_close_to_stop_before_the_line_it_commits():
    # At 8 m/s it needs 64 / 6 = 10.7 m to stop at 3 m/s^2; from -10 there are 6.5 m to the hold line.
    choice = junction_choice(-10.0, 8.0, {(0.0, 2.5): 1.0})
    assert choice.junction.action == "go" and choice.stop == np.inf


def test_a_mode_below_check_probability_does_not_hold_the_ego():
    assert junction_choice(-30.0, 8.0, {(0.0, 2.5): 0.05, tuple(TURNING_AWAY): 0.95}).junction.action == ""
    held = junction_choice(-30.0, 8.0, {(0.0, 2.5): 0.3, tuple(TURNING_AWAY): 0.7})
    assert held.junction.action == "yield" and stop_x(held, held.stop) == pytest.approx(HOLD)


def test_the_decision_holds_with_hysteresis():
    lanes = selector()
    assert junction_choice(-30.0, 2.0, {(0.0, 2.5): 1.0}, lanes=lanes).junction.action == "yield"
    # From -20 at 10 m/s the ego clears the path at 3.95 s; a car on it from 5.0 s leaves a fresh decision 1.05 s: go ...
    assert junction_choice(-20.0, 10.0, {(0.0, 1.85): 1.0}).junction.action == "go"
    # ... but a yielding ego needs the hysteresis (0.5 s) on top of the 1 s margin.
    assert junction_choice(-20.0, 10.0, {(0.0, 1.85): 1.0}, lanes=lanes, time=0.1).junction.action == "yield"
    # A car there from 4.2 s leaves 0.25 s: a fresh decision yields, a committed ego still able to stop keeps going,
    # since it clears the car's path before the car arrives (it yields again only with no margin at all).
    assert junction_choice(-20.0, 10.0, {(0.0, 2.2): 1.0}).junction.action == "yield"
    going = selector()
    assert junction_choice(-10.0, 2.0, {tuple(CROSSING): 1.0}, lanes=going).junction.action == "go"
    assert junction_choice(-20.0, 10.0, {(0.0, 2.2): 1.0}, lanes=going, time=0.1).junction.action == "go"
    # A decision is forgotten between episodes (time going back) and after a gap longer than ``release``.
    assert junction_choice(-20.0, 10.0, {(0.0, 2.2): 1.0}, lanes=going, time=5.0).junction.action == "yield"
