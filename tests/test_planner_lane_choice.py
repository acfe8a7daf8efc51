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


# A junction on a straight road: the approach lane a:b:0 ends at x = -1, the junction's lane b:c:0 runs
# from x = 0 to 30, then c:d:0; 10 m/s everywhere. Agent 1 stands 12 m to the side of x = 15.
CROSSING = np.array([0.0, 8.0])  # crosses the junction's lane at 8 m/s: on it (|y| < 2 m) from 1.25 s to 1.75 s
TURNING_AWAY = np.array([0.0, -8.0])


def junction_choice(ego_x: float, ego_speed: float, modes: dict, split: bool = True):
    """The lane choice with agent 1's modes {velocity: probability}, likeliest first (``split=False``: one lane, no junction)."""
    x = np.arange(-60.0, 200.0)
    if split:
        pieces = [("a:b:0", x <= -1), ("b:c:0", (x >= 0) & (x <= 30)), ("c:d:0", x > 30)]
    else:
        pieces = [("a:d:0", x == x)]
    lanes = [Lane(name, np.stack([x[part], np.zeros(part.sum())], axis=1), 4.0, 10.0) for name, part in pieces]
    history = np.zeros((2, 11, 5))
    history[0, :, :4] = [ego_x, 0.0, ego_speed, 0.0]
    history[1, :, :2] = [15.0, -12.0]
    scene = Scene(0.0, DT, np.array([0, 1]), 0, history, np.ones((2, 11), bool), np.tile(SIZE, (2, 1)), lanes)
    t = np.arange(1, N + 1)[:, None] * DT
    velocities, probabilities = zip(*sorted(modes.items(), key=lambda item: -item[1]))
    trajectories = np.stack([np.array([15.0, -12.0]) + t * np.asarray(v) for v in velocities])
    forecast = AgentForecast(1, trajectories, np.array(probabilities), DT)
    ego = np.array([ego_x, 0.0, 0.0, ego_speed])
    return selector().choose(LaneGraph(lanes), ego, stack_modes(scene, {1: forecast}, N, epsilon=0.0), None, 0.0)


def junction_speed(ego_x: float, ego_speed: float, modes: dict, split: bool = True) -> float:
    return junction_choice(ego_x, ego_speed, modes, split).speed


def test_it_waits_for_crossing_traffic_at_the_end_of_its_lane_not_inside_the_junction():
    # The car is on the path at the 1.4 s and 1.6 s samples; the ego may arrive 1 s (headway) after that.
    # In the junction's lane it waits with its front at the approach lane's end: 10 - 2.5 = 7.5 m of room ...
    assert junction_speed(-10.0, 2.0, {tuple(CROSSING): 1.0}) == pytest.approx(7.5 / 2.6)
    # ... on a road without a junction, 7 m (a length and min_gap) before the car: 25 - 7 = 18 m.
    assert junction_speed(-10.0, 2.0, {tuple(CROSSING): 1.0}, split=False) == pytest.approx(18.0 / 2.6)


def test_inside_the_junction_it_yields_before_the_crossing_car_as_on_any_road():
    # Past the approach lane's end there is no line to wait at: 10 - 7 = 3 m of room.
    assert junction_speed(5.0, 2.0, {tuple(CROSSING): 1.0}) == pytest.approx(3.0 / 2.6)
    assert junction_speed(5.0, 2.0, {tuple(CROSSING): 1.0}, split=False) == pytest.approx(3.0 / 2.6)


def test_too_close_to_stop_at_the_line_it_yields_as_without_one():
    # At 8 m/s it needs 64 / 6 = 10.7 m to stop at 3 m/s^2: 1.5 m to the line is too short, the 12 m to the car is not.
    assert junction_speed(-4.0, 8.0, {tuple(CROSSING): 1.0}) == pytest.approx(12.0 / 2.6)


def test_entering_is_all_or_nothing_for_a_mode_of_at_least_check_probability():
    # A 30 % crossing mode holds the ego at the line as a certain one does, not 30 % of the way ...
    assert junction_speed(-10.0, 2.0, {tuple(CROSSING): 0.3, tuple(TURNING_AWAY): 0.7}) == pytest.approx(7.5 / 2.6)
    # ... while a 5 % one (below check_probability, 0.1) only takes its share off the lane's 10 m/s.
    assert junction_speed(-10.0, 2.0, {tuple(CROSSING): 0.05, tuple(TURNING_AWAY): 0.95}) == pytest.approx(0.05 * 7.5 / 2.6 + 0.95 * 10.0)
    # Without a junction the expectation holds at any probability.
    assert junction_speed(-10.0, 2.0, {tuple(CROSSING): 0.3, tuple(TURNING_AWAY): 0.7}, split=False) == pytest.approx(0.3 * 18.0 / 2.6 + 0.7 * 10.0)


def test_a_tree_branch_without_the_crossing_mode_is_not_held():
    choice = junction_choice(-10.0, 2.0, {tuple(CROSSING): 0.3, tuple(TURNING_AWAY): 0.7})  # modes: turning away, crossing
    assert choice.speed_given(np.array([True, True])) == pytest.approx(7.5 / 2.6)
    assert choice.speed_given(np.array([True, False])) == pytest.approx(10.0)
    assert choice.speed_given(np.array([False, True])) == pytest.approx(7.5 / 2.6)


def test_at_the_entry_it_waits_for_a_car_that_reaches_the_path_after_the_forecast():
    # At 3 m/s the car is on the path from 3.33 s to 4.67 s, after the 3 s forecast: the forecast
    # extended at its last velocity has it there at the 3.4-4.6 s samples, and the ego waits at the line.
    assert junction_speed(-10.0, 2.0, {(0.0, 3.0): 1.0}) == pytest.approx(7.5 / 5.6)
    # Only the wait at the entry reads the extension: on a road without a junction the car is not seen ...
    assert junction_speed(-10.0, 2.0, {(0.0, 3.0): 1.0}, split=False) == pytest.approx(10.0)
    # ... nor after ENTRY_LOOKAHEAD (3 s) more: at 1.5 m/s it reaches the path at 6.7 s.
    assert junction_speed(-10.0, 2.0, {(0.0, 1.5): 1.0}) == pytest.approx(10.0)


def test_the_lookahead_holds_the_ego_only_if_it_would_not_be_past_the_crossing_by_then():
    # At 2.2 m/s the car is on the path from 4.55 s (the 4.6-5.0 s samples of the lookahead), 35 m
    # ahead of the ego. At 10 m/s the ego is 46 m on at 4.6 s, past it by more than a length and
    # min_gap: not held; at 2 m/s it is 9 m on, and waits at the line.
    assert junction_speed(-20.0, 10.0, {(0.0, 2.2): 1.0}) == pytest.approx(10.0)
    assert junction_speed(-20.0, 2.0, {(0.0, 2.2): 1.0}) == pytest.approx(17.5 / 6.0)
