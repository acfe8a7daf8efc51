import numpy as np
import pytest
import torch

from predictor.config import TNTConfig
from predictor.inference import selection_distribution
from predictor.tnt import SHIPPED_WEIGHTS, TNT
from tnt_plan import AgentForecast, Lane, Scene
from tnt_plan.highway import SceneRecorder, make_env


def check_forecasts(scene: Scene, forecasts: dict, k: int, agent_ids):
    assert sorted(forecasts) == sorted(agent_ids)
    for agent, forecast in forecasts.items():
        assert isinstance(forecast, AgentForecast) and forecast.trajectories.shape == (k, 30, 2)
        assert np.all(np.diff(forecast.probabilities) <= 1e-9) and forecast.probabilities.sum() == pytest.approx(1.0)
        start = scene.current(agent)[:2]
        assert np.linalg.norm(forecast.trajectories[:, 0] - start, axis=1).max() < 10.0, "world frame, starting at the agent"


def test_shipped_weights_predict_a_recorded_highway_scene(highway_scene):
    model = TNT()
    forecasts = model.predict(highway_scene)
    others = [a for a in highway_scene.agent_ids if a != highway_scene.ego_id]
    check_forecasts(highway_scene, forecasts, 6, others)
    # Trained weights move agents forward along the road at roughly their speed.
    for agent, forecast in forecasts.items():
        state = highway_scene.current(agent)
        travelled = forecast.trajectories[0, -1, 0] - state[0]
        assert 0.5 * 3 * state[2] < travelled < 1.5 * 3 * state[2] + 5
    assert model.predict(highway_scene, agent_ids=[]) == {}


def test_untrained_model_batches_and_short_histories(highway_scene):
    valid = highway_scene.valid.copy()
    valid[1, :-1] = False  # one agent seen only now
    scene = Scene(highway_scene.time, highway_scene.dt, highway_scene.agent_ids, highway_scene.ego_id, highway_scene.history, valid, highway_scene.size, highway_scene.lanes)
    model = TNT(weights=None)
    agents = [int(a) for a in scene.agent_ids[:4]]
    check_forecasts(scene, model.predict(scene, agents), 6, agents)
    # One batched pass gives what one pass per agent gives.
    alone = model.predict(scene, [agents[2]])[agents[2]]
    np.testing.assert_allclose(model.predict(scene, agents)[agents[2]].trajectories, alone.trajectories, atol=1e-4)


