"""ONNX Runtime against torch: the same forecasts, fresh weights picked up, small scenes, thread settings."""

import numpy as np
import pytest
import torch

from predictor.config import TNTConfig
from predictor.tnt import TNT


def assert_same_forecasts(a: dict, b: dict, atol: float = 1e-3) -> None:
    assert a.keys() == b.keys()
    for agent in a:
        np.testing.assert_allclose(a[agent].trajectories, b[agent].trajectories, atol=atol)
        np.testing.assert_allclose(a[agent].probabilities, b[agent].probabilities, atol=1e-4)
        np.testing.assert_allclose(a[agent].target_selection.targets, b[agent].target_selection.targets, atol=atol)


@pytest.mark.parametrize("weights", ["previous", "reference", "heading", "path"])
def test_onnx_runtime_gives_the_torch_forecasts(highway_scene, weights):
    from predictor.tnt import HEADING_WEIGHTS, PATH_WEIGHTS, PREVIOUS_WEIGHTS, REFERENCE_WEIGHTS, SHIPPED_WEIGHTS

    assert SHIPPED_WEIGHTS == PATH_WEIGHTS, "the path weights are TNT()'s default"
    # scene- and agent-centric encoders, and stage 1 with the candidates' lane directions (and path residuals)
    path = {"previous": PREVIOUS_WEIGHTS, "reference": REFERENCE_WEIGHTS, "heading": HEADING_WEIGHTS, "path": PATH_WEIGHTS}[weights]
    onnx, torch_ = TNT(path, explain_targets=True), TNT(path, runtime="torch", explain_targets=True)
    config = onnx.config
    assert config.candidate_heading == (weights in ("heading", "path"))
    assert config.candidate_path == (weights == "path") and (config.target_weight > 0) == (weights == "path")
    assert onnx.runtime == "onnx", "the default"
    assert_same_forecasts(onnx.predict(highway_scene), torch_.predict(highway_scene))


@pytest.mark.parametrize("candidate_path", [False, True])
def test_candidate_headings_reach_the_onnx_graph(highway_scene, candidate_path):
    """With ``candidate_heading`` the graph has the directions as an input (and with ``candidate_path`` the speeds),
    and gives torch's forecasts."""
    config = TNTConfig(hidden=32, candidate_heading=True, candidate_path=candidate_path)
    onnx, torch_ = TNT(weights=None, config=config, explain_targets=True), TNT(weights=None, config=config, runtime="torch", explain_targets=True)
    assert_same_forecasts(onnx.predict(highway_scene), torch_.predict(highway_scene))
    assert "candidate_directions" in onnx._onnx().inputs and ("speeds" in onnx._onnx().inputs) == candidate_path
    plain = TNT(weights=None, config=TNTConfig(hidden=32))._onnx().inputs
    assert "candidate_directions" not in plain and "speeds" not in plain


def test_target_probability_scoring_reaches_the_onnx_graph(highway_scene):
    config = TNTConfig(hidden=32, score_target_probability=True)
    onnx, torch_ = TNT(weights=None, config=config, explain_targets=True), TNT(weights=None, config=config, runtime="torch", explain_targets=True)
    assert_same_forecasts(onnx.predict(highway_scene), torch_.predict(highway_scene))


def test_the_session_follows_the_weights(highway_scene):
    model = TNT(weights=None, config=TNTConfig(hidden=32), explain_targets=True)
    before = model.predict(highway_scene)
    with torch.no_grad():
        for parameter in model.net.parameters():
            parameter.mul_(1.5)  # as an optimiser step would, in place
    after = model.predict(highway_scene)
    reference = TNT(weights=None, config=TNTConfig(hidden=32), runtime="torch", explain_targets=True)
    reference.net.load_state_dict(model.net.state_dict())
    assert_same_forecasts(after, reference.predict(highway_scene))
    moved = max(np.abs(after[a].trajectories - before[a].trajectories).max() for a in after)
    assert moved > 0.1, "the new weights were used, not the exported graph of the old ones"


def test_fewer_candidates_than_targets(highway_scene):
    # 16 candidates per agent (a 4 m x 4 m grid at 1 m), fewer than M = 50: the graph's top-M gets padding.
    config = TNTConfig(target_mode="grid", grid_size=4.0, grid_cell=1.0, num_targets=50)
    onnx, torch_ = TNT(weights=None, config=config, explain_targets=True), TNT(weights=None, config=config, runtime="torch", explain_targets=True)
    agents = [int(a) for a in highway_scene.agent_ids[1:4]]
    assert_same_forecasts(onnx.predict(highway_scene, agents), torch_.predict(highway_scene, agents))


def test_runtime_settings():
    with pytest.raises(ValueError, match="runtime"):
        TNT(runtime="tensorrt")
    model = TNT(explain_targets=True)
    session = model._onnx()
    assert session.session.get_session_options().intra_op_num_threads == 1
    assert model._onnx() is session, "exported once for unchanged weights"


def test_the_interactive_weights_are_conditioned_and_agree_on_both_runtimes_given_a_plan(highway_scene):
    from dataclasses import replace

    from predictor.tnt import INTERACTIVE_WEIGHTS

    onnx, torch_ = TNT(INTERACTIVE_WEIGHTS, explain_targets=True), TNT(INTERACTIVE_WEIGHTS, runtime="torch", explain_targets=True)
    assert onnx.config.conditioned and onnx.config.candidate_path and onnx.config.context_temperatures is not None
    now = highway_scene.current(highway_scene.ego_id)
    stopping = replace(highway_scene, ego_plan=np.tile(now[:2], (30, 1)))
    assert_same_forecasts(onnx.predict(stopping), torch_.predict(stopping))
    # How much the forecasts answer the plan is the network's (BENCHMARKS.md: these weights all but ignore it).
