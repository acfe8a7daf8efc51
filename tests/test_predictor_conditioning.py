"""TNT conditioned on one agent's plan (TNTConfig.conditioned): the plan polyline, its dropout, and who reads it."""

from dataclasses import replace

import numpy as np
import pytest

from predictor.config import TNTConfig
from predictor.data import build_training_set, without_plans
from predictor.features import PLAN_STRIDE, Feature, SceneFeaturizer, plan_in_context, plan_points, plan_vector_count
from predictor.tnt import TNT
from tests.test_predictor_model import straight_scene

CONDITIONED = TNTConfig(conditioned=True)


def ego_plan(scene, speed=20.0, steps=30):
    """The ego (row 0) going on at ``speed`` along x."""
    now = scene.current(scene.ego_id)
    return now[:2] + np.stack([speed * 0.1 * np.arange(1, steps + 1), np.zeros(steps)], axis=1)


def test_the_plan_is_a_polyline_ahead_in_time_in_every_context_but_its_own_agents():
    scene = straight_scene(num_agents=3)
    plan = ego_plan(scene)
    samples = SceneFeaturizer(CONDITIONED)(scene, [0, 1, 2], (0, plan))
    plain = SceneFeaturizer(CONDITIONED)(scene, [0, 1, 2])
    assert np.array_equal(np.diff(samples.context_offsets), np.diff(plain.context_offsets) + [0, 1, 1])
    row = len(samples.polylines) - 1  # the plan comes last
    vectors = samples.polylines[row][samples.vector_mask[row]]
    assert len(vectors) == plan_vector_count(30) == 10
    assert np.allclose(vectors[:, Feature.TIME], np.arange(1, 11) / 10)
    # In the ego's own frame (heading +x, at its position now): 2 m a step, PLAN_STRIDE steps a vector, in 10 m units.
    assert np.allclose(vectors[:, Feature.END][:, 0], 0.2 * PLAN_STRIDE * np.arange(1, 11))
    assert np.allclose(vectors[:, Feature.VELOCITY][:, 0], 2.0)  # 20 m/s in units of 10 m/s
    for sample in range(3):
        context = samples.context[samples.context_offsets[sample] : samples.context_offsets[sample + 1]]
        assert (row in context) == (sample != 0)


def test_the_plan_reaches_only_agents_within_agent_range():
    scene = straight_scene(num_agents=3)
    near = SceneFeaturizer(replace(CONDITIONED, agent_range=15.0))(scene, [1, 2], (0, ego_plan(scene)))
    plain = SceneFeaturizer(replace(CONDITIONED, agent_range=15.0))(scene, [1, 2])
    # agent 1 is 10 m from the ego, agent 2 is 20 m away
    assert np.array_equal(np.diff(near.context_offsets) - np.diff(plain.context_offsets), [1, 0])


def test_a_conditioned_model_answers_the_plan_and_an_unconditioned_one_ignores_it():
    scene = straight_scene(num_agents=3)
    stopping = replace(scene, ego_plan=np.tile(scene.current(0)[:2], (30, 1)))
    going = replace(scene, ego_plan=ego_plan(scene))
    conditioned = TNT(weights=None, config=CONDITIONED, runtime="torch")
    a, b = conditioned.predict(stopping, [1, 2]), conditioned.predict(going, [1, 2])
    assert np.abs(a[1].trajectories - b[1].trajectories).max() > 1e-4
    plain = TNT(weights=None, config=TNTConfig(), runtime="torch")
    a, b = plain.predict(stopping, [1, 2]), plain.predict(replace(scene, ego_plan=None), [1, 2])
    assert np.array_equal(a[1].trajectories, b[1].trajectories)


def test_a_scene_without_plan_is_forecast_as_a_batch_with_its_plan_dropped():
    scene = straight_scene(num_agents=3)
    model = TNT(weights=None, config=CONDITIONED, runtime="torch")
    windows = [(scene, 1, ego_plan(scene)[:, :] + [10.0, 0.0], (0, ego_plan(scene)))] * 2
    data = build_training_set(windows, CONDITIONED, progress=False)
    batch = data.batch(np.arange(2), np.array([True, False]))
    is_plan = plan_in_context(batch["polylines"], batch["context"])
    assert is_plan.sum(axis=1).tolist() == [1, 1]
    assert (batch["context_mask"] & is_plan).sum(axis=1).tolist() == [0, 1]
    # Dropped: the same forecast as the scene that has no plan at all.
    from predictor.inference import infer, to_tensors

    dropped = infer(model.net, to_tensors(without_plans(data.samples.pad(np.arange(1)), True)), CONDITIONED)
    expected = model.infer(replace(scene, ego_plan=None), [1])[0]
    assert np.allclose(dropped.final()[0], expected.final()[0], atol=1e-5)


def test_plan_points_cut_a_long_plan_and_carry_a_short_one_on():
    plan = np.stack([np.arange(1.0, 6.0), np.zeros(5)], axis=1)
    assert np.array_equal(plan_points(plan, 3), plan[:3])
    longer = plan_points(plan, 8)
    assert np.allclose(longer[:, 0], np.arange(1.0, 9.0)) and np.allclose(longer[:, 1], 0.0)
    assert np.allclose(plan_points(plan[:1], 4), np.tile(plan[:1], (4, 1)))


def test_bad_condition_and_config_are_refused():
    scene = straight_scene(num_agents=2)
    with pytest.raises(ValueError, match="condition"):
        SceneFeaturizer(CONDITIONED)(scene, [1], (0, np.zeros((30, 3))))
    with pytest.raises(ValueError, match="not in the scene"):
        SceneFeaturizer(CONDITIONED)(scene, [1], (7, np.zeros((30, 2))))
    with pytest.raises(ValueError, match="scene encoder"):
        TNTConfig(conditioned=True, encoder="agent")
    with pytest.raises(ValueError, match="condition_dropout"):
        TNTConfig(condition_dropout=1.5)


def test_a_window_conditions_on_another_agents_true_future(tmp_path):
    from tnt_plan.highway.datagen import generate
    from tnt_plan.highway.dataset import WindowDataset

    generate("highway", episodes=1, seed=5, out=tmp_path, duration=6.0, progress=False)
    dataset = WindowDataset(tmp_path)
    data = dataset._load(0)[0]
    conditioned = [dataset[i] for i in range(0, len(dataset), 97) if dataset[i].condition is not None]
    assert conditioned
    for window in conditioned:
        other, future = window.condition
        assert other != window.agent_id and other in window.scene.agent_ids
        row = int(np.flatnonzero(data["agent_ids"] == other)[0])
        step = int(round(window.scene.time / window.scene.dt))
        assert np.allclose(future, data["states"][row, step + 1 : step + 31, :2])
    # The same draw whoever reads the window
    first, again = conditioned[0], WindowDataset(tmp_path)[int(np.flatnonzero([w is conditioned[0] for w in conditioned])[0]) * 97]
    assert again.condition[0] == first.condition[0]
