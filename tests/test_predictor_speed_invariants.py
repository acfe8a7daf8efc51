"""What ``predict``'s speed rests on changes no forecast: the road cache follows the lanes, and batching or padding
a sample changes none of its arrays."""

import dataclasses

import numpy as np
import pytest

import predictor.point_runs as point_runs
from predictor.config import TNTConfig
from predictor.features import SceneFeaturizer
from predictor.tnt import REFERENCE_WEIGHTS, SHIPPED_WEIGHTS, TNT
from tnt_plan.evaluate.bench.latency import dense_highway_scenes
from tnt_plan.highway import SceneRecorder, make_env


def assert_same_forecasts(a: dict, b: dict) -> None:
    assert list(a) == list(b)
    for agent in a:
        for name in ("trajectories", "probabilities", "position_std"):
            np.testing.assert_array_equal(getattr(a[agent], name), getattr(b[agent], name), err_msg=f"{agent} {name}")
        for name in ("candidates", "candidate_probabilities", "targets", "target_probabilities"):
            np.testing.assert_array_equal(getattr(a[agent].target_selection, name), getattr(b[agent].target_selection, name))


def nearest(scene, count: int = 8) -> list[int]:
    current = scene.history[:, -1, :2]
    distance = np.linalg.norm(current - current[scene.index_of(scene.ego_id)], axis=1)
    return [int(scene.agent_ids[r]) for r in np.argsort(distance, kind="stable") if scene.agent_ids[r] != scene.ego_id][:count]


def with_lanes(scene, change):
    return dataclasses.replace(scene, lanes=[change(i, lane) for i, lane in enumerate(scene.lanes)])


CHANGES = {
    "shifted": lambda i, lane: dataclasses.replace(lane, centerline=lane.centerline + [0.0, 0.5 * (i == 1)]),
    "wider": lambda i, lane: dataclasses.replace(lane, width=lane.width + (i == 0)),
    "start": lambda i, lane: dataclasses.replace(lane, start=lane.start + 0.5 * (i == 2)),
    "renamed": lambda i, lane: dataclasses.replace(lane, id=f"x:y:{i}" if i == 0 else lane.id),
}


@pytest.mark.parametrize("weights", ["shipped", "reference"])  # the scene- and the agent-centric encoder
@pytest.mark.parametrize("change", sorted(CHANGES))
def test_a_warm_model_forecasts_changed_lanes_as_a_cold_one(highway_scene, change, weights):
    """The road (lane segments, candidates, the segments' own-frame vectors) is kept for the last lanes; a model
    that has seen the lanes before a change forecasts as one that sees only the changed scene."""
    path = SHIPPED_WEIGHTS if weights == "shipped" else REFERENCE_WEIGHTS
    agents = nearest(highway_scene)
    changed = with_lanes(highway_scene, CHANGES[change])
    warm = TNT(path, explain_targets=True)
    before = warm.predict(highway_scene, agents)
    cold = TNT(path, explain_targets=True).predict(changed, agents)
    assert_same_forecasts(warm.predict(changed, agents), cold)
    if change != "renamed":  # a name changes only the road graph, which a straight highway does not use
        assert max(np.abs(before[a].trajectories - cold[a].trajectories).max() for a in agents) > 0, "a stale road would show"
    assert_same_forecasts(warm.predict(highway_scene, agents), before)  # and back


def test_recorded_steps_forecast_as_cold_models_across_a_lane_change():
    """Consecutive scenes as the recorder hands them out (the same lanes until a chunk enters or leaves): one model
    over the run forecasts every step as a fresh model does."""
    scenes = dense_highway_scenes(count=40)
    keys = [tuple((lane.id, lane.start, len(lane.centerline)) for lane in scene.lanes) for scene in scenes]
    change = next(i for i in range(1, len(keys)) if keys[i] != keys[i - 1])  # a chunk enters or leaves
    scenes = scenes[max(0, change - 2) : change + 2]
    warm = TNT(explain_targets=True)
    for scene in scenes:
        assert_same_forecasts(warm.predict(scene, nearest(scene, 16)), TNT(explain_targets=True).predict(scene, nearest(scene, 16)))


@pytest.mark.parametrize("encoder", ["scene", "agent"])
def test_a_sample_pads_alike_alone_and_in_any_batch(highway_scene, encoder):
    samples = SceneFeaturizer(TNTConfig(encoder=encoder))(highway_scene, nearest(highway_scene))
    batch = samples.pad(np.array([5, 0, 3, 3]))
    for row, index in enumerate([5, 0, 3, 3]):
        alone = samples.pad(np.array([index]))
        c = alone["candidate_mask"].shape[1]
        for name in ("candidates", "candidate_directions", "candidate_mask", "candidate_paths"):
            np.testing.assert_array_equal(batch[name][row, :c], alone[name][0], err_msg=name)
        assert not batch["candidate_mask"][row, c:].any() and (batch["candidates"][row, c:] == 0).all()
        assert (batch["candidate_paths"][row, c:] == 0).all() and (batch["candidate_directions"][row, c:] == 0).all()
        e = alone["context_mask"].shape[1]
        np.testing.assert_array_equal(batch["poses"][row, :e], alone["poses"][0])
        assert (batch["poses"][row, e:] == 0).all() and not batch["context_mask"][row, e:].any()
        np.testing.assert_array_equal(batch["polylines"][batch["context"][row, :e]], alone["polylines"][alone["context"][0]])
        np.testing.assert_array_equal(batch["speeds"][row], alone["speeds"][0])


