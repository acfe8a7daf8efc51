"""planner.route: the route's edges and which of their lanes lead on along it."""

import dataclasses

import numpy as np
import pytest

from planner.route import RouteEdge, admissible_lanes


def lanes_along_x(x0, x1, ys):
    """(start, end) of straight lanes from x0 to x1 at the given y's (lane 0, 1, ...)."""
    return [(np.array([x0, y]), np.array([x1, y])) for y in ys]


def test_route_edge_defaults_to_any_lane_and_is_frozen():
    """RouteEdge's lanes default to None (any), and edges cannot be changed."""
    edge = RouteEdge("a", "b")
    assert edge.lanes is None and (edge.start, edge.end) == ("a", "b")
    with pytest.raises(dataclasses.FrozenInstanceError):
        edge.lanes = frozenset({0})


def test_last_edge_admits_every_lane():
    """The destination edge admits all of its lanes; straight-through lanes keep every lane of the edge before."""
    ends = {("a", "b"): lanes_along_x(0.0, 100.0, [0.0, 4.0]), ("b", "c"): lanes_along_x(100.0, 200.0, [0.0, 4.0, 8.0])}
    route = admissible_lanes([("a", "b"), ("b", "c")], ends)
    assert route == [RouteEdge("a", "b", frozenset({0, 1})), RouteEdge("b", "c", frozenset({0, 1, 2}))]


def test_an_exit_lane_beside_the_road_admits_only_the_adjacent_lane_before_it():
    """b->c gains an exit lane 2 at y = 8 that alone leads to c->d: only lane 1 (y = 4) of a->b is admissible."""
    ends = {
        ("a", "b"): lanes_along_x(0.0, 100.0, [0.0, 4.0]),
        ("b", "c"): lanes_along_x(100.0, 200.0, [0.0, 4.0, 8.0]),
        ("c", "d"): [(np.array([200.0, 8.0]), np.array([250.0, 40.0]))],  # the exit road, from lane 2's end
    }
    route = admissible_lanes([("a", "b"), ("b", "c"), ("c", "d")], ends)
    assert [edge.lanes for edge in route] == [frozenset({1}), frozenset({2}), frozenset({0})]
    assert [(edge.start, edge.end) for edge in route] == [("a", "b"), ("b", "c"), ("c", "d")]


def test_an_edge_without_lane_data_gets_none_and_frees_the_edge_before():
    """An edge missing from ``ends`` (or with no lanes) gets lanes=None; the edge before then admits all its lanes."""
    ends = {
        ("a", "b"): lanes_along_x(0.0, 100.0, [0.0, 4.0]),
        ("b", "c"): [],
        ("c", "d"): [(np.array([300.0, 40.0]), np.array([350.0, 40.0]))],
    }
    route = admissible_lanes([("a", "b"), ("b", "c"), ("c", "d"), ("d", "e")], ends)
    assert [edge.lanes for edge in route] == [frozenset({0, 1}), None, frozenset({0}), None]
