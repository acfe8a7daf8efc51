import json

import numpy as np
import pytest
import torch

from predictor.config import TNTConfig
from predictor.data import TrainingSet, build_training_set, cached_training_set, perturb_history
from predictor.inference import to_tensors
from predictor.losses import max_squared_distance, nearest_candidate, score_target, tnt_losses
from predictor.metrics import prediction_metrics
from predictor.selection import select_trajectories
from predictor.train import evaluate, train
from predictor.tnt import TNT
from tnt_plan.highway.datagen import generate
from tnt_plan.highway.dataset import WindowDataset


def test_psi_and_its_temperature():
    truth = torch.zeros(1, 3, 2)
    trajectories = torch.zeros(1, 2, 3, 2)
    trajectories[0, 1, 2] = torch.tensor([1.0, 0.0])  # D = 1 m^2 at the last step only
    mask = torch.ones(1, 2, dtype=torch.bool)
    assert float(max_squared_distance(trajectories, truth.unsqueeze(1))[0, 1]) == pytest.approx(1.0)
    sharp = score_target(trajectories, truth, mask, 0.01)
    assert float(sharp[0, 0]) == pytest.approx(1.0) and float(sharp[0, 1]) < 1e-40
    soft = score_target(trajectories, truth, mask, 1.0)
    torch.testing.assert_close(soft[0], torch.softmax(torch.tensor([0.0, -1.0]), 0))
    masked = score_target(trajectories, truth, torch.tensor([[False, True]]), 0.01)
    assert float(masked[0, 0]) == 0.0 and float(masked[0, 1]) == pytest.approx(1.0)


def test_cross_entropy_target_is_the_nearest_valid_candidate():
    candidates = torch.tensor([[[0.0, 0.0], [10.0, 0.0], [9.0, 0.2], [10.0, 0.1]]])
    mask = torch.tensor([[True, True, True, False]])
    assert int(nearest_candidate(candidates, mask, torch.tensor([[10.0, 0.1]]))[0]) == 1


def test_metrics_on_hand_made_trajectories():
    truth = np.zeros((2, 4, 2))
    truth[:, :, 0] = np.arange(1, 5)
    predictions = np.repeat(truth[:, None], 2, axis=1).copy()
    predictions[0, 0, :, 1] = 3.0  # mode 0 off by 3 m everywhere
    predictions[1, :, -1, 1] = 2.5  # sample 1: both modes end 2.5 m off
    m1 = prediction_metrics(predictions, truth, k=1)
    assert m1["min_ade"] == pytest.approx((3.0 + 2.5 / 4) / 2) and m1["min_fde"] == pytest.approx(2.75) and m1["miss_rate"] == 1.0
    m2 = prediction_metrics(predictions, truth, k=2)
    assert m2["min_fde"] == pytest.approx(1.25) and m2["miss_rate"] == 0.5
    with pytest.raises(ValueError, match="do not match"):
        prediction_metrics(predictions[:, :, :3], truth)


def test_selection_threshold_fill_and_padding():
    base = np.zeros((1, 30, 2))
    trajectories = np.concatenate([base, base + [0.0, 1.0], base + [0.0, 3.0], base + [0.0, 3.5]])  # D: 1, 9, 12.25 m^2 from the first
    scores = np.array([0.4, 0.3, 0.2, 0.1])

    def select(scores, k, threshold):
        return select_trajectories(trajectories[None], scores[None], k, threshold)[0].tolist()

    assert select(scores, 2, 4.0) == [0, 2], "1 m from the best is a near-duplicate; 3 m is kept"
    assert select(scores, 2, 0.5) == [0, 1], "below the threshold nothing is a duplicate"
    # 3.5 m is within 2 m of 3 m: only two survive, the rest is filled with the best-scored suppressed ones.
    assert select(scores, 4, 4.0) == [0, 2, 1, 3]
    assert select(np.array([-np.inf, 0.1, -np.inf, 0.3]), 2, 0.0) == [3, 1], "padded (-inf) is never selected"
    with pytest.raises(ValueError, match="at least k=3"):
        select(np.array([-np.inf, 0.1, -np.inf, 0.3]), 3, 0.0)
    # Batched: each sample is selected on its own.
    both = select_trajectories(np.stack([trajectories, trajectories[::-1]]), np.stack([scores, scores]), 2, 4.0)
    assert both.tolist() == [[0, 2], [0, 2]]


@pytest.fixture(scope="module")
def tiny_set(tmp_path_factory):
    out = tmp_path_factory.mktemp("tiny")
    generate("merge", episodes=1, seed=3, out=out, progress=False, duration=6.0)
    dataset = WindowDataset(out)
    indices = dataset.indices(stride=3)[:24]
    windows = [(w.scene, w.agent_id, w.future) for w in (dataset[int(i)] for i in indices)]
    return windows


