import numpy as np
import pytest
import torch

from predictor.config import TNTConfig
import predictor.point_runs as point_runs
from predictor.features import NUM_FEATURES, SceneFeaturizer
from predictor.geometry import rotation, to_agent_frame, to_world_frame
from predictor.models.tnt_net import TNTNet, path_residual
from predictor.models.scene_encoder import SceneEncoder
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


@pytest.mark.parametrize("encoder", ["agent", "scene"])
def test_features_shapes_masks_and_frame(encoder):
    config = TNTConfig(encoder=encoder)
    scene = straight_scene()
    samples = SceneFeaturizer(config)(scene, [1, 2])
    assert len(samples) == 2 and samples.polylines.shape[1:] == (11, NUM_FEATURES)
    batch = samples.pad(np.arange(2))
    p, context, mask = batch["polylines"], batch["context"], batch["context_mask"]
    assert batch["vector_mask"].shape == p.shape[:2] and context.shape == mask.shape == batch["poses"].shape[:2]
    assert np.all(p[~batch["vector_mask"]] == 0), "padded vectors are zero"
    assert np.all(batch["poses"][~mask] == 0), "padded poses are zero"
    # The first context polyline is the predicted agent, whose last vector ends at its own origin.
    own = p[context[:, 0]]
    np.testing.assert_allclose(own[:, 10, 2:4], 0.0, atol=1e-6)
    np.testing.assert_allclose(batch["poses"][:, 0], [[0, 0, 1, 0]] * 2 if encoder == "scene" else 0.0, atol=1e-6)
    if encoder == "agent":
        assert np.all(own[:, :, 11][batch["vector_mask"][context[:, 0]]] == 1.0)
        assert len(p) == mask.sum(), "every sample has its own copy of its context"
    else:
        lanes = len(SceneFeaturizer(config).lane_segments(scene)[0])
        assert len(p) <= scene.num_agents + lanes < mask.sum(), "the samples share their polylines"
    cands = batch["candidates"][batch["candidate_mask"]]
    assert cands[:, 0].min() >= -config.candidate_behind - 1e-6 and np.linalg.norm(cands, axis=1).max() <= config.reach(20.0) + 1e-6
    spacing = np.linalg.norm(np.diff(samples.candidates[:50], axis=0), axis=1)
    np.testing.assert_allclose(spacing, config.target_spacing, atol=1e-5)


def test_candidates_reach_what_the_agent_can_drive():
    config = TNTConfig()
    assert config.reach(0.0) == pytest.approx(0.5 * 5.0 * 9.0 + 10.0) and config.reach(40.0) == config.lane_range
    assert config.lane_range >= 40.0 * config.horizon, "highway-env's top speed for 3 s"
    slow = straight_scene(3)
    slow.history[:, :, 2] = 2.0
    slow.history[:, :, 0] = 10.0 * np.arange(3)[:, None] + np.arange(11) * 0.2
    samples = SceneFeaturizer(config)(slow, [1])
    assert np.linalg.norm(samples.candidates, axis=1).max() <= config.reach(2.0) + 1e-6 < 40.0


@pytest.mark.parametrize("encoder", ["agent", "scene"])
def test_forecast_is_the_same_in_any_world_frame_and_batch(encoder):
    """Both encoders see the scene only from each agent's frame: moving and turning the world, or
    predicting an agent with others beside it, changes nothing."""
    from predictor.tnt import TNT

    model = TNT(weights=None, config=TNTConfig(encoder=encoder))
    scene = straight_scene(4)
    scene.history[:, :, 0] += 0.37  # no lane point exactly at a range's edge, where rounding would decide
    angle, shift = 0.7, np.array([30.0, -12.0])
    rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    history = scene.history.copy()
    history[:, :, :2] = history[:, :, :2] @ rot.T + shift
    history[:, :, 2:4] = history[:, :, 2:4] @ rot.T
    history[:, :, 4] += angle
    lanes = [Lane(lane.id, lane.centerline @ rot.T + shift, lane.width) for lane in scene.lanes]
    moved = Scene(0.0, 0.1, scene.agent_ids, 0, history, scene.valid, scene.size, lanes)
    together = model.predict(scene, [1, 2, 3])
    alone = model.predict(moved, [2])[2]
    np.testing.assert_allclose(alone.trajectories, together[2].trajectories @ rot.T + shift, atol=2e-3)
    np.testing.assert_allclose(alone.probabilities, together[2].probabilities, atol=1e-4)


def test_short_history_and_grid_fallback():
    valid = np.ones((3, 11), dtype=bool)
    valid[2, :-1] = False  # agent 2 seen only now
    featurizer = SceneFeaturizer(TNTConfig())
    samples = featurizer(straight_scene(history_valid=valid, lanes=False), [2])
    assert samples.vector_mask[samples.context[0]].sum() == 1, "an agent seen once has one (zero-length) vector"
    config = TNTConfig()
    assert len(samples.candidates) == int(config.grid_size / config.grid_cell) ** 2, "no lanes: the grid"
    # The grid is centred on the constant-velocity endpoint (20 m/s for 3 s = 60 m ahead).
    np.testing.assert_allclose(samples.candidates.mean(axis=0), [60.0, 0.0], atol=1e-6)
    assert np.all(samples.candidate_directions == 0.0), "a grid cell has no lane direction"


