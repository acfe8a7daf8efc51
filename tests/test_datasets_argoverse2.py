"""The Argoverse 2 loader on the four real scenarios in ../shared/data/argoverse2."""

import json
import shutil

import numpy as np
import pyarrow.parquet as pq
import pytest

from tnt_plan.datasets.argoverse2 import (
    CURRENT_STEP,
    DEFAULT_LANE_TYPES,
    DYNAMIC_TYPES,
    lane_from_segment,
    load_scenario,
    scenario_files,
    scenario_folders,
)

TEST_SPLIT = "0a0af725-fbc3-41de-b969-3be718f694e2"  # only the 50 observed steps


@pytest.fixture
def folders(shared_data):
    folders = scenario_folders(shared_data / "argoverse2")
    assert len(folders) == 4
    return folders


def rows_of(parquet, track_id, timestep):
    table = pq.read_table(parquet).to_pydict()
    keys = zip(table["track_id"], table["timestep"])
    hits = [i for i, key in enumerate(keys) if key == (track_id, timestep)]
    assert len(hits) == 1
    return {name: values[hits[0]] for name, values in table.items()}


def test_scene_shapes_time_and_agents(folders):
    for folder in folders:
        scenario = load_scenario(folder)
        scene = scenario.scene
        assert scene.dt == pytest.approx(0.1) and scene.time == pytest.approx(4.9)
        assert scene.history.shape == (scene.num_agents, 11, 5) and scene.valid.shape == (scene.num_agents, 11)
        assert np.all(np.isfinite(scene.history)) and scene.valid[:, -1].all()
        assert np.all(scene.history[~scene.valid] == 0)
        assert scene.ego_id == scenario.track_ids["AV"]
        assert set(scenario.object_types.values()) <= set(DYNAMIC_TYPES)
        assert scene.size.shape == (scene.num_agents, 2) and np.all(scene.size > 0)
        assert scenario.scenario_id == folder.name


def test_focal_agent_is_marked_and_matches_the_file(folders):
    for folder in folders:
        scenario = load_scenario(folder)
        parquet, _ = scenario_files(folder)
        focal_track = pq.read_table(parquet, columns=["focal_track_id"]).column(0)[0].as_py()
        assert scenario.focal_id == int(focal_track) == scenario.track_ids[focal_track]
        assert scenario.scene.agent_ids[0] == scenario.focal_id
        assert scenario.object_categories[scenario.focal_id] == 3  # FOCAL_TRACK
        row = rows_of(parquet, focal_track, CURRENT_STEP)
        expected = [row["position_x"], row["position_y"], row["velocity_x"], row["velocity_y"], row["heading"]]
        np.testing.assert_allclose(scenario.scene.current(scenario.focal_id), expected)


def test_futures_where_labelled(folders):
    with_future = 0
    for folder in folders:
        scenario = load_scenario(folder)
        if folder.name == TEST_SPLIT:
            assert scenario.futures == {} and not scenario.has_future
            continue
        with_future += 1
        assert scenario.focal_id in scenario.futures
        for agent_id, future in scenario.futures.items():
            assert agent_id in scenario.scene.agent_ids
            assert future.shape == (60, 2) and np.all(np.isfinite(future))
        parquet, _ = scenario_files(folder)
        focal_track = next(track for track, agent in scenario.track_ids.items() if agent == scenario.focal_id)
        row = rows_of(parquet, focal_track, CURRENT_STEP + 1)
        np.testing.assert_allclose(scenario.futures[scenario.focal_id][0], [row["position_x"], row["position_y"]])
    assert with_future == 3


def test_lanes_about_one_metre_apart_near_the_focal_agent(folders):
    for folder in folders:
        scenario = load_scenario(folder, lane_range=60.0)
        _, map_json = scenario_files(folder)
        segments = json.loads(map_json.read_text())["lane_segments"]
        focal = scenario.scene.current(scenario.focal_id)[:2]
        assert scenario.scene.lanes
        for lane in scenario.scene.lanes:
            assert segments[lane.id]["lane_type"] in DEFAULT_LANE_TYPES
            gaps = np.linalg.norm(np.diff(lane.centerline, axis=0), axis=1)
            # 1 m of arc length apart: chords are at most 1 m, a little less across bends.
            assert np.all(gaps <= 1.0 + 1e-6) and np.all(gaps[:-1] > 0.95)
            assert len(gaps) < 5 or np.median(gaps) == pytest.approx(1.0, abs=0.01)  # a short lane's last gap is its own
            # Within lane_range of some agent: the scene is cut to cover every agent it holds.
            centre, radius = scenario.scene.lane_region
            np.testing.assert_allclose(centre, focal)
            farthest = np.linalg.norm(scenario.scene.history[:, -1, :2] - focal, axis=1).max()
            assert radius == pytest.approx(farthest + 60.0)
            assert np.all(np.linalg.norm(lane.centerline - focal, axis=1) <= radius)
            assert all(scenario.scene.covers(scenario.scene.current(a)[:2], 60.0) for a in scenario.scene.agent_ids)
            assert 2.0 < lane.width < 8.0


def test_centerline_rebuilt_from_boundaries(folders):
    _, map_json = scenario_files(folders[0])
    for segment in json.loads(map_json.read_text())["lane_segments"].values():
        given = lane_from_segment(segment).centerline
        rebuilt = lane_from_segment({key: value for key, value in segment.items() if key != "centerline"}).centerline
        nearest = np.linalg.norm(rebuilt[:, None] - given[None], axis=2).min(axis=1)
        assert nearest.max() < 0.5


def test_coarser_dt_takes_every_other_step(folders):
    folder = next(folder for folder in folders if folder.name != TEST_SPLIT)
    fine, coarse = load_scenario(folder), load_scenario(folder, history_steps=5, dt=0.2)
    assert coarse.scene.dt == pytest.approx(0.2) and coarse.scene.history.shape[1] == 6
    np.testing.assert_allclose(coarse.scene.history[0], fine.scene.history[0, ::2])
    np.testing.assert_allclose(coarse.futures[coarse.focal_id], fine.futures[fine.focal_id][1::2])


def test_agent_types_filter(folders):
    def object_types(folder):
        return pq.read_table(scenario_files(folder)[0], columns=["object_type"]).column(0).to_pylist()

    folder = next(folder for folder in folders if "static" in object_types(folder))
    default = load_scenario(folder)
    everything = load_scenario(folder, agent_types=DYNAMIC_TYPES + ("static", "background", "riderless_bicycle"))
    assert everything.scene.num_agents > default.scene.num_agents
    assert "static" in everything.object_types.values()


def test_bad_input(folders, tmp_path):
    with pytest.raises(ValueError, match="no such"):
        load_scenario(tmp_path / "missing")
    with pytest.raises(ValueError, match="multiple"):
        load_scenario(folders[0], dt=0.15)
    parquet, map_json = scenario_files(folders[0])
    broken = tmp_path / "broken"
    broken.mkdir()
    table = pq.read_table(parquet)
    pq.write_table(table.drop(["velocity_x"]), broken / parquet.name)
    shutil.copy(map_json, broken / map_json.name)
    with pytest.raises(ValueError, match="velocity_x"):
        load_scenario(broken)
    (broken / map_json.name).write_text("{}")
    pq.write_table(table, broken / parquet.name)
    with pytest.raises(ValueError, match="lane_segments"):
        load_scenario(broken)
    (broken / map_json.name).unlink()
    with pytest.raises(ValueError, match="map"):
        load_scenario(broken)