def test_teacher_forcing_uses_the_true_endpoint(tiny_set):
    config = TNTConfig(hidden=16)
    data = build_training_set(tiny_set[:4], config, progress=False)
    torch.manual_seed(0)
    model = TNT(weights=None, config=config)
    batch = to_tensors(data.batch(np.arange(4)))
    s2 = tnt_losses(model.net, batch, config)["s2"]
    # Moving every candidate changes stage 1 but not the teacher-forced stage 2.
    shifted = dict(batch, candidates=batch["candidates"] + 5.0)
    torch.testing.assert_close(tnt_losses(model.net, shifted, config)["s2"], s2)
    context = model.net.encode(batch)
    forced = model.net.trajectories(context, batch["future"][:, -1:])[:, 0]
    expected = torch.nn.functional.huber_loss(forced, batch["future"], reduction="none").sum(dim=(1, 2)).mean()
    torch.testing.assert_close(s2, expected)


@pytest.mark.parametrize("score_target_probability", [False, True])
def test_stage_three_sends_no_gradient_into_stage_one(tiny_set, score_target_probability):
    """Stage 3 learns to judge stage 1 and 2's output, also where it reads p_target, not to reshape it."""
    config = TNTConfig(hidden=16, score_target_probability=score_target_probability)
    data = build_training_set(tiny_set[:4], config, progress=False)
    torch.manual_seed(0)
    net = TNT(weights=None, config=config).net
    tnt_losses(net, to_tensors(data.batch(np.arange(4))), config)["s3"].backward()
    assert all(p.grad is None or not p.grad.any() for p in net.target.parameters())
    assert all(p.grad is None or not p.grad.any() for p in net.motion.parameters())
    assert any(p.grad is not None and p.grad.any() for p in net.trajectory_score.parameters())


def test_overfitting_a_tiny_set_lowers_loss_and_min_fde(tiny_set, tmp_path):
    config = TNTConfig(batch_size=8, learning_rate=3e-3, lr_schedule="plateau", lr_patience=1000, early_stop=1000)  # a constant rate
    data = build_training_set(tiny_set[:16], config, progress=False)
    torch.manual_seed(0)
    before = evaluate(TNT(weights=None, config=config), data)
    result = train(data, data, tmp_path / "tiny.pt", config=config, epochs=40, progress=False, log=lambda _: None)
    history = result["history"]
    assert history[-1]["loss_total"] < 0.2 * history[0]["loss_total"]
    after = evaluate(TNT.load(tmp_path / "tiny.pt"), data)
    assert after["min_fde_k6"] < 1.5 and after["min_fde_k6"] < 0.2 * before["min_fde_k6"], (before, after)


def test_training_resumes(tiny_set, tmp_path):
    config = TNTConfig(hidden=16, batch_size=8)
    data = build_training_set(tiny_set[:8], config, progress=False)
    out = tmp_path / "resume.pt"
    train(data, data, out, config=config, epochs=1, progress=False, log=lambda _: None)
    messages = []
    result = train(data, data, out, config=config, epochs=2, progress=False, log=messages.append)
    assert "resuming after epoch 1" in messages[0] and [h["epoch"] for h in result["history"]] == [1, 2]
    written = json.loads((tmp_path / "resume.pt.history.json").read_text())
    assert written["history"] == result["history"] and written["config"] == config.to_dict()
    with pytest.raises(ValueError, match="another config"):
        train(data, data, out, config=TNTConfig(hidden=8), epochs=3, progress=False, log=lambda _: None)


def test_training_stops_early_and_on_its_time_budget(tiny_set, tmp_path):
    config = TNTConfig(hidden=16, batch_size=8, learning_rate=0.0, early_stop=2)
    data = build_training_set(tiny_set[:8], config, progress=False)
    messages = []
    result = train(data, data, tmp_path / "flat.pt", config=config, epochs=10, progress=False, log=messages.append)
    assert [h["epoch"] for h in result["history"]] == [1, 2, 3], "no step changes the weights: epochs 2 and 3 do not improve"
    assert "has not improved for 2 epochs" in messages[-1]
    messages.clear()
    # A larger patience resumes the stopped run; nothing else about the config may change.
    patient = TNTConfig(hidden=16, batch_size=8, learning_rate=0.0, early_stop=4)
    resumed = train(data, data, tmp_path / "flat.pt", config=patient, epochs=10, progress=False, log=messages.append)
    assert "resuming after epoch 3" in messages[0] and [h["epoch"] for h in resumed["history"]] == [1, 2, 3, 4, 5]
    assert "has not improved for 4 epochs" in messages[-1]
    with pytest.raises(ValueError, match="another config"):
        changed = TNTConfig(hidden=16, batch_size=8, learning_rate=1e-3, early_stop=4)
        train(data, data, tmp_path / "flat.pt", config=changed, epochs=10, progress=False, log=lambda _: None)
    messages.clear()
    result = train(data, data, tmp_path / "budget.pt", config=TNTConfig(hidden=16, batch_size=8), epochs=10, progress=False,
                   log=messages.append, max_minutes=0.0)  # fmt: skip
    assert len(result["history"]) == 1 and "time budget" in messages[-1]


