import inspect
import json
import os

import numpy as np
import pytest

from tnt_plan.highway.dataset import FUTURE_STEPS, HISTORY_STEPS, WindowDataset, episode_path, full_future_windows, load_episode
from tnt_plan.highway.datagen import generate, sample_traffic
from tnt_plan.highway.recorder import SceneRecorder


def test_full_future_windows():
    valid = np.zeros((2, 40), dtype=bool)
    valid[0, :] = True
    valid[1, 5:38] = True  # 33 steps: windows at 5 and 6 and 7? 5..7 need 31 consecutive
    windows = full_future_windows(valid, future_steps=30)
    assert {tuple(w) for w in windows if w[0] == 0} == {(0, t) for t in range(0, 10)}
    assert {tuple(w) for w in windows if w[0] == 1} == {(1, 5), (1, 6), (1, 7)}
    assert len(full_future_windows(valid[:, :30])) == 0


@pytest.fixture(scope="module")
def merge_data(tmp_path_factory):
    out = tmp_path_factory.mktemp("merge")
    manifest = generate("merge", episodes=2, seed=7, out=out, workers=1, progress=False, duration=5.0)
    return out, manifest


def test_round_trip(merge_data):
    out, manifest = merge_data
    assert manifest["windows"] > 0 and manifest["episodes"] == 2
    assert json.loads((out / "manifest.json").read_text())["windows"] == manifest["windows"]
    dataset = WindowDataset(out)
    assert len(dataset) == manifest["windows"]
    episode = load_episode(episode_path(out, 0))
    for index in (0, len(dataset) // 2, len(dataset) - 1):
        window = dataset[index]
        file_number, row = dataset.locate(index)
        data = load_episode(dataset.files[file_number])
        agent_row, step = data["windows"][row]
        states = data["states"]
        scene = window.scene
        assert scene.ego_id == window.agent_id and scene.history.shape[1] == HISTORY_STEPS + 1
        np.testing.assert_allclose(scene.current(window.agent_id)[:2], states[agent_row, step, :2], atol=1e-5)
        np.testing.assert_allclose(window.future, states[agent_row, step + 1 : step + 1 + FUTURE_STEPS, :2], atol=1e-5)
        assert window.future.shape == (FUTURE_STEPS, 2) and scene.lanes
        for lane in scene.lanes:
            assert np.all(np.linalg.norm(lane.centerline - scene.current(window.agent_id)[:2], axis=1) <= dataset.lane_range + 1e-6)
        assert scene.covers(scene.current(window.agent_id)[:2], dataset.lane_range)
    # Lanes keep their distance along the map's lane (anchoring TNT's vectors), and it round-trips.
    starts = episode["lane_starts"]
    assert starts.shape == episode["lane_ids"].shape and np.all(np.isfinite(starts)) and np.all(starts % 100.0 == 0.0)
    assert episode["states"].dtype == np.float32 and str(episode["scenario"]) == "merge"
    with pytest.raises(IndexError):
        dataset[len(dataset)]


def test_a_folder_is_described_by_its_counts_and_sample_windows(merge_data):
    from tnt_plan.highway.dataset import describe_folder

    out, manifest = merge_data
    episodes = [load_episode(episode_path(out, e)) for e in range(2)]
    lines = describe_folder(out, show=3).splitlines()
    assert lines[0] == (f"{out}: 2 episodes ({{'merge': 2}}), {sum(len(e['agent_ids']) for e in episodes)} vehicles, "
                        f"{sum(e['states'].shape[1] for e in episodes)} recorded steps, {manifest['windows']} windows")  # fmt: skip
    assert len(lines) == 4 and all(line.startswith("  window ") and " [merge] agent " in line for line in lines[1:])
    assert describe_folder(out, show=3) == "\n".join(lines), "the same sample windows each time"
    assert describe_folder(out, show=0) == lines[0]


def test_same_seed_same_data_and_resume(merge_data, tmp_path):
    out, manifest = merge_data
    again = tmp_path / "again"
    generate("merge", episodes=2, seed=7, out=again, workers=2, progress=False, duration=5.0)
    for name in ("episode_00000.npz", "episode_00001.npz"):
        a, b = load_episode(out / name), load_episode(again / name)
        for key in a:
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    # A rerun leaves complete files alone, and regenerates a corrupt one and a missing one.
    kept = again / "episode_00000.npz"
    stamp = os.stat(kept).st_mtime_ns
    (again / "episode_00001.npz").write_bytes(b"truncated")
    (again / "episode_00002.npz.tmp").write_bytes(b"half")
    resumed = generate("merge", episodes=3, seed=7, out=again, progress=False, duration=5.0)
    assert os.stat(kept).st_mtime_ns == stamp
    assert resumed["generated_episodes"] == 2 and not list(again.glob("*.tmp"))
    np.testing.assert_array_equal(load_episode(again / "episode_00001.npz")["states"], load_episode(out / "episode_00001.npz")["states"])


def test_other_seed_other_data_and_folder_guard(merge_data, tmp_path):
    out, _ = merge_data
    with pytest.raises(ValueError, match="another folder"):
        generate("merge", episodes=1, seed=8, out=out, progress=False, duration=5.0)
    generate("merge", episodes=1, seed=8, out=tmp_path, progress=False, duration=5.0)
    assert not np.array_equal(load_episode(tmp_path / "episode_00000.npz")["states"][0], load_episode(out / "episode_00000.npz")["states"][0])


def test_traffic_varies_between_episodes():
    draws = [sample_traffic("highway", np.random.default_rng([0, e])) for e in range(8)]
    assert len({d["lanes_count"] for d in draws}) > 1 and len({round(d["vehicles_density"], 3) for d in draws}) == 8
    held_out = [sample_traffic("highway", np.random.default_rng([1, e]), {"lanes_count": [4], "vehicles_density": [2.0, 2.5]}) for e in range(8)]
    assert all(d["lanes_count"] == 4 and 2.0 <= d["vehicles_density"] <= 2.5 for d in held_out)
    with pytest.raises(ValueError, match="highway"):
        sample_traffic("merge", np.random.default_rng(0), {"lanes_count": [2]})


def test_fast_traffic_drives_faster_than_the_usual_limit():
    """Some highway episodes let drivers reach up to 40 m/s, so TNT is trained on agents that fast."""
    from tnt_plan.highway.datagen import FAST_SPEED_LIMIT, start_episode

    draws = [sample_traffic("highway", np.random.default_rng([0, e])) for e in range(40)]
    fast = [e for e, d in enumerate(draws) if "speed_limit" in d]
    assert 0 < len(fast) < 40 and all(0.0 < draws[e]["fast_share"] < 1.0 for e in fast)
    env, traffic = start_episode("highway", 0, fast[0], duration=1.0)
    lanes = env.unwrapped.road.network.lanes_list()
    assert all(lane.speed_limit == FAST_SPEED_LIMIT for lane in lanes)
    targets = [v.target_speed for v in env.unwrapped.road.vehicles if hasattr(v, "target_speed")]
    assert max(targets) > 32.0, "some drivers want more than highway-env's 30 m/s"
    env.close()
    assert "speed_limit" not in sample_traffic("merge", np.random.default_rng(0))


def test_recorder_and_windows_cover_what_tnt_reads():
    from predictor.config import TNTConfig
    from tnt_plan.highway.datagen import LANE_RANGE

    assert SceneRecorder().lane_range >= TNTConfig().scene_radius
    assert inspect.signature(WindowDataset).parameters["lane_range"].default >= TNTConfig().scene_radius
    assert LANE_RANGE >= TNTConfig().scene_radius


def test_bad_arguments_and_corrupt_files(tmp_path):
    with pytest.raises(ValueError, match="unknown scenario"):
        generate("parking", 1, 0, tmp_path)
    with pytest.raises(ValueError, match="episodes"):
        generate("merge", 0, 0, tmp_path)
    with pytest.raises(ValueError, match="does not exist"):
        WindowDataset(tmp_path / "missing")
    with pytest.raises(ValueError, match="no episode"):
        WindowDataset(tmp_path)
    (tmp_path / "episode_00000.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="corrupt"):
        load_episode(tmp_path / "episode_00000.npz")
    with pytest.raises(ValueError, match="corrupt"):
        WindowDataset(tmp_path)
    np.savez(tmp_path / "episode_00001.npz", states=np.zeros(3))
    with pytest.raises(ValueError, match="missing"):
        load_episode(tmp_path / "episode_00001.npz")


def test_an_episode_file_of_format_1_asks_to_regenerate(merge_data, tmp_path):
    out, _ = merge_data
    with np.load(episode_path(out, 0)) as data:
        old = {key: data[key] for key in data.files if key != "lane_starts"}
    np.savez(tmp_path / "episode_00000.npz", **old)
    with pytest.raises(ValueError, match="format 1 .* regenerate"):
        load_episode(tmp_path / "episode_00000.npz")


def test_a_format_2_file_says_its_lanes_cover_100_m_and_tnt_refuses_it(merge_data, tmp_path):
    """Format 2 had no lane_coverage: its lanes held 100 m around each vehicle, less than TNT reads,
    so its windows say 100 m and TNT refuses them instead of reading lanes cut short."""
    from predictor.tnt import TNT

    out, _ = merge_data
    with np.load(episode_path(out, 0)) as data:
        old = {key: data[key] for key in data.files if key != "lane_coverage"}
    np.savez(tmp_path / "episode_00000.npz", **old)
    window = WindowDataset(tmp_path)[0]
    assert window.scene.lane_region[1] == 100.0 and WindowDataset(out)[0].scene.lane_region[1] == 150.0
    with pytest.raises(ValueError, match="complete within 100 m"):
        TNT().predict(window.scene, [window.agent_id])


def test_a_resumed_folder_of_another_format_is_refused(merge_data, tmp_path):
    out, _ = merge_data
    manifest = json.loads((out / "manifest.json").read_text())
    (tmp_path / "manifest.json").write_text(json.dumps(manifest | {"format_version": 3}))
    with pytest.raises(ValueError, match="format 3, not 4; regenerate"):
        generate("merge", episodes=2, seed=7, out=tmp_path, workers=1, progress=False, duration=5.0)
    assert not list(tmp_path.glob("episode_*")), "nothing is written next to the older files"


def test_select_keeps_the_stride_and_a_seeded_subset(merge_data):
    folder = merge_data[0]
    dataset = WindowDataset(folder)
    every_fifth = dataset.select(5, None)
    np.testing.assert_array_equal(every_fifth, dataset.indices(5))
    subset = dataset.select(5, 7, seed=1)
    assert len(subset) == 7 and np.all(np.diff(subset) > 0) and set(subset) <= set(every_fifth)
    np.testing.assert_array_equal(subset, dataset.select(5, 7, seed=1))
    assert not np.array_equal(subset, dataset.select(5, 7, seed=2))


def test_a_training_set_is_built_from_windows_cut_as_the_model_reads_them(merge_data):
    folder = merge_data[0]
    from predictor.config import TNTConfig
    from predictor.data import windows_training_set

    config = TNTConfig()
    with pytest.raises(ValueError, match="agent_range 10.0 m.*WindowDataset.for_predictor"):
        windows_training_set(WindowDataset(folder, agent_range=10.0), config, stride=10, progress=False)
    with pytest.raises(ValueError, match="cached per data folder; got 2"):
        windows_training_set(WindowDataset(folder, folder, agent_range=config.agent_range, lane_range=config.scene_radius), config, 10)
    dataset = WindowDataset.for_predictor(folder, config)
    data = windows_training_set(dataset, config, stride=10, max_windows=4, progress=False)
    assert len(data) == 4 and set(data.labels) == {"merge"}


def test_simulating_an_episode_gives_gymnasium_no_shared_infos_to_warn_of():
    """gymnasium's env checker warns once per process when two steps' infos share an object (it broke the progress
    bar of generate): the info holds the action passed in, so every step gets an action of its own."""
    import warnings

    from tnt_plan.highway.datagen import simulate_episode

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        simulate_episode("merge", 0, 0, duration=0.5)
    assert not [w for w in caught if "share an object" in str(w.message)], [str(w.message) for w in caught]
