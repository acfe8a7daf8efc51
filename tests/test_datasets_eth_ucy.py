"""ETH/UCY windows, Scenes, splits and the constant-velocity baseline on the real files."""

from functools import lru_cache

import numpy as np
import pytest

from tnt_plan.datasets.eth_ucy import (
    DT,
    SCENE_FILES,
    SPLITS,
    Windows,
    load_windows,
    observed_states,
    read_tracks,
    split_files,
    test_windows as split_test_windows,  # keep pytest from collecting it as a test
    train_val_windows,
    windows_from_tracks,
)

# The test-set sizes of the standard 8 + 12 protocol (Social GAN, Trajectron++).
TEST_WINDOWS = {"eth": 364, "hotel": 1197, "univ": 24334, "zara1": 2356, "zara2": 5910}


@lru_cache(maxsize=None)
def cached_test_windows(data_dir, split):
    return split_test_windows(data_dir, split)


def track_position(tracks, ped, frame):
    row = np.flatnonzero((tracks[:, 0] == frame) & (tracks[:, 1] == ped))
    assert len(row) == 1
    return tracks[row[0], 2:4]


def test_read_tracks(shared_data):
    for name in SCENE_FILES:
        tracks = read_tracks(shared_data / "eth_ucy" / f"{name}.txt")
        assert tracks.ndim == 2 and tracks.shape[1] == 4 and len(tracks) > 1000
        assert np.all(np.isfinite(tracks)) and np.all(np.diff(tracks[:, 0]) >= 0)


def test_test_window_counts(shared_data):
    for split, expected in TEST_WINDOWS.items():
        assert len(cached_test_windows(shared_data / "eth_ucy", split)) == expected


def test_windows_are_consecutive_frames_of_the_file(shared_data):
    tracks = read_tracks(shared_data / "eth_ucy" / "biwi_hotel.txt")
    windows = windows_from_tracks(tracks, "biwi_hotel")
    assert windows.obs.shape == (len(windows), 8, 2) and windows.future.shape == (len(windows), 12, 2)
    assert np.all(np.isfinite(windows.obs)) and np.all(np.isfinite(windows.future)) and np.all(np.isfinite(windows.neighbour_obs))
    assert np.all(np.diff(windows.frame) >= 0)
    for w in np.linspace(0, len(windows) - 1, 25).astype(int):
        frames = windows.frame[w] + 10 * np.arange(-7, 13)
        expected = np.array([track_position(tracks, windows.ped_id[w], frame) for frame in frames])
        np.testing.assert_allclose(np.concatenate([windows.obs[w], windows.future[w]]), expected)
        ids, neighbour_obs, neighbour_valid = windows.neighbours(w)
        assert windows.ped_id[w] not in ids and neighbour_valid[:, -1].all() and np.all(neighbour_valid.sum(1) >= 2)
        for ped, positions, valid in zip(ids, neighbour_obs, neighbour_valid):
            for step in np.flatnonzero(valid):
                np.testing.assert_allclose(positions[step], track_position(tracks, ped, frames[step]))


def test_scene_of_a_window(shared_data):
    windows = load_windows(shared_data / "eth_ucy", ["crowds_zara01"])
    w = int(np.argmax(np.diff(windows.neighbour_start)))  # a crowded one
    scene = windows.scene(w)
    ids, neighbour_obs, neighbour_valid = windows.neighbours(w)
    assert scene.dt == DT and scene.history.shape == (1 + len(ids), 8, 5) and scene.lanes == []
    assert scene.ego_id == windows.ped_id[w] and scene.agent_ids[0] == scene.ego_id
    assert scene.time == pytest.approx(windows.frame[w] * 0.04)
    assert scene.valid[0].all() and scene.valid[:, -1].all() and np.all(np.isfinite(scene.history))
    np.testing.assert_allclose(scene.history[0, :, :2], windows.obs[w])
    np.testing.assert_allclose(scene.size, 0.5)
    # Velocities by finite difference over the observed steps: backward, forward at the first step.
    obs = windows.obs[w]
    np.testing.assert_allclose(scene.history[0, 1:, 2:4], np.diff(obs, axis=0) / DT)
    np.testing.assert_allclose(scene.history[0, 0, 2:4], (obs[1] - obs[0]) / DT)
    velocity = scene.history[0, -1, 2:4]
    if np.linalg.norm(velocity) > 0.05:
        assert scene.history[0, -1, 4] == pytest.approx(np.arctan2(velocity[1], velocity[0]))
    with pytest.raises(ValueError, match="out of range"):
        windows.scene(len(windows))