@pytest.mark.parametrize("scenario", ["roundabout", "intersection"])
def test_the_circle_tests_keep_every_point_on_curved_lanes(scenario, monkeypatch):
    """The range tests skip runs of lane points by the circle round each; on curved lanes and many roads, too, the
    samples equal those of testing every point (infinite slack)."""
    env = make_env(scenario, seed=1)
    recorder = SceneRecorder()
    recorder.reset(env)
    for _ in range(12):
        env.step(np.zeros(2, dtype=np.float32))
        recorder.record(env)
    scene = recorder.scene()
    agents = [int(a) for a in scene.agent_ids]
    skipping = SceneFeaturizer(TNTConfig())(scene, agents)
    monkeypatch.setattr(point_runs, "SLACK", np.inf)
    every = SceneFeaturizer(TNTConfig())(scene, agents)
    assert len(scene.lanes) > 10 and (every.candidate_paths > 1).any(), "curved lanes on several roads"
    for name in vars(skipping):
        np.testing.assert_array_equal(getattr(skipping, name), getattr(every, name), err_msg=name)


def test_the_road_cache_hits_on_the_same_lanes_and_on_equal_ones_made_anew(highway_scene):
    featurizer = SceneFeaturizer(TNTConfig())
    road = featurizer.road(highway_scene)
    assert featurizer.road(highway_scene) is road  # the same lane objects: no bytes compared
    assert all(a is b for a, b in zip(featurizer._road[0], highway_scene.lanes))
    anew = dataclasses.replace(highway_scene, lanes=[dataclasses.replace(lane) for lane in highway_scene.lanes])
    assert featurizer.road(anew) is road  # equal lanes, other objects: the bytes agree
    first = anew.lanes[0]
    moved = dataclasses.replace(anew, lanes=[dataclasses.replace(first, centerline=first.centerline + 0.5), *anew.lanes[1:]])
    assert featurizer.road(moved) is not road
    with pytest.raises(ValueError, match="read-only"):
        first.centerline[0, 0] = 0.0  # so a lane the cache holds cannot change underneath it


def samples_equal(a, b) -> None:
    for name in vars(a):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes(), name


def test_one_road_gives_every_candidate_its_path_at_once_as_sample_by_sample(highway_scene, monkeypatch):
    """A highway's candidates all lie on one road: their paths come at once, the same as per sample through
    candidate_paths; an agent with too few candidates for lanes (the grid) takes the way per sample."""
    import predictor.features as features

    agents = [int(a) for a in highway_scene.agent_ids]
    at_once = SceneFeaturizer(TNTConfig())(highway_scene, agents)
    assert (at_once.candidate_paths == 1).all()
    monkeypatch.setattr(features, "_no_tree", lambda graph: False)
    samples_equal(at_once, SceneFeaturizer(TNTConfig())(highway_scene, agents))


def test_the_reach_of_all_agents_at_once_is_each_ones():
    config = TNTConfig()
    speeds = np.array([0.0, 0.1, 3.3, 12.5, 20.0, 29.9, 33.3, 40.0, 1e3, np.inf, np.nan, *np.random.default_rng(0).uniform(0, 40, 200)])
    reaches = config.reaches(speeds)
    assert np.array([config.reach(float(s)) for s in speeds]).tobytes() == reaches.tobytes()
    assert reaches.max() == config.lane_range


