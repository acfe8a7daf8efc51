"""planner.lane_choice: LaneSelector's costs, hysteresis, gap check and target, on a hand-built two-lane road."""

import numpy as np
import pytest
from test_planner_integration import two_lane_scene  # lanes a:b:0 (y = 0) and a:b:1 (y = 4), the ego at the origin in lane 0

from planner.config import LaneChoiceSettings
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


def selector(**settings):
    return LaneSelector(LaneChoiceSettings(**settings), desired_speed=30.0, horizon=N, dt=DT, vehicle_length=5.0)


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
