"""DistributedDataParallel training: `train --nproc 2` (torchrun, gloo on CPU) against one process."""

import json
import subprocess
from pathlib import Path

import pytest

from test_kill_resume import tnt_plan


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory):
    root = tmp_path_factory.mktemp("ddp")
    for name, seed, episodes in (("train", 11, 2), ("val", 12, 1)):
        subprocess.run(tnt_plan("generate", "--scenario", "u-turn", "--episodes", episodes, "--seed", seed, "--quiet", "--out", root / name),
                       check=True, capture_output=True)  # fmt: skip
    return root


def train(data: Path, out: Path, *extra) -> subprocess.CompletedProcess:
    args = ["train", "--data", data / "train", "--val", data / "val", "--out", out, "--threads", "1", "--batch-size", "16", "--quiet", *extra]
    return subprocess.run(tnt_plan(*args), check=True, capture_output=True, text=True)


def history(out: Path) -> list[dict]:
    return json.loads(Path(f"{out}.history.json").read_text())["history"]


def test_two_processes_follow_the_loss_curve_of_one_with_the_same_global_batch(tiny_data, tmp_path):
    one, two = tmp_path / "one.pt", tmp_path / "two.pt"
    train(tiny_data, one, "--epochs", "2")
    run = train(tiny_data, two, "--epochs", "2", "--nproc", "2")
    assert "in 2 processes" in run.stdout and "training on 2 processes (gloo)" in run.stdout, run.stdout
    curves = [history(out) for out in (one, two)]
    assert [h["epoch"] for h in curves[1]] == [1, 2]
    for key in ("loss_total", "loss_s1", "loss_s2", "loss_s3", "val_min_fde_k6"):
        # The same batches, their gradients averaged across processes: equal up to float rounding. After the first
        # epoch, stage 3's loss and the validation minFDE also hang on discrete choices (the top M targets, the
        # selection) that rounding can tip for a target on the edge: 2e-4 and 9e-4 seen on the development machine
        # (2026-12-18, at this commit and the one before), so those two get 5e-3 there.
        loose = key in ("loss_s3", "val_min_fde_k6")
        for epoch, (two_processes, one_process) in enumerate(zip(curves[1], curves[0])):
            rtol = 5e-3 if loose and epoch else 1e-4
            assert two_processes[key] == pytest.approx(one_process[key], rel=rtol), (key, epoch)
    assert curves[1][1]["loss_total"] < curves[1][0]["loss_total"], "it learns"

    from predictor import TNT

    assert TNT.load(two).config.batch_size == 16
    resumed = train(tiny_data, two, "--epochs", "2", "--nproc", "2")  # the same command again: every process reads the state
    assert "resuming after epoch 2" in resumed.stdout, resumed.stdout
    assert history(two) == curves[1]


def test_nproc_is_checked_and_cuda_is_never_assumed(tiny_data, tmp_path, capsys):
    import torch

    from tnt_plan.cli import main

    base = ["train", "--data", str(tiny_data / "train"), "--val", str(tiny_data / "val"), "--out", str(tmp_path / "x.pt"), "--quiet"]
    assert main([*base, "--nproc", "0"]) == 2
    assert "--nproc must be >= 1" in capsys.readouterr().err
    assert main([*base, "--nproc", "3", "--batch-size", "16"]) == 2
    assert "does not split over 3 processes" in capsys.readouterr().err
    if not torch.cuda.is_available():
        assert main([*base, "--device", "cuda"]) == 2
        assert "no CUDA device" in capsys.readouterr().err
