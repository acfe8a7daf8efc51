import numpy as np
import pytest
import torch

from predictor.config import TNTConfig
from predictor.features import NUM_FEATURES, SceneFeaturizer, rotation, to_agent_frame, to_world_frame
from predictor.models.tnt import TNTNet
from predictor.models.vectornet import GlobalGraph, SubGraph, VectorNet
from tnt_plan import Lane, Scene


def straight_scene(num_agents=3, lanes=True, history_valid=None):
    history = np.zeros((num_agents, 11, 5))
    for a in range(num_agents):
        history[a, :, 0] = 10.0 * a + np.arange(11) * 2.0
        history[a, :, 1] = 4.0 * (a % 2)
        history[a, :, 2] = 20.0
    valid = np.ones((num_agents, 11), dtype=bool) if history_valid is None else history_valid
    lane_list = [Lane(f"a:b:{i}", np.stack([np.arange(-50.0, 250.0), np.full(300, 4.0 * i)], axis=1), 4.0) for i in range(2)] if lanes else []
    return Scene(0.0, 0.1, np.arange(num_agents), 0, history, valid, np.tile([5.0, 2.0], (num_agents, 1)), lane_list)


def test_frame_round_trip():
    rng = np.random.default_rng(0)
    points = rng.normal(size=(20, 2)) * 50
    origin, heading = np.array([3.0, -7.0]), 2.3
    local = to_agent_frame(points, origin, heading)
    np.testing.assert_allclose(to_world_frame(local, origin, heading), points, atol=1e-9)
    # The heading direction maps to +x.
    np.testing.assert_allclose(to_agent_frame(origin + [np.cos(heading), np.sin(heading)], origin, heading), [1.0, 0.0], atol=1e-12)
    assert np.allclose(rotation(heading) @ rotation(heading).T, np.eye(2))


def test_features_shapes_masks_and_frame():
    config = TNTConfig()
    samples = SceneFeaturizer(config)(straight_scene(), [1, 2])
    assert len(samples) == 2 and samples.polylines.shape[1:] == (11, NUM_FEATURES)
    batch = samples.pad(np.arange(2))
    p = batch["polylines"]
    assert p.shape[0] == 2 and batch["vector_mask"].shape == p.shape[:3]
    assert np.all(p[~batch["vector_mask"]] == 0), "padded vectors are zero"
    # Row 0 is the predicted agent, whose last vector ends at its own origin.
    np.testing.assert_allclose(p[:, 0, 10, 2:4], 0.0, atol=1e-6)
    assert np.all(p[:, 0, :, 11][batch["vector_mask"][:, 0]] == 1.0)
    cands = batch["candidates"][batch["candidate_mask"]]
    assert cands[:, 0].min() >= -config.candidate_behind - 1e-6 and np.linalg.norm(cands, axis=1).max() <= config.lane_range + 1e-6
    spacing = np.linalg.norm(np.diff(samples.candidates[:50], axis=0), axis=1)
    np.testing.assert_allclose(spacing, config.target_spacing, atol=1e-5)


def test_short_history_and_grid_fallback():
    valid = np.ones((3, 11), dtype=bool)
    valid[2, :-1] = False  # agent 2 seen only now
    featurizer = SceneFeaturizer(TNTConfig())
    samples = featurizer(straight_scene(history_valid=valid, lanes=False), [2])
    assert samples.vector_mask[0].sum() == 1, "an agent seen once has one (zero-length) vector"
    config = TNTConfig()
    assert len(samples.candidates) == int(config.grid_size / config.grid_cell) ** 2, "no lanes: the grid"
    # The grid is centred on the constant-velocity endpoint (20 m/s for 3 s = 60 m ahead).
    np.testing.assert_allclose(samples.candidates.mean(axis=0), [60.0, 0.0], atol=1e-6)


def test_featurizer_rejects_bad_input():
    featurizer = SceneFeaturizer(TNTConfig())
    with pytest.raises(ValueError, match="not in the scene"):
        featurizer(straight_scene(), [9])
    with pytest.raises(ValueError, match="history steps"):
        SceneFeaturizer(TNTConfig(history_steps=7))(straight_scene(), [1])
    with pytest.raises(ValueError, match="target_mode"):
        TNTConfig(target_mode="map")


def test_global_graph_padded_keys_get_no_weight():
    torch.manual_seed(0)
    graph = GlobalGraph(8, 16)
    x = torch.randn(2, 5, 8)
    mask = torch.tensor([[True, True, True, False, False], [True, False, False, False, False]])
    out, weights = graph(x, mask, return_weights=True)
    assert torch.all(weights[~mask.unsqueeze(1).expand_as(weights)] == 0), "no query attends to a padded key"
    torch.testing.assert_close(weights.sum(-1), torch.ones(2, 5))
    garbage = x.clone()
    garbage[~mask] = 1e3 * torch.randn(int((~mask).sum()), 8)
    torch.testing.assert_close(graph(garbage, mask)[mask], out[mask]), "padded values cannot change valid rows"


def test_subgraph_ignores_padded_vectors():
    torch.manual_seed(0)
    sub = SubGraph(NUM_FEATURES, 16, 3)
    x = torch.randn(4, 11, NUM_FEATURES)
    mask = torch.ones(4, 11, dtype=torch.bool)
    mask[:, 7:] = False
    noisy = x.clone()
    noisy[:, 7:] = 100.0
    torch.testing.assert_close(sub(x, mask), sub(noisy, mask))


def test_vectornet_and_heads_shapes():
    config = TNTConfig(hidden=16)
    net = TNTNet(config)
    batch = SceneFeaturizer(config)(straight_scene(), [1, 2]).pad(np.arange(2))
    tensors = {k: torch.from_numpy(v) for k, v in batch.items()}
    context = net.encode(tensors["polylines"], tensors["vector_mask"])
    assert context.shape == (2, 16)
    logits, offsets = net.targets(context, tensors["candidates"], tensors["candidate_mask"])
    assert logits.shape == tensors["candidate_mask"].shape and offsets.shape == (*logits.shape, 2)
    assert torch.all(torch.isinf(logits[~tensors["candidate_mask"]]))
    targets, valid, probs = net.top_targets(logits, offsets, tensors["candidates"], config.num_targets)
    assert targets.shape == (2, config.num_targets, 2) and valid.all()
    assert torch.all(probs[:, :-1] >= probs[:, 1:])
    trajectories = net.trajectories(context, targets)
    assert trajectories.shape == (2, config.num_targets, config.future_steps, 2)
    assert net.score(context, trajectories).shape == (2, config.num_targets)
    assert isinstance(net.encoder, VectorNet)

