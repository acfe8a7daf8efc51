"""planner.lanes: lane ids, reference paths (project / sample) and the lane graph, on hand-built lanes."""

import numpy as np
import pytest

from planner.config import LaneGraphSettings
from planner.lanes import LaneGraph, ReferencePath, parse_lane_id
from planner.route import RouteEdge
from tnt_plan.scene import Lane


def straight(lane_id, x0, y0, length=50, heading=0.0, width=4.0):
    """A straight lane from (x0, y0) along ``heading``, points 1 m apart."""
    s = np.arange(length + 1.0)
    return Lane(lane_id, np.stack([x0 + s * np.cos(heading), y0 + s * np.sin(heading)], axis=1), width, 30.0)


def reference(points):
    return ReferencePath(points, np.full(len(points), np.inf), np.full(len(points), 4.0), ("l",))


def arc_points(radius=20.0, angle=np.pi / 2):
    """A left-turning arc from the origin heading +x (centre (0, radius)), points ~1 m apart."""
    theta = np.linspace(0.0, angle, int(radius * angle) + 1)
    return np.stack([radius * np.sin(theta), radius - radius * np.cos(theta)], axis=1)


def parallel(order=(0, 1, 2)):
    """Three parallel lanes a:b:i at y = 4 i along +x, listed in ``order``."""
    return LaneGraph([straight(f"a:b:{i}", 0.0, 4.0 * i) for i in order])


# -- parse_lane_id ---------------------------------------------------------------------------


def test_parse_lane_id_reads_from_to_index():
    """'from:to:i' splits into (from, to, int(i)), negative indices included."""
    assert parse_lane_id("a:b:0") == ("a", "b", 0)
    assert parse_lane_id("a:b:-1") == ("a", "b", -1)
    assert parse_lane_id("node1:node2:12") == ("node1", "node2", 12)


@pytest.mark.parametrize("lane_id", ["", "a:b", "a:b:c", "a:b:0:1", "12345", "a:b:1.5", "a:b:"])
def test_parse_lane_id_returns_none_for_other_forms(lane_id):
    """Ids that are not 'from:to:int' (real-data lanes) parse to None."""
    assert parse_lane_id(lane_id) is None


# -- ReferencePath ---------------------------------------------------------------------------


def test_straight_path_projects_arc_length_and_signed_lateral():
    """On a path along +x, s is x and the lateral offset is +y (left normal positive)."""
    path = reference(np.stack([np.arange(0.0, 21.0), np.zeros(21)], axis=1))
    s, lateral = path.project(np.array([[3.5, 1.25], [10.0, -2.0], [19.2, 0.0]]))
    np.testing.assert_allclose(s, [3.5, 10.0, 19.2], atol=1e-9)
    np.testing.assert_allclose(lateral, [1.25, -2.0, 0.0], atol=1e-9)
    assert path.length == pytest.approx(20.0)


def test_straight_path_sample_then_project_round_trips():
    """Points sampled at s, offset along the left normal, project back to (s, offset)."""
    path = reference(np.stack([np.arange(0.0, 21.0), np.zeros(21)], axis=1))
    s = np.array([0.0, 2.3, 7.9, 15.5])
    points, tangents, headings = path.sample(s)
    np.testing.assert_allclose(points, np.stack([s, np.zeros(4)], axis=1), atol=1e-9)
    np.testing.assert_allclose(tangents, np.tile([1.0, 0.0], (4, 1)), atol=1e-9)
    np.testing.assert_allclose(headings, 0.0, atol=1e-9)
    normal = np.stack([-tangents[:, 1], tangents[:, 0]], axis=1)
    s_back, lateral = path.project(points + 0.8 * normal)
    np.testing.assert_allclose(s_back, s, atol=1e-9)
    np.testing.assert_allclose(lateral, 0.8, atol=1e-9)


def test_arc_path_projects_inside_positive_outside_negative():
    """On a left-turning circle arc, a point 1 m inside has lateral +1, 1.5 m outside -1.5, s = R * angle."""
    radius, angle = 20.0, 0.6
    path = reference(arc_points(radius))
    assert path.length == pytest.approx(radius * np.pi / 2, abs=0.01)
    inside = [(radius - 1.0) * np.sin(angle), radius - (radius - 1.0) * np.cos(angle)]
    outside = [(radius + 1.5) * np.sin(angle), radius - (radius + 1.5) * np.cos(angle)]
    s, lateral = path.project(np.array([inside, outside]))
    np.testing.assert_allclose(s, radius * angle, atol=0.1)  # chords of ~1 m on R = 20 m
    np.testing.assert_allclose(lateral, [1.0, -1.5], atol=0.02)


