import dataclasses

import numpy as np
import pytest

from predictor.train import evaluate, train
from predictor.tnt import TNT
from tnt_plan.datasets.eth_ucy import load_windows
from tnt_plan.evaluate.bench.eth_ucy import ETH_UCY_CONFIG, pedestrian_training_set


def test_tiny_training_run_on_eth_ucy_lowers_the_loss(shared_data, tmp_path):
    windows = load_windows(shared_data / "eth_ucy", ["biwi_hotel"])
    subset = windows.subset(np.arange(0, len(windows), max(1, len(windows) // 48))[:48])
    config = dataclasses.replace(ETH_UCY_CONFIG, batch_size=16, learning_rate=3e-3)
    data = pedestrian_training_set(subset, config, "hotel", progress=False)
    assert data.futures.shape == (len(subset), 12, 2)
    before = evaluate(TNT(weights=None, config=config), data)
    result = train(data, data, tmp_path / "eth.pt", config=config, epochs=12, progress=False, log=lambda _: None)
    history = result["history"]
    assert history[-1]["loss_total"] < 0.5 * history[0]["loss_total"]
    after = evaluate(TNT.load(tmp_path / "eth.pt"), data)
    assert after["min_ade_k20"] < before["min_ade_k20"]


def test_installing_weights_needs_training(tmp_path):
    from tnt_plan.cli import main
    from tnt_plan.evaluate.bench.eth_ucy import bench_eth_ucy

    with pytest.raises(ValueError, match="--install-weights"):
        bench_eth_ucy(tmp_path, work=tmp_path / "work", eval_only=True, install_weights=True)
    assert main(["bench", "eth-ucy", "--data", str(tmp_path), "--eval-only", "--install-weights", "--quiet"]) == 2