def test_training_set_cache_round_trip_and_corruption(tiny_set, tmp_path):
    config = TNTConfig()
    path = tmp_path / "cache.npz"
    built = cached_training_set(path, lambda: build_training_set(tiny_set[:3], config, label="merge", progress=False))
    loaded = TrainingSet.load(path)
    np.testing.assert_allclose(loaded.futures, built.futures)
    # What the first run gets is what a rerun reads (float16 polylines), so the two score the same.
    np.testing.assert_array_equal(loaded.samples.polylines, built.samples.polylines)
    assert built.samples.polylines.dtype == np.float16
    assert loaded.labels.tolist() == ["merge"] * 3
    path.write_bytes(b"garbage")
    rebuilt = cached_training_set(path, lambda: build_training_set(tiny_set[:2], config, progress=False))
    assert len(rebuilt) == 2
    with pytest.raises(ValueError, match="future"):
        build_training_set([(tiny_set[0][0], tiny_set[0][1], np.zeros((10, 2)))], config, progress=False)


def test_history_noise_perturbs_every_observed_position(tiny_set):
    scene = tiny_set[0][0]
    noisy = perturb_history(scene, 0.5, np.random.default_rng(0))
    np.testing.assert_array_equal(noisy.history[..., 2:], scene.history[..., 2:])  # velocities and headings untouched
    moved = noisy.history[:, :-1, :2] - scene.history[:, :-1, :2]
    np.testing.assert_array_equal(noisy.history[:, -1], scene.history[:, -1])  # now: the frame and the lanes around it
    assert np.all(moved[~scene.valid[:, :-1]] == 0), "an unobserved entry carries no numbers to perturb"
    assert np.all(moved[scene.valid[:, :-1]] != 0), "the predicted agent (a window's ego) is perturbed too"
    rng = np.random.default_rng(1)
    spread = np.concatenate([(perturb_history(s, 0.5, rng).history - s.history)[:, :-1, :2][s.valid[:, :-1]].ravel() for s, _, _ in tiny_set])
    assert len(spread) > 200 and 0.4 < spread.std() < 0.6
    assert perturb_history(scene, 0.0, np.random.default_rng(0)) is scene
    again = perturb_history(scene, 0.5, np.random.default_rng(0))
    np.testing.assert_array_equal(again.history, noisy.history)
    with pytest.raises(ValueError, match="history_noise"):
        TNTConfig(history_noise=-1.0)


def test_noisy_evaluation_uses_its_own_cache_and_the_same_maneuvering_windows(tmp_path):
    from tnt_plan.evaluate.prediction.open_loop import evaluate_folders

    generate("merge", episodes=1, seed=4, out=tmp_path, progress=False, duration=6.0)
    model = TNT()
    clean = evaluate_folders(model, [tmp_path], stride=5, progress=False)["scenarios"]["merge"]
    noisy = evaluate_folders(model, [tmp_path], stride=5, progress=False, noise=1.0)["scenarios"]["merge"]
    assert len(list(tmp_path.glob("tnt_features_*.npz"))) == 2
    assert noisy["windows"] == clean["windows"] and noisy["maneuvering_windows"] == clean["maneuvering_windows"]
    assert noisy["tnt_k6"]["all"]["min_fde"] > clean["tnt_k6"]["all"]["min_fde"], "1 m of history noise hurts TNT"
    assert noisy["constant_velocity"] == clean["constant_velocity"], "constant velocity reads only the current state"


def test_cosine_schedule_ends_at_its_floor_and_plateau_holds_the_rate(tiny_set, tmp_path):
    config = TNTConfig(hidden=16, batch_size=4, learning_rate=1e-3, lr_min_factor=0.1, early_stop=10)
    data = build_training_set(tiny_set[:8], config, progress=False)
    rates = [h["lr"] for h in train(data, data, tmp_path / "cos.pt", config=config, epochs=3, progress=False, log=lambda _: None)["history"]]
    assert rates[0] < 1e-3 and rates[0] > rates[1] > rates[2] and rates[2] == pytest.approx(1e-4), rates
    plateau = TNTConfig(hidden=16, batch_size=4, learning_rate=1e-3, lr_schedule="plateau", lr_patience=10, early_stop=10)
    rates = [h["lr"] for h in train(data, data, tmp_path / "flat.pt", config=plateau, epochs=3, progress=False, log=lambda _: None)["history"]]
    assert rates == [1e-3] * 3
    with pytest.raises(ValueError, match="lr_schedule"):
        TNTConfig(lr_schedule="step")