def test_arc_path_sample_then_project_round_trips():
    """On the arc, sample(s) projects back to s with lateral 0, and its heading is about s / R."""
    radius = 20.0
    path = reference(arc_points(radius))
    s = np.array([3.3, 10.0, 25.0])
    points, tangents, headings = path.sample(s)
    np.testing.assert_allclose(np.linalg.norm(points - [0.0, radius], axis=1), radius, atol=0.01)
    s_back, lateral = path.project(points)
    np.testing.assert_allclose(s_back, s, atol=1e-6)
    np.testing.assert_allclose(lateral, 0.0, atol=1e-6)
    np.testing.assert_allclose(headings, s / radius, atol=0.03)
    normal = np.stack([-tangents[:, 1], tangents[:, 0]], axis=1)
    _, lateral = path.project(points - 0.7 * normal)  # to the right: negative
    np.testing.assert_allclose(lateral, -0.7, atol=0.02)


def test_incremental_projection_equals_the_k_d_tree_one_along_a_drive():
    """project_point walked from the last answer gives project's s and lateral, bit for bit, for a car
    weaving along an arc (and point_at gives sample's point)."""
    path = reference(np.vstack([np.stack([np.arange(-20.0, 0.0), np.zeros(20)], axis=1), arc_points(25.0, np.pi)]))
    rng = np.random.default_rng(3)
    s_true = np.cumsum(rng.uniform(0.0, 3.5, 40))  # up to 35 m/s at 0.1 s
    points, tangents, _ = path.sample(s_true)
    queries = points + rng.uniform(-3.0, 3.0, (40, 1)) * np.stack([-tangents[:, 1], tangents[:, 0]], axis=1)
    s_ref, lateral_ref = path.project(queries)
    vertex = None
    for query, s_expected, lateral_expected in zip(queries, s_ref, lateral_ref):
        s, lateral, vertex = path.project_point(float(query[0]), float(query[1]), vertex)
        assert (s, lateral) == (s_expected, lateral_expected)
        assert path.point_at(s + 7.0) == tuple(path.sample(np.array([s + 7.0]))[0][0])
    # a hint far off (another part of the path) still walks to the nearest vertex
    assert path.project_point(float(queries[-1, 0]), float(queries[-1, 1]), 0)[:2] == (s_ref[-1], lateral_ref[-1])


# -- LaneGraph.successor ---------------------------------------------------------------------


def test_successor_prefers_the_lane_starting_at_the_end():
    """A lane continues into the lane starting at its end (gap 0), not one starting 5 m further."""
    graph = LaneGraph([straight("a:b:0", 0.0, 0.0), straight("b:c:1", 55.0, 0.0), straight("b:c:0", 50.0, 0.0)])
    assert graph.lanes[graph.successor(0, None)].id == "b:c:0"
    # Gapless wins even bending 45 degrees, against a straight lane with the same index 1.5 m on.
    bend = straight("b:c:1", 50.0, 0.0, heading=np.pi / 4)
    graph = LaneGraph([straight("a:b:0", 0.0, 0.0), straight("b:c:0", 51.5, 0.0), bend])
    assert graph.lanes[graph.successor(0, None)].id == "b:c:1"


def test_successor_joins_across_a_gap_up_to_join_distance():
    """A successor across a gap of <= LaneGraphSettings.join_distance (8 m) is joined; beyond it there is none."""
    assert LaneGraphSettings().join_distance == 8.0
    joined = LaneGraph([straight("a:b:0", 0.0, 0.0), straight("b:c:0", 57.9, 0.0)])
    assert joined.successor(0, None) == 1
    apart = LaneGraph([straight("a:b:0", 0.0, 0.0), straight("b:c:0", 58.5, 0.0)])
    assert apart.successor(0, None) is None


def test_successor_follows_the_route_at_a_fork():
    """At a fork, straight on wins without a route; the lane on the route's next edge wins with one."""
    graph = LaneGraph([straight("a:b:0", 0.0, 0.0), straight("b:c:0", 50.0, 0.0), straight("b:d:0", 50.0, 0.0, heading=0.5)])
    assert graph.lanes[graph.successor(0, None)].id == "b:c:0"
    assert graph.lanes[graph.successor(0, [RouteEdge("a", "b"), RouteEdge("b", "d")])].id == "b:d:0"
    assert graph.lanes[graph.successor(0, [RouteEdge("a", "b"), RouteEdge("b", "c")])].id == "b:c:0"


# -- neighbours, locate, road bounds ------------------------------------------------------------