def test_many_candidates_are_thinned_to_every_step_th(highway_scene):
    """Over max_candidates, a sample keeps every step-th of its candidates in the road's order."""
    agents = nearest(highway_scene, 4)
    every = SceneFeaturizer(TNTConfig())(highway_scene, agents)
    few = SceneFeaturizer(TNTConfig(max_candidates=40))(highway_scene, agents)
    for s in range(len(agents)):
        found = every.candidates[every.candidate_offsets[s] : every.candidate_offsets[s + 1]]
        kept = few.candidates[few.candidate_offsets[s] : few.candidate_offsets[s + 1]]
        assert len(found) > 40 and len(kept) <= 40
        np.testing.assert_array_equal(kept, found[:: -(-len(found) // 40)])


def test_the_coverage_of_all_agents_at_once_is_each_ones(highway_scene):
    """Scene.covers_each answers as Scene.covers point by point: far inside, at the edge (asked one by one), NaN."""
    radius = TNTConfig().scene_radius
    centre = highway_scene.lane_region[0]
    rng = np.random.default_rng(0)
    angle = rng.uniform(0, 2 * np.pi, 400)
    distance = np.concatenate([rng.uniform(0, 50, 200), 50 + 1e-6 + rng.uniform(-1e-6, 1e-6, 199), [np.nan]])
    points = centre + distance[:, None] * np.stack([np.cos(angle), np.sin(angle)], axis=1)
    scene = dataclasses.replace(highway_scene, lane_region=(centre, radius + 50.0))
    each = scene.covers_each(points, radius)
    assert each.tolist() == [scene.covers(point, radius) for point in points]
    assert each[:200].all() and not each[-1] and 0 < each[200:].sum() < 199, "inside, NaN, and either side of the edge"
    assert dataclasses.replace(scene, lane_region=None).covers_each(points, radius).all()


def greedy_nms(trajectories, scores, k, threshold):
    """select_trajectories one sample at a time, as the paper says it: the reference of the vectorised one."""
    picks = []
    for traj, score in zip(trajectories.astype(np.float64), scores):
        order = [m for m in np.argsort(-score, kind="stable") if np.isfinite(score[m])]
        kept = []
        for m in order:
            if len(kept) < k and all(((traj[m] - traj[j]) ** 2).sum(axis=1).max() > threshold for j in kept):
                kept.append(m)
        kept += [m for m in order if m not in kept][: k - len(kept)]  # the best-scored suppressed ones
        picks.append(kept)
    return np.array(picks)


def test_the_vectorised_nms_picks_as_greedy_nms_one_sample_at_a_time():
    from predictor.selection import select_trajectories

    rng = np.random.default_rng(1)
    for _ in range(200):
        samples, modes, steps = rng.integers(1, 6), rng.integers(6, 25), rng.integers(1, 5)
        trajectories = (rng.integers(-4, 5, size=(samples, modes, steps, 2)) * 0.5).astype(np.float32)  # exact squares
        scores = rng.permutation(samples * modes).reshape(samples, modes).astype(float)  # no ties
        scores[:, 6:][rng.uniform(size=(samples, modes - 6)) < 0.3] = -np.inf
        for threshold in (0.0, 1.0, 9.0, 1e3):
            np.testing.assert_array_equal(select_trajectories(trajectories, scores, 6, threshold), greedy_nms(trajectories, scores, 6, threshold))


@pytest.mark.parametrize("runtime", ["onnx", "torch"])
def test_a_batch_of_arrays_infers_as_its_tensors(highway_scene, runtime):
    """predict hands ONNX Runtime the padded arrays as they are; tensors of them (training, evaluation) infer alike."""
    import dataclasses as dc

    from predictor.inference import infer, to_tensors

    model = TNT()
    samples = model.featurizer(highway_scene, nearest(highway_scene))
    batch = samples.pad(np.arange(len(samples)))
    session = model._onnx() if runtime == "onnx" else None
    arrays, tensors = infer(model.net, batch, model.config, session), infer(model.net, to_tensors(batch), model.config, session)
    for field in dc.fields(arrays):
        a, b = np.asarray(getattr(arrays, field.name)), np.asarray(getattr(tensors, field.name))
        assert a.dtype == b.dtype and a.tobytes() == b.tobytes(), field.name


def test_rotations_columns_and_norms_are_numpys_own_floats():
    from predictor.geometry import columns, norms, rotations

    rng = np.random.default_rng(2)
    for headings in (rng.uniform(-7, 7, (5, 3)), np.array(0.3), rng.uniform(-3, 3, 4).astype(np.float32), np.zeros(0)):
        c, s = np.cos(headings), np.sin(headings)
        expected = np.stack([np.stack([c, s], axis=-1), np.stack([-s, c], axis=-1)], axis=-2)
        got = rotations(headings)
        assert got.dtype == expected.dtype and got.shape == expected.shape and got.tobytes() == expected.tobytes()
    parts = [rng.normal(size=(4, 3)), rng.normal(size=(4, 3)).astype(np.float32), rng.integers(0, 9, (4, 3))]
    got, expected = columns(*parts), np.stack(parts, axis=-1)
    assert got.dtype == expected.dtype and got.tobytes() == expected.tobytes()
    for scale in (1e-6, 1.0, 1e6):
        vectors = rng.normal(size=(7, 5, 2)) * scale
        assert norms(vectors).tobytes() == np.linalg.norm(vectors, axis=-1).tobytes()


def test_predict_builds_only_what_its_forecasts_need_and_forecasts_alike(highway_scene):
    """Without explained targets the stages the forecasts do not read are left as the network gave them; the
    forecasts are those of a model that keeps every stage."""
    agents = nearest(highway_scene, 16)
    lean, full = TNT(), TNT(explain_targets=True)
    result = lean.infer(highway_scene, agents, stages=False)[0]
    assert result.candidates is None and result.trajectories.dtype == np.float32
    assert full.infer(highway_scene, agents)[0].trajectories.dtype == np.float64
    a, b = lean.predict(highway_scene, agents), full.predict(highway_scene, agents)
    for agent in agents:
        for name in ("trajectories", "probabilities", "position_std"):
            assert getattr(a[agent], name).tobytes() == getattr(b[agent], name).tobytes()
