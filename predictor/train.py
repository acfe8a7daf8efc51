"""Training loop: Adam, progress bars, validation metrics every epoch, best checkpoint, resume."""

from __future__ import annotations

import io
import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from predictor.config import TNTConfig
from predictor.data import TrainingSet
from predictor.inference import Inference, infer, to_tensors
from predictor.losses import tnt_losses
from predictor.metrics import prediction_metrics
from predictor.tnt import TNT
from tnt_plan.io import write_atomic


def run_inference(model: TNT, data: TrainingSet, batch_size: int = 256) -> Inference:
    """Stage outputs for every sample of ``data``, batch by batch."""
    parts = []
    for start in range(0, len(data), batch_size):
        indices = np.arange(start, min(start + batch_size, len(data)))
        parts.append(infer(model.net, to_tensors(data.samples.pad(indices)), model.config))
    m = max(p.targets.shape[1] for p in parts)

    def stack(name: str, fill) -> np.ndarray:
        arrays = []
        for part in parts:
            value = getattr(part, name)
            if name != "selected" and value.shape[1] < m:  # a batch with fewer candidates than M
                pad = np.full((value.shape[0], m - value.shape[1], *value.shape[2:]), fill, dtype=value.dtype)
                value = np.concatenate([value, pad], axis=1)
            arrays.append(value)
        return np.concatenate(arrays)

    return Inference(
        targets=stack("targets", 0.0),
        target_probabilities=stack("target_probabilities", 0.0),
        valid=stack("valid", False),
        trajectories=stack("trajectories", 0.0),
        scores=stack("scores", 0.0),
        selected=stack("selected", 0),
    )


def evaluate(model: TNT, data: TrainingSet) -> dict:
    """minADE/minFDE/MR at K = 1 and K = num_modes on ``data`` (agent frame; distances are frame-free)."""
    model.net.eval()
    trajectories, _ = run_inference(model, data).final()
    k = model.config.num_modes
    result = {}
    for name, modes in (("k1", 1), (f"k{k}", k)):
        metrics = prediction_metrics(trajectories, data.futures, k=modes)
        result.update({f"{key}_{name}": metrics[key] for key in ("min_ade", "min_fde", "miss_rate")})
    return result


def _save_state(path: Path, state: dict) -> None:
    buffer = io.BytesIO()
    torch.save(state, buffer)
    write_atomic(path, lambda handle: handle.write(buffer.getvalue()))


def train(
    train_set: TrainingSet,
    val_set: TrainingSet,
    out: str | Path,
    config: TNTConfig | None = None,
    epochs: int | None = None,
    seed: int = 0,
    progress: bool = True,
    log: Callable[[str], None] = print,
    max_batches: int | None = None,
    max_minutes: float | None = None,
) -> dict:
    """Train TNT, keep the best weights (by validation minFDE_K) at ``out``, resume from ``out``.state.

    Schedule: the learning rate is multiplied by ``lr_decay`` when validation minFDE_K has not
    improved for more than ``lr_patience`` epochs, and training stops when it has not improved for
    ``early_stop`` epochs, after ``epochs`` epochs, or once an epoch ends past ``max_minutes`` of
    training (this run's and the resumed runs' together).

    The history so far is also written to ``out``.history.json after every epoch (plots read it
    without torch: ``tnt-plan plot learning-curve``).

    :param seed: the order of the training windows in each epoch (the weights start from seed 0)
    :param max_batches: stop each epoch after this many batches (for quick checks)
    :return: the training history: one dict per epoch with losses, validation metrics and seconds
    """
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    state_path = out.with_name(out.name + ".state")
    history_path = out.with_name(out.name + ".history.json")
    model = TNT(weights=None, config=config)
    config = model.config
    epochs = epochs or config.epochs
    optimizer = torch.optim.Adam(model.net.parameters(), lr=config.learning_rate)
    scheduler = torch.optim.lr_scheduler.ReduceLROnPlateau(optimizer, factor=config.lr_decay, patience=config.lr_patience)
    history: list[dict] = []
    best = float("inf")
    start_epoch = 0
    if state_path.exists():
        state = torch.load(state_path, map_location="cpu", weights_only=False)
        if state["config"] != config.to_dict():
            raise ValueError(f"{state_path} was written with another config; remove it or train with the same config")
        model.net.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        history, best, start_epoch = state["history"], state["best"], state["epoch"]
        log(f"resuming after epoch {start_epoch} (best validation minFDE_{config.num_modes} {best:.3f} m)")

    k = config.num_modes

    def stop_reason() -> str | None:
        fde = [h[f"val_min_fde_k{k}"] for h in history]
        if fde and len(fde) - 1 - int(np.argmin(fde)) >= config.early_stop:
            return f"validation minFDE_{k} has not improved for {config.early_stop} epochs"
        if max_minutes is not None and history and sum(h["seconds"] for h in history) >= 60 * max_minutes:
            return f"the time budget of {max_minutes:g} min is spent"
        return None

    for epoch in range(start_epoch, epochs):
        if (reason := stop_reason()) is not None:
            log(f"stopping after epoch {epoch}: {reason}")
            break
        began = time.perf_counter()
        model.net.train()
        order = np.random.default_rng([seed, epoch]).permutation(len(train_set))
        batches = [order[i : i + config.batch_size] for i in range(0, len(order), config.batch_size)]
        if max_batches is not None:
            batches = batches[:max_batches]
        sums: dict[str, float] = {}
        bar = tqdm(batches, desc=f"epoch {epoch + 1}/{epochs}", unit="batch", disable=not progress)
        for indices in bar:
            losses = tnt_losses(model.net, to_tensors(train_set.batch(np.sort(indices))), config)
            optimizer.zero_grad()
            losses["total"].backward()
            optimizer.step()
            for name, value in losses.items():
                sums[name] = sums.get(name, 0.0) + float(value.detach())
            bar.set_postfix(loss=f"{float(losses['total'].detach()):.3f}")
        record = {"epoch": epoch + 1, "lr": optimizer.param_groups[0]["lr"]}
        record.update({f"loss_{name}": total / len(batches) for name, total in sums.items()})
        record.update({f"val_{name}": value for name, value in evaluate(model, val_set).items()})
        scheduler.step(record[f"val_min_fde_k{k}"])
        record["seconds"] = round(time.perf_counter() - began, 1)
        history.append(record)
        log(json.dumps(record))
        if record[f"val_min_fde_k{k}"] < best:
            best = record[f"val_min_fde_k{k}"]
            model.save(out)
        _save_state(
            state_path,
            {"config": config.to_dict(), "model": model.net.state_dict(), "optimizer": optimizer.state_dict(),
             "scheduler": scheduler.state_dict(), "history": history, "best": best, "epoch": epoch + 1},
        )  # fmt: skip
        write_atomic(history_path, lambda handle: handle.write(json.dumps({"config": config.to_dict(), "history": history}, indent=1).encode()))
    return {"history": history, "best_val_min_fde": best, "weights": str(out)}