def test_neighbours_on_three_parallel_lanes():
    """+1 is the neighbour on the positive-lateral (left-normal, higher y) side, -1 the other."""
    graph = parallel(order=(2, 0, 1))  # graph indices differ from lane numbers

    def ids(k):
        beside = graph.neighbours(k, np.array([20.0, graph.lanes[k].centerline[0, 1]]))
        return {side: graph.lanes[v].id for side, v in beside.items()}

    assert ids(graph.index("a:b:1")) == {-1: "a:b:0", 1: "a:b:2"}
    assert ids(graph.index("a:b:0")) == {1: "a:b:1"}
    assert ids(graph.index("a:b:2")) == {-1: "a:b:1"}


def test_locate_picks_the_lane_the_point_is_in():
    """A point at y = 3.4 is in the lane at y = 4, one at y = 1.5 in the lane at y = 0, for headings within 90 degrees."""
    graph = parallel()
    for heading in (0.0, 0.3, np.pi / 2 - 0.1, -(np.pi / 2 - 0.1)):
        assert graph.lanes[graph.locate(np.array([20.0, 3.4]), heading)].id == "a:b:1"
    assert graph.lanes[graph.locate(np.array([20.0, 1.5]), 0.0)].id == "a:b:0"


@pytest.mark.parametrize("heading", [np.pi, np.pi / 2 + 0.1, -(np.pi / 2 + 0.1)])
def test_locate_returns_none_without_a_lane_within_90_degrees(heading):
    """No lane runs within 90 degrees of the heading: None."""
    assert parallel().locate(np.array([20.0, 3.4]), heading) is None


def test_road_bounds_grow_over_touching_lanes():
    """On the middle of three touching 4 m lanes the strip spans -6..+6."""
    graph = parallel()
    centres = np.stack([np.arange(10.0, 21.0), np.full(11, 4.0)], axis=1)
    lower, upper = graph.road_bounds(centres, np.tile([1.0, 0.0], (11, 1)), np.full(11, 4.0))
    np.testing.assert_allclose(lower, -6.0)
    np.testing.assert_allclose(upper, 6.0)
    # From an outer lane the strip grows over both others, one after the other.
    lower, upper = graph.road_bounds(centres - [0.0, 4.0], np.tile([1.0, 0.0], (11, 1)), np.full(11, 4.0))
    np.testing.assert_allclose(lower, -2.0)
    np.testing.assert_allclose(upper, 10.0)


def test_road_bounds_of_a_single_lane_ignore_a_lane_not_touching():
    """One 4 m lane spans -2..+2; a parallel lane 5 m beyond its edge does not widen it."""
    graph = LaneGraph([straight("a:b:0", 0.0, 4.0), straight("x:y:0", 0.0, 13.0)])
    centres = np.stack([np.arange(10.0, 21.0), np.full(11, 4.0)], axis=1)
    lower, upper = graph.road_bounds(centres, np.tile([1.0, 0.0], (11, 1)), np.full(11, 4.0))
    np.testing.assert_allclose(lower, -2.0)
    np.testing.assert_allclose(upper, 2.0)


# -- path ------------------------------------------------------------------------------------


def test_path_follows_successors_resampled_and_covering_behind_and_ahead():
    """The path runs `behind` m before the position to `ahead` m after it, on into the (curving) successor, ~1 m apart."""
    curve = arc_points(radius=50.0, angle=1.0) + [40.0, 0.0]
    graph = LaneGraph([straight("a:b:0", 0.0, 0.0, length=40), Lane("b:c:0", curve, 4.0, 20.0)])
    path = graph.path(0, np.array([30.0, 0.0]), ahead=40.0, behind=10.0, route=None)
    assert path.lane_ids == ("a:b:0", "b:c:0")
    spacing = np.diff(path.arc)
    np.testing.assert_allclose(spacing[:-1], 1.0, atol=1e-6)
    assert 0.0 < spacing[-1] <= 1.0 + 1e-6
    s_ego, lateral = path.project(np.array([[30.0, 0.0]]))
    assert lateral[0] == pytest.approx(0.0, abs=1e-9)
    assert s_ego[0] >= 10.0 - 1e-6 and path.length - s_ego[0] >= 40.0
    np.testing.assert_allclose(path.sample(s_ego - 10.0)[0], [[20.0, 0.0]], atol=1e-6)
    # 30 m on, the path is on the successor's curve, with its lane data.
    point = path.sample(s_ego + 30.0)[0][0]
    assert np.linalg.norm(curve - point, axis=1).min() < 0.05
    assert path.lane_at(float(s_ego[0]) + 30.0) == "b:c:0" and path.lane_at(float(s_ego[0])) == "a:b:0"
    assert path.value_at(path.speed_limit, s_ego + 30.0)[0] == 20.0 and path.value_at(path.speed_limit, s_ego)[0] == 30.0