def test_observed_states_on_partly_observed_tracks():
    positions = np.zeros((2, 5, 2))
    positions[0, :, 0] = [9.0, 9.0, 0.0, 0.4, 1.2]  # unobserved for two steps, then walking along x
    positions[1, -1] = [5.0, 5.0]  # seen on the last step only
    valid = np.array([[False, False, True, True, True], [False, False, False, False, True]])
    states = observed_states(positions, valid, dt=0.4)
    np.testing.assert_allclose(states[0, :, 2], [0.0, 0.0, 1.0, 1.0, 2.0])  # forward difference on the first step
    np.testing.assert_allclose(states[0, 2:, 4], 0.0)
    np.testing.assert_allclose(states[1, -1], [5.0, 5.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(states[~valid], 0.0)


def test_no_future_leaks_into_the_scene(shared_data, tmp_path):
    tracks = read_tracks(shared_data / "eth_ucy" / "biwi_eth.txt")
    windows = windows_from_tracks(tracks, "biwi_eth")
    w = len(windows) // 2
    ped, frame = windows.ped_id[w], windows.frame[w]
    # Move every position after the current frame, as a future-peeking velocity would notice.
    perturbed_tracks = tracks.copy()
    later = perturbed_tracks[:, 0] > frame
    perturbed_tracks[later, 2:4] += 3.0
    path = tmp_path / "biwi_eth.txt"
    np.savetxt(path, perturbed_tracks, delimiter="\t", fmt="%.10g")
    perturbed = windows_from_tracks(read_tracks(path), "biwi_eth")
    same = int(np.flatnonzero((perturbed.ped_id == ped) & (perturbed.frame == frame))[0])
    before, after = windows.scene(w), perturbed.scene(same)
    np.testing.assert_array_equal(before.agent_ids, after.agent_ids)
    np.testing.assert_allclose(before.history, after.history)
    np.testing.assert_array_equal(before.valid, after.valid)
    assert not np.allclose(windows.future[w], perturbed.future[same])


def test_split_definitions():
    assert set(SPLITS) == {"eth", "hotel", "univ", "zara1", "zara2"}
    assert split_files("univ")[1] == ["students001", "students003"]
    test_files = [name for split in SPLITS for name in split_files(split)[1]]
    assert len(test_files) == len(set(test_files)) == 6
    for split in SPLITS:
        train, test = split_files(split)
        assert not set(train) & set(test)
        assert sorted(train + test) == sorted(SCENE_FILES)
    assert "uni_examples" in split_files("univ")[0] and "crowds_zara03" in split_files("zara1")[0]
    with pytest.raises(ValueError, match="unknown ETH/UCY split"):
        split_files("students")


def test_validation_is_cut_off_by_time(shared_data):
    data_dir = shared_data / "eth_ucy"
    train, val = train_val_windows(data_dir, "univ", val_fraction=0.2)
    assert set(train.files) == set(val.files) == set(split_files("univ")[0])
    assert not {"students001", "students003"} & set(train.files)
    everything = load_windows(data_dir, split_files("univ")[0])
    assert 0.7 * len(everything) < len(train) < 0.85 * len(everything)
    assert 0.1 * len(everything) < len(val) < len(everything) - len(train)
    for index in range(len(train.files)):
        train_frames = train.frame[train.file_index == index]
        val_frames = val.frame[val.file_index == index]
        assert len(val_frames) > 0
        # Last future frame of any training window is before the first observed frame of any validation one.
        assert train_frames.max() + 120 < val_frames.min() - 70
        neighbours_of_train = train.subset(train.file_index == index)
        assert len(neighbours_of_train.neighbour_id) == neighbours_of_train.neighbour_start[-1]
    with pytest.raises(ValueError, match="val_fraction"):
        train_val_windows(data_dir, "univ", val_fraction=1.0)


def test_subset_and_concatenate_keep_neighbours(shared_data):
    windows = load_windows(shared_data / "eth_ucy", ["uni_examples"])
    picked = windows.subset(np.array([3, 40, 7]))
    for row, w in enumerate([3, 40, 7]):
        for got, expected in zip(picked.neighbours(row), windows.neighbours(w)):
            np.testing.assert_array_equal(got, expected)
    joined = Windows.concatenate([picked, windows])
    assert len(joined) == len(windows) + 3
    for got, expected in zip(joined.neighbours(3 + 10), windows.neighbours(10)):
        np.testing.assert_array_equal(got, expected)


def test_constant_velocity_on_the_test_windows(shared_data):
    from tnt_plan.evaluate.bench.eth_ucy import constant_velocity_metrics

    # The figure: about 0.53 / 1.15 averaged over the five test scenes (full 12-step windows).
    results = [constant_velocity_metrics(cached_test_windows(shared_data / "eth_ucy", split)) for split in SPLITS]
    assert np.mean([r["min_ade"] for r in results]) == pytest.approx(0.53, abs=0.01)
    assert np.mean([r["min_fde"] for r in results]) == pytest.approx(1.15, abs=0.01)


def test_bad_files(tmp_path):
    with pytest.raises(ValueError, match="no such"):
        read_tracks(tmp_path / "missing.txt")
    three_columns = tmp_path / "three.txt"
    three_columns.write_text("0\t1\t2.0\n10\t1\t2.5\n")
    with pytest.raises(ValueError, match="4 columns"):
        read_tracks(three_columns)
    words = tmp_path / "words.txt"
    words.write_text("frame\tped\tx\ty\n")
    with pytest.raises(ValueError, match="tab-separated"):
        read_tracks(words)
    twice = tmp_path / "twice.txt"
    twice.write_text("0\t1\t2.0\t3.0\n0\t1\t2.5\t3.0\n")
    with pytest.raises(ValueError, match="twice"):
        read_tracks(twice)
    with pytest.raises(ValueError, match="no such"):
        load_windows(tmp_path, ["biwi_eth"])
