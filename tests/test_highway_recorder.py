import numpy as np
import pytest

from tnt_plan.highway import EGO_ID, SceneRecorder, make_env
from tnt_plan.highway.recorder import PERCEPTION_MARGIN


def run(env, recorder, steps):
    for _ in range(steps):
        env.step(np.array([0.0, 0.0], dtype=np.float32))
        recorder.record(env)


def test_scene_before_reset_is_an_error():
    with pytest.raises(ValueError, match="reset"):
        SceneRecorder().scene()


def test_merge_first_frame_masks_and_stable_ids():
    env = make_env("merge", seed=0)
    recorder = SceneRecorder(history_steps=10)
    recorder.reset(env)
    scene = recorder.scene()
    assert scene.ego_id == EGO_ID and recorder.vehicle(EGO_ID) is env.unwrapped.vehicle
    assert scene.valid[:, -1].all() and not scene.valid[:, :-1].any(), "only the first frame is observed"
    # About 1 m apart: points are 1 m apart in the lane's s, which on merge's sine lane is longitudinal.
    assert scene.lanes and all(np.all(np.linalg.norm(np.diff(l.centerline, axis=0), axis=1) <= 1.02) for l in scene.lanes)
    vehicles = {agent: recorder.vehicle(agent) for agent in scene.agent_ids}
    run(env, recorder, 15)
    scene = recorder.scene()
    assert scene.valid.all(), "after 15 steps every vehicle present from the start has a full history"
    for agent in scene.agent_ids:
        assert recorder.vehicle(agent) is vehicles[agent], "a vehicle keeps its id"
        row = scene.index_of(agent)
        np.testing.assert_allclose(scene.history[row, -1, :2], vehicles[agent].position)
        np.testing.assert_allclose(scene.history[row, -1, 4], vehicles[agent].heading)
    ego_track = scene.history[scene.index_of(EGO_ID), :, 0]
    assert np.all(np.diff(ego_track) > 0)
    assert scene.time == pytest.approx(1.5)


def test_intersection_vehicles_appear_and_disappear():
    env = make_env("intersection", seed=3, spawn_probability=1.0, duration=30, neighbour_vehicles_connected_lanes=False)  # the traffic it was written for
    recorder = SceneRecorder(history_steps=10, agent_range=1000.0)
    recorder.reset(env)
    seen = {}
    appeared, disappeared = [], []
    previous = set()
    for _ in range(120):
        run(env, recorder, 1)
        scene = recorder.scene()
        ids = set(scene.agent_ids.tolist())
        for agent in ids:
            vehicle = recorder.vehicle(agent)
            assert seen.setdefault(agent, vehicle) is vehicle, "ids are never reused"
        for agent in ids - previous:
            if previous:
                appeared.append(agent)
                row = scene.index_of(agent)
                assert scene.valid[row, -1] and not scene.valid[row, :-1].any(), "slots before a vehicle appeared are invalid"
        disappeared.extend(previous - ids)
        previous = ids
        if env.unwrapped.vehicle.crashed:
            break
    assert appeared, "spawn_probability=1 adds vehicles during the episode"
    assert disappeared, "vehicles that leave the intersection are removed"
    assert min(appeared) > 0 and sorted(appeared) == appeared, "a new vehicle gets a new, larger id"
    for agent in disappeared:
        assert recorder.vehicle(agent) not in env.unwrapped.road.vehicles


def test_tracks_cover_the_episode():
    env = make_env("highway", seed=0, vehicles_count=10)
    recorder = SceneRecorder()
    recorder.reset(env)
    run(env, recorder, 5)
    ids, states, valid, size = recorder.tracks()
    assert states.shape == (len(ids), 6, 5) and valid.all()
    np.testing.assert_allclose(size[0], [5.0, 2.0])


def test_a_scene_covers_the_lanes_around_every_vehicle_in_it():
    env = make_env("highway", seed=2, lanes_count=4, vehicles_count=40)
    recorder = SceneRecorder(lane_range=100.0)
    recorder.reset(env)
    run(env, recorder, 5)
    scene = recorder.scene()
    centre, radius = scene.lane_region
    np.testing.assert_allclose(centre, scene.current(EGO_ID)[:2])
    farthest = max(np.linalg.norm(scene.current(a)[:2] - centre) for a in scene.agent_ids)
    assert farthest > 50.0 and radius == pytest.approx(farthest + 100.0 + PERCEPTION_MARGIN)
    assert all(scene.covers(scene.current(a)[:2], 100.0) for a in scene.agent_ids)
    # Perception that puts the farthest vehicle a few metres off still finds its lanes covered.
    assert all(scene.covers(scene.current(a)[:2] + [0.9 * PERCEPTION_MARGIN, 0.0], 100.0) for a in scene.agent_ids)
    # Every map lane point within the region is in the scene (the map's lanes are straight here).
    points = np.concatenate([lane.centerline for lane in scene.lanes])
    for lane in recorder.lane_map.lanes_near(centre, radius + 50.0):
        inside = lane.centerline[np.linalg.norm(lane.centerline - centre, axis=1) <= radius - 1.0]
        assert np.min(np.linalg.norm(inside[:, None] - points[None], axis=2), axis=1).max() < 1e-9


def test_future_is_where_an_agent_went_or_none():
    env = make_env("highway", seed=2, lanes_count=4, vehicles_count=20)
    recorder = SceneRecorder()
    recorder.reset(env)
    run(env, recorder, 6)
    ids, states, valid, _ = recorder.tracks()
    future = recorder.future(EGO_ID, 1, 5)
    np.testing.assert_allclose(future, states[0, 2:7, :2])
    assert recorder.future(EGO_ID, 2, 5) is None, "step 7 is not recorded yet"


def test_a_vehicle_past_the_roundabouts_exit_still_has_its_lane_ahead():
    """The exit lanes end 170 m from the centre, but highway-env's vehicles drive on along them."""
    env = make_env("roundabout", seed=0)
    env.reset(seed=0)
    ego = env.unwrapped.vehicle
    exit_lane = env.unwrapped.road.network.get_lane(("nxs", "nxr", 0))
    ego.position = exit_lane.position(exit_lane.length + 60.0, 0.0)  # 230 m north of the centre
    recorder = SceneRecorder(history_steps=10)
    recorder.reset(env)
    points = np.concatenate([lane.centerline for lane in recorder.scene().lanes if lane.id == "nxs:nxr:0"])
    ahead = exit_lane.position(exit_lane.length + 120.0, 0.0)
    assert np.min(np.linalg.norm(points - ego.position, axis=1)) < 1.0
    assert np.min(np.linalg.norm(points - ahead, axis=1)) < 1.0, "the lane goes on where the vehicle will be in 3 s at 20 m/s"