# -- construction ----------------------------------------------------------------------------


def test_lane_graph_needs_a_lane_with_two_points():
    """No lanes, or only one-point lanes, is a ValueError; one-point lanes are dropped otherwise."""
    with pytest.raises(ValueError, match="two or more"):
        LaneGraph([])
    with pytest.raises(ValueError, match="two or more"):
        LaneGraph([Lane("a:b:0", np.zeros((1, 2))), Lane("a:b:1", np.ones((1, 2)))])
    graph = LaneGraph([Lane("a:b:0", np.zeros((1, 2))), straight("a:b:1", 0.0, 4.0)])
    assert [lane.id for lane in graph.lanes] == ["a:b:1"]


def test_path_behind_follows_the_lane_and_extends_straight_before_its_start():
    """`behind` metres back run along a curved lane; before the lane's start the path goes on straight."""
    curve = arc_points(radius=50.0, angle=1.0)
    graph = LaneGraph([Lane("a:b:0", curve, 4.0, 30.0)])
    on_curve = curve[30]
    path = graph.path(0, on_curve, ahead=10.0, behind=10.0, route=None)
    s_ego, _ = path.project(on_curve[None])
    back = path.sample(s_ego - 10.0)[0][0]
    assert np.linalg.norm(curve - back, axis=1).min() < 0.05  # on the arc, not on its tangent (1 m off)
    near_start = graph.path(0, curve[3], ahead=10.0, behind=10.0, route=None)
    s_ego, _ = near_start.project(curve[3][None])
    assert s_ego[0] >= 10.0 - 1e-6
    first = (curve[1] - curve[0]) / np.linalg.norm(curve[1] - curve[0])
    # 10 m back: 3 m along the lane, then 7 m on the straight extension before it.
    np.testing.assert_allclose(near_start.sample(s_ego - 10.0)[0][0], curve[0] - 7.0 * first, atol=0.02)


@pytest.mark.parametrize("lane_id", ["a:b:--1", "a:b:\u00b2", "a:b:+1"])
def test_parse_lane_id_rejects_what_int_would_not_read(lane_id):
    assert parse_lane_id(lane_id) is None


def test_lane_end_is_where_the_path_hands_over_to_the_next_lane():
    points = np.stack([np.arange(0.0, 20.0), np.zeros(20)], axis=1)
    path = ReferencePath(points, np.full(20, np.inf), np.full(20, 4.0), ("a:b:0", "b:c:0"), lane_of_point=(np.arange(20) >= 12).astype(int))
    assert path.lane_end(3.0) == pytest.approx(12.0)
    assert path.lane_end(11.5) == pytest.approx(12.0)
    assert path.lane_end(12.0) == np.inf  # the last lane: the path never leaves it
    assert path.lane_end(15.0) == np.inf


def test_the_path_takes_its_lanes_only_as_far_as_the_cut():
    """A kilometre of lane, then a bend: the path cut 40 m past 50 m ahead holds about 100 m of the lane and its straight
    extension, not the whole kilometre, and projects what lies within the cut as the uncut path does."""
    bend = Lane("b:c:0", arc_points(radius=20.0) + np.array([1000.0, 0.0]), 4.0, 30.0)
    graph = LaneGraph([straight("a:b:0", 0.0, 0.0, length=1000), bend])
    route = [RouteEdge("a", "b", (0,)), RouteEdge("b", "c", (0,))]
    whole = graph.path(0, np.array([100.0, 0.0]), 50.0, 10.0, route, beyond=2000.0)
    cut = graph.path(0, np.array([100.0, 0.0]), 50.0, 10.0, route, beyond=40.0)
    assert whole.lane_ids == cut.lane_ids == ("a:b:0",)  # the same lanes: the cut drops points, not the chain's lanes
    assert len(whole.points) > 900 and len(cut.points) < 200
    queries = np.array([[95.0, 1.0], [150.0, -2.0], [189.0, 0.5]])
    for a, b in zip(whole.project(queries), cut.project(queries)):
        np.testing.assert_allclose(a, b, atol=1e-9)
    near_end = graph.path(0, np.array([990.0, 0.0]), 50.0, 10.0, route, beyond=40.0)
    assert near_end.lane_ids == ("a:b:0", "b:c:0") and near_end.points[:, 1].max() > 15.0  # the bend, cut 40 m on, is in it