def test_candidate_directions_follow_a_curved_lane_in_the_agent_frame():
    """On a ring each candidate carries its lane's tangent there, turned into the agent's frame."""
    radius, angle = 20.0, np.linspace(0.0, 2.0 * np.pi, 400)
    ring = Lane("ring:ring:0", radius * np.stack([np.cos(angle), np.sin(angle)], axis=1), 4.0)
    history = np.zeros((1, 11, 5))
    history[0, :, :2] = [radius, 0.0]  # at angle 0, heading along the ring (+y), standing
    history[0, :, 4] = np.pi / 2
    scene = Scene(0.0, 0.1, np.array([0]), 0, history, np.ones((1, 11), dtype=bool), np.array([[5.0, 2.0]]), [ring])
    samples = SceneFeaturizer(TNTConfig())(scene, [0])
    local = samples.candidates.astype(float)
    world = np.stack([radius - local[:, 1], local[:, 0]], axis=1)  # agent frame -> world: x_w = r - y_l, y_w = x_l
    tangent_world = np.stack([-world[:, 1], world[:, 0]], axis=1) / radius  # counter-clockwise, as the lane runs
    tangent_local = np.stack([tangent_world[:, 1], -tangent_world[:, 0]], axis=1)  # world -> agent frame (heading +y)
    assert len(local) > 20
    np.testing.assert_allclose(np.linalg.norm(samples.candidate_directions, axis=1), 1.0, atol=1e-5)
    np.testing.assert_allclose(samples.candidate_directions, tangent_local, atol=0.02)  # the 400-point polygon's chords


def one_agent_context(config: TNTConfig):
    """A fresh network for ``config``, the padded tensors of agent 1 on the straight road, and its context."""
    net = TNTNet(config).eval()
    tensors = {k: torch.from_numpy(v) for k, v in SceneFeaturizer(config)(straight_scene(), [1]).pad(np.arange(1)).items()}
    return net, tensors, net.encode(tensors)


@pytest.mark.parametrize("candidate_heading", [True, False])
def test_stage_one_reads_the_candidate_directions_only_when_configured(candidate_heading):
    config = TNTConfig(hidden=16, candidate_heading=candidate_heading)
    net, tensors, context = one_agent_context(config)
    logits, _ = net.targets(context, tensors["candidates"], tensors["candidate_mask"], tensors["candidate_directions"])
    turned, _ = net.targets(context, tensors["candidates"], tensors["candidate_mask"], -tensors["candidate_directions"])
    assert torch.equal(logits, turned) != candidate_heading


def test_path_residual_is_the_distance_round_a_ring_beyond_speed_times_horizon():
    """An agent at the origin heading +x on a ring of radius R turning left: the candidate phi round lies at
    R (sin phi, 1 - cos phi), its lane direction (cos phi, sin phi), and R phi along the path."""
    radius, speed, horizon = 20.0, 8.0, 3.0
    phi = torch.linspace(0.0, 3.0, 31, dtype=torch.float64)
    candidates = radius * torch.stack([torch.sin(phi), 1 - torch.cos(phi)], dim=-1)[None]
    directions = torch.stack([torch.cos(phi), torch.sin(phi)], dim=-1)[None]
    residual = path_residual(candidates, directions, torch.tensor([speed], dtype=torch.float64), horizon)[0, :, 0]
    torch.testing.assert_close(residual, radius * phi - speed * horizon, atol=1e-4, rtol=0)
    # Turning right is the same distance; a straight road gives the distance ahead; a grid cell (no direction) gives 0.
    mirrored = path_residual(candidates * torch.tensor([1.0, -1.0], dtype=torch.float64), directions * torch.tensor([1.0, -1.0],
                             dtype=torch.float64), torch.tensor([speed], dtype=torch.float64), horizon)[0, :, 0]  # fmt: skip
    torch.testing.assert_close(mirrored, residual)
    ahead = path_residual(torch.tensor([[[30.0, 0.0]]]), torch.tensor([[[1.0, 0.0]]]), torch.tensor([speed]), horizon)
    grid = path_residual(torch.tensor([[[30.0, 0.0]]]), torch.zeros(1, 1, 2), torch.tensor([speed]), horizon)
    assert ahead.item() == pytest.approx(30.0 - speed * horizon) and grid.item() == 0.0


@pytest.mark.parametrize("candidate_path", [True, False])
def test_stage_one_reads_the_speed_only_with_candidate_path(candidate_path):
    config = TNTConfig(hidden=16, candidate_heading=True, candidate_path=candidate_path)
    net, tensors, context = one_agent_context(config)
    args = tensors["candidates"], tensors["candidate_mask"], tensors["candidate_directions"]
    logits, _ = net.targets(context, *args, tensors["speeds"])
    faster, _ = net.targets(context, *args, tensors["speeds"] + 5.0)
    assert torch.equal(logits, faster) != candidate_path
    if candidate_path:
        with pytest.raises(ValueError, match="speeds must be"):
            net.targets(context, *args)
    with pytest.raises(ValueError, match="candidate_path needs candidate_heading"):
        TNTConfig(candidate_path=True)


