import numpy as np
import pytest
from highway_env.road.lane import CircularLane, SineLane, StraightLane
from highway_env.road.road import RoadNetwork

from tnt_plan.highway import LaneMap, sample_lane
from tnt_plan.highway.lanes import CHUNK_LENGTH

LANES = {
    "straight": StraightLane([0.0, 0.0], [80.0, 30.0]),
    "sine": SineLane([0.0, 0.0], [60.0, 0.0], amplitude=2.0, pulsation=2 * np.pi / 30, phase=0.3),
    "circular": CircularLane([0.0, 0.0], radius=20.0, start_phase=np.pi, end_phase=0.0, clockwise=False),
    "circular-clockwise": CircularLane([0.0, 0.0], radius=15.0, start_phase=-0.5, end_phase=0.4 * np.pi, clockwise=True),
}


@pytest.mark.parametrize("name", list(LANES))
def test_sample_lane_spacing_order_and_points_on_lane(name):
    lane = LANES[name]
    points = sample_lane(lane, spacing=1.0)
    s = np.array([lane.local_coordinates(p)[0] for p in points])
    r = np.array([lane.local_coordinates(p)[1] for p in points])
    assert np.all(np.diff(s) > 0), "points are in driving order"
    np.testing.assert_allclose(np.diff(s)[:-1], 1.0, atol=1e-6)
    np.testing.assert_allclose(r, 0.0, atol=1e-6)
    assert s[0] == pytest.approx(0.0, abs=1e-6) and s[-1] == pytest.approx(lane.length, abs=1e-6)
    chords = np.linalg.norm(np.diff(points, axis=0), axis=1)
    # s is arc length on straight and circular lanes, the base line's length on a sine lane.
    assert np.all(chords[:-1] > 0.9) and np.all(chords <= 1.1)


def test_lane_map_long_lane_is_sampled_near_the_query_only():
    network = RoadNetwork()
    network.add_lane("a", "b", StraightLane([0.0, 0.0], [10000.0, 0.0]))
    network.add_lane("a", "b", StraightLane([0.0, 4.0], [10000.0, 4.0]))
    lane_map = LaneMap(network)
    lanes = lane_map.lanes_near(np.array([5000.3, 1.0]), 50.0)
    assert [lane.id for lane in lanes] == ["a:b:0", "a:b:1"]
    for lane in lanes:
        assert np.all(np.linalg.norm(lane.centerline - [5000.3, 1.0], axis=1) <= 50.0)
        assert np.all(np.diff(lane.centerline[:, 0]) > 0)
        np.testing.assert_allclose(np.diff(lane.centerline[:, 0]), 1.0, atol=1e-6)  # seamless across chunks
        assert len(lane.centerline) > 95
    sampled = sum(len(points) for points in lane_map._chunks.values())
    assert sampled <= 2 * 3 * CHUNK_LENGTH + 10, "only the chunks around the query are sampled"
    assert lane_map.lanes_near(np.array([5000.0, 500.0]), 50.0) == []
    exported = lane_map.sampled_lanes()
    assert {lane.id for lane in exported} == {"a:b:0", "a:b:1"}


def test_lane_map_rejects_bad_spacing():
    with pytest.raises(ValueError, match="spacing"):
        LaneMap(RoadNetwork(), spacing=0.0)


def test_lanes_near_without_crop_gives_the_same_lanes_while_the_query_moves():
    network = RoadNetwork()
    network.add_lane("a", "b", StraightLane([0.0, 0.0], [10000.0, 0.0]))
    lane_map = LaneMap(network)
    first = lane_map.lanes_near(np.array([5010.0, 1.0]), 150.0, crop=False)
    later = lane_map.lanes_near(np.array([5030.0, 1.0]), 150.0, crop=False)
    assert len(first) == 1 and np.array_equal(first[0].centerline, later[0].centerline) and first[0].start == later[0].start
    # A superset of the cropped lane: every point within the radius is in it.
    cropped = lane_map.lanes_near(np.array([5030.0, 1.0]), 150.0)[0]
    assert first[0].start <= cropped.start and first[0].start + len(first[0].centerline) >= cropped.start + len(cropped.centerline)
    assert lane_map.lanes_near(np.array([5030.0, 400.0]), 150.0, crop=False) == []
    # The same run of chunks is the same read-only Lane: consecutive scenes share it (the planner's and
    # TNT's lane caches see it at once), and no one can change it under them.
    assert later[0] is first[0] and not first[0].centerline.flags.writeable
    moved = lane_map.lanes_near(np.array([5130.0, 1.0]), 150.0, crop=False)[0]
    assert moved is not first[0] and moved.start == first[0].start + CHUNK_LENGTH


def test_a_straight_lane_at_the_maps_edge_goes_on_where_the_simulator_drives():
    network = RoadNetwork()
    network.add_lane("a", "b", StraightLane([0.0, 0.0], [100.0, 0.0]))  # hands over to b -> c
    network.add_lane("b", "c", StraightLane([100.0, 0.0], [150.0, 0.0]))  # open end: nothing leaves c
    network.add_lane("b", "d", CircularLane([100.0, 20.0], 20.0, -np.pi / 2, 0.0, clockwise=True))  # curved, ends at the edge
    lane_map = LaneMap(network)
    far = {lane.id: lane for lane in lane_map.lanes_near(np.array([400.0, 0.5]), 60.0)}
    assert list(far) == ["b:c:0"], "only the open straight lane reaches 250 m past its end"
    points = far["b:c:0"].centerline
    np.testing.assert_allclose(points[:, 1], 0.0, atol=1e-9)
    assert points[:, 0].min() <= 341.0 and points[:, 0].max() >= 459.0
    np.testing.assert_allclose(np.diff(points[:, 0]), 1.0, atol=1e-6)
    assert far["b:c:0"].start == pytest.approx(points[0, 0] - 100.0), "s keeps counting from the lane's start"
    near = {lane.id: lane for lane in lane_map.lanes_near(np.array([100.0, 0.0]), 200.0)}
    assert near["a:b:0"].centerline[-1] == pytest.approx([100.0, 0.0]), "a lane that hands over ends where it ends"
    assert np.linalg.norm(near["b:d:0"].centerline[-1] - network.get_lane(("b", "d", 0)).position(network.get_lane(("b", "d", 0)).length, 0)) < 1e-6
    # The simulator's own vehicle on the open lane drives on along it.
    assert network.get_lane(("b", "c", 0)).position(300.0, 0.0) == pytest.approx([400.0, 0.0])