def test_save_load_round_trip_and_bad_files(tmp_path, highway_scene):
    config = TNTConfig(hidden=32, num_modes=3)
    model = TNT(weights=None, config=config)
    path = tmp_path / "w.pt"
    model.save(path)
    loaded = TNT.load(path)
    assert loaded.config == config
    agent = int(highway_scene.agent_ids[1])
    np.testing.assert_allclose(loaded.predict(highway_scene, [agent])[agent].trajectories, model.predict(highway_scene, [agent])[agent].trajectories)
    with pytest.raises(ValueError, match="another config"):
        TNT(weights=path, config=TNTConfig())
    with pytest.raises(ValueError, match="does not exist"):
        TNT.load(tmp_path / "missing.pt")
    (tmp_path / "corrupt.pt").write_bytes(path.read_bytes()[: len(path.read_bytes()) // 2])
    with pytest.raises(ValueError, match="corrupt"):
        TNT.load(tmp_path / "corrupt.pt")
    torch.save({"weights": 1}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not a tnt-plan"):
        TNT.load(tmp_path / "other.pt")


def test_predict_bad_input(highway_scene):
    model = TNT(weights=None)
    with pytest.raises(ValueError, match="not in the scene"):
        model.predict(highway_scene, [999])
    with pytest.raises(ValueError, match="duplicates"):
        model.predict(highway_scene, [1, 1])
    with pytest.raises(ValueError, match="Scene"):
        model.predict({"history": []})


def test_shipped_weights_are_small():
    assert SHIPPED_WEIGHTS.stat().st_size < 2_000_000


def test_forecasts_carry_the_stage_one_targets_in_the_world_frame(highway_scene):
    assert all(f.target_selection is None for f in TNT().predict(highway_scene).values())  # only when asked for: the video
    model = TNT(explain_targets=True)
    forecasts = model.predict(highway_scene)
    lane_points = np.concatenate([lane.centerline for lane in highway_scene.lanes])
    for agent, forecast in forecasts.items():
        selection = forecast.target_selection
        assert selection.candidate_probabilities.sum() == pytest.approx(1.0, abs=1e-5)
        assert len(selection.targets) == model.config.num_targets
        assert np.all(np.diff(selection.target_probabilities) <= 1e-9)  # likeliest first
        # Highway candidates are sampled on lane centrelines (world frame, not the agent's).
        nearest = np.min(np.linalg.norm(selection.candidates[:, None] - lane_points[None], axis=2), axis=1)
        assert nearest.max() < 1.0, agent
        # The K trajectories end near kept targets (stage 2 is conditioned on them).
        ends = forecast.trajectories[:, -1]
        assert np.min(np.linalg.norm(ends[:, None] - selection.targets[None], axis=2), axis=1).max() < 3.0


def test_target_selection_rejects_bad_arrays():
    from tnt_plan.forecast import TargetSelection

    good = dict(candidates=np.zeros((3, 2)), candidate_probabilities=np.ones(3) / 3, targets=np.zeros((2, 2)), target_probabilities=np.ones(2) / 2)
    TargetSelection(**good)
    with pytest.raises(ValueError, match="candidates"):
        TargetSelection(**{**good, "candidate_probabilities": np.ones(2)})
    with pytest.raises(ValueError, match="NaN"):
        TargetSelection(**{**good, "targets": np.full((2, 2), np.nan)})
    with pytest.raises(ValueError, match="target_selection"):
        AgentForecast(1, np.zeros((1, 30, 2)), np.ones(1), target_selection="targets")


def test_a_forecast_does_not_depend_on_where_the_scene_was_cut():
    """The same agent at the same instant, from the planner's ego-centred scene and from the
    agent-centred training window, gets the same forecast."""
    from tnt_plan.highway import hand_ego_to_idm
    from tnt_plan.highway.dataset import window_from_episode

    env = make_env("highway", seed=5, lanes_count=4, vehicles_count=40, vehicles_density=1.4)
    env.reset(seed=5)
    hand_ego_to_idm(env)
    recorder = SceneRecorder()
    recorder.reset(env)
    for _ in range(20):
        env.step(np.zeros(2, dtype=np.float32))
        recorder.record(env)
    scene = recorder.scene()
    ego = scene.current(scene.ego_id)[:2]
    agents = [int(a) for a in scene.agent_ids if a != scene.ego_id and np.linalg.norm(scene.current(a)[:2] - ego) <= 60.0]
    assert max(np.linalg.norm(scene.current(a)[:2] - ego) for a in agents) > 40.0, "an agent far from the ego"
    model = TNT()
    forecasts = model.predict(scene, agents)
    ids, states, valid, size = recorder.tracks()
    episode = dict(states=states, valid=valid, size=size, agent_ids=ids, scenario="highway", lane_coverage=np.array(np.inf))
    lanes = recorder.lane_map.sampled_lanes()  # what an episode file keeps
    for agent in agents:
        row = int(np.flatnonzero(ids == agent)[0])
        window = window_from_episode(episode, lanes, row, recorder.step, model.config.agent_range, model.config.scene_radius)
        alone = model.predict(window.scene, [agent])[agent]
        np.testing.assert_allclose(alone.trajectories, forecasts[agent].trajectories, atol=1e-3)
        np.testing.assert_allclose(alone.probabilities, forecasts[agent].probabilities, atol=1e-4)


@pytest.mark.parametrize("speed", [20.0, 35.0])
def test_a_fast_agent_far_ahead_keeps_its_speed(speed):
    """An agent 60 m ahead of the ego, cruising on a straight 3-lane road: the top mode stays within
    2 m of constant velocity, even at 35 m/s, where its 3 s of travel (105 m) pass the 100 m of
    lanes and candidates the earlier weights read."""
    lanes = [Lane(f"a:b:{i}", np.stack([np.arange(-200.0, 800.0), np.full(1000, 4.0 * i)], axis=1), 4.0, 30.0) for i in range(3)]
    t = (np.arange(11) - 10) * 0.1
    history = np.zeros((3, 11, 5))
    for row, (x, y, v) in enumerate([(0.0, 4.0, 28.0), (60.0, 4.0, speed), (20.0, 0.0, 26.0)]):
        history[row, :, 0], history[row, :, 1], history[row, :, 2] = x + v * t, y, v
    scene = Scene(0.0, 0.1, np.arange(3), 0, history, np.ones((3, 11), dtype=bool), np.tile([5.0, 2.0], (3, 1)), lanes)
    forecast = TNT().predict(scene, [1])[1]
    constant_velocity = np.stack([60.0 + speed * 0.1 * np.arange(1, 31), np.full(30, 4.0)], axis=1)
    error = np.linalg.norm(forecast.trajectories[0] - constant_velocity, axis=1)
    assert error.max() <= 2.0, f"top mode (p = {forecast.probabilities[0]:.2f}) is {error.max():.2f} m from constant velocity"


def test_an_agent_the_scene_does_not_cover_is_refused(highway_scene):
    import dataclasses

    agent = int(highway_scene.agent_ids[1])
    position = highway_scene.current(agent)[:2]
    narrow = dataclasses.replace(highway_scene, lane_region=(position + np.array([30.0, 0.0]), 100.0))
    with pytest.raises(ValueError, match=f"agent {agent}: the scene's lanes are complete within 100 m"):
        TNT().predict(narrow, [agent])
    wide = dataclasses.replace(highway_scene, lane_region=(position + np.array([30.0, 0.0]), TNT().config.scene_radius + 30.0))
    assert agent in TNT().predict(wide, [agent])


def test_predict_on_torch_owns_its_thread_count_and_gives_it_back(highway_scene):
    before = torch.get_num_threads()
    model = TNT(runtime="torch")
    assert model.threads == 1
    seen = []
    original = torch.set_num_threads
    try:
        torch.set_num_threads = lambda n: (seen.append(n), original(n))
        model.predict(highway_scene)
    finally:
        torch.set_num_threads = original
    assert torch.get_num_threads() == before
    if before != 1:
        assert seen == [1, before], "one thread while predicting, then torch's own setting again"
    with pytest.raises(ValueError, match="threads"):
        TNT(threads=0)


def test_latency_benchmark_times_both_thread_settings_under_load():
    from tnt_plan.evaluate.bench.latency import predict_latency

    result = predict_latency(TNT(), (1, 4), repeats=2, busy=1, busy_limit=60.0, reference=TNT(weights=None, config=TNTConfig(encoder="agent")))
    assert result["busy_processes"] == 1 and result["tnt_threads"] == 1 and result["scenes"] == 5, "consecutive scenes, 3 for warm-up"
    assert result["reference_encoder"] == "agent" and result["reference"][4]["median_ms"] > 0
    assert result["runtime"] == "onnx"
    for series in ("tnt", "tnt_torch", "tnt_torch_threads", "constant_velocity"):
        assert set(result[series]) == {1, 4} and all(entry["median_ms"] > 0 for entry in result[series].values())
    assert "tnt_conditioned" not in result  # the shipped model reads no plan


def test_latency_benchmark_times_a_conditioned_model_given_the_egos_plan_too():
    from tnt_plan.evaluate.bench.latency import format_latency, predict_latency

    result = predict_latency(TNT(weights=None, config=TNTConfig(conditioned=True)), (4,), repeats=2, progress=False)
    assert result["tnt_conditioned"][4]["median_ms"] > 0
    assert "given the ego's plan" in format_latency(result)


def test_a_file_from_before_the_cosine_schedule_reads_as_trained_on_the_plateau_rule(tmp_path):
    path = tmp_path / "w.pt"
    TNT(weights=None, config=TNTConfig(hidden=16)).save(path)
    payload = torch.load(path, weights_only=True)
    assert payload["config"]["lr_schedule"] == "cosine"
    del payload["config"]["lr_schedule"]
    torch.save(payload, path)
    assert TNT.load(path).config == TNTConfig(hidden=16, lr_schedule="plateau")
    payload["version"] = 99
    torch.save(payload, path)
    with pytest.raises(ValueError, match="has version 99"):
        TNT.load(path)


def test_a_file_from_before_candidate_headings_reads_without_them(tmp_path, highway_scene):
    """Its stage-1 head has 2 inputs (x, y): read with the 4 of the default it would not fit."""
    path = tmp_path / "w.pt"
    TNT(weights=None, config=TNTConfig(hidden=16, candidate_heading=False)).save(path)
    payload = torch.load(path, weights_only=True)
    del payload["config"]["candidate_heading"]
    torch.save(payload, path)
    model = TNT.load(path)
    assert model.config == TNTConfig(hidden=16, candidate_heading=False)
    agent = int(highway_scene.agent_ids[1])
    assert model.predict(highway_scene, [agent])[agent].trajectories.shape == (6, 30, 2)


def test_target_weight_ranks_by_phi_times_the_target_probability(highway_scene):
    phi, p_target = np.array([[0.7, 0.2, 0.1, 0.0]]), np.array([[0.1, 0.1, 0.8, 0.0]])
    valid = np.array([[True, True, True, False]])
    assert selection_distribution(phi, p_target, valid, 0.0) is phi, "a = 0 is the paper's phi, untouched"
    np.testing.assert_allclose(selection_distribution(phi, p_target, valid, 1.0), [[0.07, 0.02, 0.08, 0.0]] / np.float64(0.17))
    np.testing.assert_allclose(selection_distribution(phi, p_target, valid, 2.0)[0, :3], np.array([0.007, 0.002, 0.064]) / 0.073)
    # Through predict: the K probabilities still sum to one, best first.
    config = TNTConfig(hidden=16, target_weight=1.0)
    weighted = TNT(weights=None, config=config).predict(highway_scene)
    for forecast in weighted.values():
        assert forecast.probabilities.sum() == pytest.approx(1.0) and np.all(np.diff(forecast.probabilities) <= 1e-12)
    with pytest.raises(ValueError, match="target_weight"):
        TNTConfig(target_weight=-1.0)