@pytest.mark.parametrize("score_target_probability", [True, False])
def test_stage_three_reads_the_target_probability_only_when_asked(score_target_probability):
    config = TNTConfig(hidden=16, score_target_probability=score_target_probability)
    net, _, context = one_agent_context(config)
    trajectories = torch.randn(1, 4, config.future_steps, 2)
    likely, unlikely = torch.full((1, 4), 0.5), torch.tensor([[0.5, 1e-3, 0.5, 0.5]])
    scores, changed = net.score(context, trajectories, None, likely), net.score(context, trajectories, None, unlikely)
    assert torch.equal(scores[:, [0, 2, 3]], changed[:, [0, 2, 3]]), "each trajectory's score reads its own target only"
    assert torch.equal(scores, changed) != score_target_probability
    if score_target_probability:
        with pytest.raises(ValueError, match="target_probabilities must be"):
            net.score(context, trajectories)
        with pytest.raises(ValueError, match="target_probabilities must be"):
            net.score(context, trajectories, None, likely[:, :3])


@pytest.mark.parametrize("encoder", ["agent", "scene"])
def test_featurizer_gives_the_same_samples_without_the_circle_tests(highway_scene, monkeypatch, encoder):
    """The range tests skip runs of points by the circle round each; with infinite slack no run is skipped, every
    point is tested, and the samples agree exactly."""
    config = TNTConfig(encoder=encoder)
    agents = [int(a) for a in highway_scene.agent_ids if a != highway_scene.ego_id]
    skipping = SceneFeaturizer(config)(highway_scene, agents)
    monkeypatch.setattr(point_runs, "SLACK", np.inf)
    every = SceneFeaturizer(config)(highway_scene, agents)
    assert len(agents) > 4 and len(skipping.candidates) > 100
    for name in vars(skipping):
        np.testing.assert_array_equal(getattr(skipping, name), getattr(every, name), err_msg=name)
    monkeypatch.setattr(point_runs, "SLACK", -3.0)  # circles too tight: runs with points in range are skipped, and it shows
    assert len(SceneFeaturizer(config)(highway_scene, agents).candidates) < len(every.candidates)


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
    assert out.shape == (2, 16) and torch.all(weights[~mask] == 0), "the agent attends to no padded key"
    torch.testing.assert_close(weights.sum(-1), torch.ones(2))
    garbage = x.clone()
    garbage[~mask] = 1e3 * torch.randn(int((~mask).sum()), 8)
    torch.testing.assert_close(graph(garbage, mask), out), "padded values cannot change the output"
    # The same as row 0 of full self-attention (VectorNet's global graph), which is all TNT reads.
    full = torch.softmax((graph.query(x) @ graph.key(x).transpose(1, 2) * graph.scale).masked_fill(~mask.unsqueeze(1), float("-inf")), -1)
    torch.testing.assert_close((full @ graph.value(x))[:, 0], out)


def test_subgraph_ignores_padded_vectors():
    torch.manual_seed(0)
    sub = SubGraph(NUM_FEATURES, 16, 3)
    x = torch.randn(4, 11, NUM_FEATURES)
    mask = torch.ones(4, 11, dtype=torch.bool)
    mask[:, 7:] = False
    noisy = x.clone()
    noisy[:, 7:] = 100.0
    torch.testing.assert_close(sub(x, mask), sub(noisy, mask))


@pytest.mark.parametrize("encoder", ["agent", "scene"])
def test_encoder_and_heads_shapes(encoder):
    config = TNTConfig(hidden=16, encoder=encoder)
    net = TNTNet(config)
    batch = SceneFeaturizer(config)(straight_scene(), [1, 2]).pad(np.arange(2))
    tensors = {k: torch.from_numpy(v) for k, v in batch.items()}
    context = net.encode(tensors)
    assert context.shape == (2, 16)
    logits, offsets = net.targets(context, tensors["candidates"], tensors["candidate_mask"], tensors["candidate_directions"])
    assert logits.shape == tensors["candidate_mask"].shape and offsets.shape == (*logits.shape, 2)
    assert torch.all(torch.isinf(logits[~tensors["candidate_mask"]]))
    targets, valid, probs, index = net.top_targets(logits, offsets, tensors["candidates"], config.num_targets)
    assert targets.shape == (2, config.num_targets, 2) and valid.all()
    gather = index[..., None].expand(-1, -1, 2)
    np.testing.assert_allclose((targets - offsets.gather(1, gather)).detach().numpy(), tensors["candidates"].gather(1, gather).numpy(), atol=1e-5)  # float32: (c + o) - o rounds
    assert torch.all(probs[:, :-1] >= probs[:, 1:])
    trajectories = net.trajectories(context, targets)
    assert trajectories.shape == (2, config.num_targets, config.future_steps, 2)
    assert net.score(context, trajectories).shape == (2, config.num_targets)
    assert isinstance(net.encoder, VectorNet if encoder == "agent" else SceneEncoder)

