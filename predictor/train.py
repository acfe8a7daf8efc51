"""Training loop: Adam, progress bars, validation metrics every epoch, best checkpoint, resume."""

from __future__ import annotations

import io
import json
import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DistributedSampler
from tqdm import tqdm

from predictor.config import TNTConfig
from predictor.data import TrainingSet
from predictor.inference import Inference, infer, to_tensors
from predictor.losses import TNTLoss
from predictor.metrics import prediction_metrics
from predictor.tnt import TNT
from tnt_plan.io import write_atomic, write_json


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
        temperature=model.config.mode_temperature,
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


def _epoch_batches(count: int, batch_size: int, seed: int, epoch: int, world: int, rank: int, max_batches: int | None) -> list[np.ndarray]:
    """This process's batches of an epoch: one order for every process, and the sampler deals each global batch out rank
    by rank, so that the batches together are the ones a single process takes."""
    order = np.random.default_rng([seed, epoch]).permutation(count)
    sampler = DistributedSampler(order, num_replicas=world, rank=rank, shuffle=False)
    mine = order[np.fromiter(iter(sampler), dtype=np.int64)]
    local = batch_size // world
    batches = [mine[i : i + local] for i in range(0, len(mine), local)]
    return batches if max_batches is None else batches[:max_batches]


def _train_epoch(model: TNT, losses_of, optimizer, scheduler, train_set: TrainingSet, batches, device, *, desc: str, progress: bool) -> torch.Tensor:
    """One pass over ``batches``, a step of the optimizer (and of ``scheduler``, a per-batch one, when given) each; the
    summed losses (``LOSS_NAMES``)."""
    model.net.train()
    sums = torch.zeros(len(LOSS_NAMES), dtype=torch.float64)
    bar = tqdm(batches, desc=desc, unit="batch", disable=not progress)
    for indices in bar:
        batch = {name: tensor.to(device) for name, tensor in to_tensors(train_set.batch(np.sort(indices))).items()}
        losses = losses_of(batch)
        optimizer.zero_grad()
        losses["total"].backward()
        optimizer.step()
        if scheduler is not None:
            scheduler.step()
        sums += torch.tensor([float(losses[name].detach()) for name in LOSS_NAMES], dtype=torch.float64)
        bar.set_postfix(loss=f"{float(losses['total'].detach()):.3f}")
    return sums


def train_under_launcher(
    make_sets: Callable[[bool], tuple[TrainingSet, TrainingSet]], out: str | Path, config: TNTConfig, *, device: str = "cpu",
    threads: int | None = None, seed: int = 0, max_minutes: float | None = None, quiet: bool = False, log: Callable[[str], None] = print,
) -> dict | None:  # fmt: skip
    """``train`` in this process, or in one process of the ``torchrun`` group that started it (``WORLD_SIZE`` set).

    Rank 0 builds the training and validation sets first (``make_sets(progress)``: it writes the feature caches the
    others then read), every rank trains its share, and only rank 0 logs.

    :return: ``train``'s result on rank 0, None on the others
    """
    if device == "cuda" and not torch.cuda.is_available():
        raise ValueError("device cuda: no CUDA device is visible to torch")
    if threads is not None:
        torch.set_num_threads(threads)
    distributed = "WORLD_SIZE" in os.environ
    if distributed:
        dist.init_process_group("nccl" if device == "cuda" else "gloo")
    rank = dist.get_rank() if distributed else 0
    try:
        quiet = quiet or rank != 0
        if rank == 0:
            train_set, val_set = make_sets(not quiet)
        if distributed:
            dist.barrier()
        if rank != 0:
            train_set, val_set = make_sets(False)
        world = dist.get_world_size() if distributed else 1
        if rank == 0:
            log(f"training on {len(train_set)} windows in {world} process{'es' if world > 1 else ''} ({device}), validating on {len(val_set)}")
        result = train(train_set, val_set, out, config=config, progress=not quiet, seed=seed, max_minutes=max_minutes, device=device,
                       log=log if rank == 0 else (lambda _: None))  # fmt: skip
        return result if rank == 0 else None
    finally:
        if distributed:
            dist.destroy_process_group()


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
    device: str = "cpu",
) -> dict:
    """Train TNT, keep the best weights (by validation minFDE_K) at ``out``, resume from ``out``.state.

    Schedule (``config.lr_schedule``): "cosine" lowers the learning rate batch by batch along half a
    cosine to ``lr_min_factor`` times it at the end of epoch ``epochs``; "plateau" multiplies it by
    ``lr_decay`` when validation minFDE_K has not improved for more than ``lr_patience`` epochs.
    Training stops when validation has not improved for ``early_stop`` epochs, after ``epochs``
    epochs, or once an epoch ends past ``max_minutes`` of training (this run's and the resumed
    runs' together). A resumed cosine run keeps the length it started with; a run stopped early can be
    resumed with a larger ``early_stop``.

    The history so far is also written to ``out``.history.json after every epoch (plots read it
    without torch: ``tnt-plan plot learning-curve``).

    **Distributed**: called in every process of an initialised ``torch.distributed`` group (as
    ``torchrun`` starts them), it trains one ``DistributedDataParallel`` model. Each global batch
    of ``batch_size`` windows, the same ones a single process would take, is split across the
    processes by a ``DistributedSampler``; rank 0 validates, logs and writes every file, and the
    others follow its validation result.

    :param seed: the order of the training windows in each epoch (the weights start from seed 0)
    :param max_batches: stop each epoch after this many batches (for quick checks)
    :param device: "cpu" or "cuda" (one GPU per process: the local rank's)
    :return: the training history: one dict per epoch with losses, validation metrics and seconds
    """
    distributed = dist.is_available() and dist.is_initialized()
    rank, world = (dist.get_rank(), dist.get_world_size()) if distributed else (0, 1)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    state_path = out.with_name(out.name + ".state")
    history_path = out.with_name(out.name + ".history.json")
    model = TNT(weights=None, config=config)
    config = model.config
    if config.batch_size % world:
        raise ValueError(f"batch size {config.batch_size} does not split over {world} processes")
    epochs = epochs or config.epochs
    optimizer = torch.optim.Adam(model.net.parameters(), lr=config.learning_rate)
    batches_per_epoch = -(-len(train_set) // config.batch_size)
    if max_batches is not None:
        batches_per_epoch = min(batches_per_epoch, max_batches)
    if config.lr_schedule == "cosine":
        scheduler = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=epochs * batches_per_epoch, eta_min=config.lr_min_factor * config.learning_rate)
    else:
        scheduler = torch.optim.lr_scheduler.ReduceLROnPlateau(optimizer, factor=config.lr_decay, patience=config.lr_patience)
    history: list[dict] = []
    best = float("inf")
    start_epoch = 0
    if state_path.exists():
        state = torch.load(state_path, map_location="cpu", weights_only=False)
        # early_stop may differ: it changes no step, so the resumed run is the one that patience would have given.
        if {**state["config"], "early_stop": config.early_stop} != config.to_dict():
            raise ValueError(f"{state_path} was written with another config; remove it or train with the same config")
        model.net.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        history, best, start_epoch = state["history"], state["best"], state["epoch"]
        if rank == 0:
            log(f"resuming after epoch {start_epoch} (best validation minFDE_{config.num_modes} {best:.3f} m)")
    device = torch.device(device)
    if device.type == "cuda" and distributed:
        device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", 0)))
    model.net.to(device)
    _optimizer_to(optimizer, device)
    losses_of = TNTLoss(model.net, config)
    if distributed:
        losses_of = DistributedDataParallel(losses_of, device_ids=[device.index] if device.type == "cuda" else None)
        if rank == 0:
            log(f"training on {world} processes ({dist.get_backend()}), {config.batch_size // world} windows each per batch of {config.batch_size}")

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
            if rank == 0:
                log(f"stopping after epoch {epoch}: {reason}")
            break
        began = time.perf_counter()
        batches = _epoch_batches(len(train_set), config.batch_size, seed, epoch, world, rank, max_batches)
        sums = _train_epoch(model, losses_of, optimizer, scheduler if config.lr_schedule == "cosine" else None, train_set, batches, device,
                            desc=f"epoch {epoch + 1}/{epochs}", progress=progress and rank == 0)  # fmt: skip
        if distributed:  # every process's mean loss, averaged
            dist.all_reduce(sums)
            sums /= world
        trained = time.perf_counter() - began
        record = {"epoch": epoch + 1, "lr": optimizer.param_groups[0]["lr"]}
        record.update({f"loss_{name}": float(total) / len(batches) for name, total in zip(LOSS_NAMES, sums)})
        # Validation and the files use a CPU copy on a GPU, so DDP's parameters never change device.
        snapshot = model if device.type == "cpu" else _cpu_copy(model)
        if rank == 0:
            record.update({f"val_{name}": value for name, value in evaluate(snapshot, val_set).items()})
            record["seconds"] = round(time.perf_counter() - began, 1)
            record["samples_per_second"] = round(sum(len(b) for b in batches) * world / trained, 1)  # the batches alone, no validation
        if distributed:  # rank 0's validation decides the schedule and the stop for everyone
            shared = [record]
            dist.broadcast_object_list(shared, src=0)
            record = shared[0]
        if config.lr_schedule == "plateau":
            scheduler.step(record[f"val_min_fde_k{k}"])
        history.append(record)
        if rank == 0:
            log(json.dumps(record))
            if record[f"val_min_fde_k{k}"] < best:
                snapshot.save(out)
            _save_state(
                state_path,
                {"config": config.to_dict(), "model": snapshot.net.state_dict(), "optimizer": _cpu_state(optimizer.state_dict()),
                 "scheduler": scheduler.state_dict(), "history": history, "best": min(best, record[f"val_min_fde_k{k}"]), "epoch": epoch + 1},
            )  # fmt: skip
            write_json(history_path, {"config": config.to_dict(), "history": history}, indent=1)
        best = min(best, record[f"val_min_fde_k{k}"])
        if distributed:  # no process reads a file rank 0 is still writing
            dist.barrier()
    model.net.cpu()
    return {"history": history, "best_val_min_fde": best, "weights": str(out), "processes": world}


LOSS_NAMES = ("total", "s1", "s1_cls", "s1_offset", "s2", "s3")


def _cpu_copy(model: TNT) -> TNT:
    """The model with its weights copied to the CPU (the training model stays where it is)."""
    snapshot = TNT(weights=None, config=model.config)
    snapshot.net.load_state_dict({name: value.cpu() for name, value in model.net.state_dict().items()})
    return snapshot


def _optimizer_to(optimizer: torch.optim.Optimizer, device: torch.device) -> None:
    """Move a resumed optimizer's state (Adam's moments) to the parameters' device."""
    for state in optimizer.state.values():
        for key, value in state.items():
            if isinstance(value, torch.Tensor) and key != "step":
                state[key] = value.to(device)


def _cpu_state(state):
    """A state dict with every tensor on the CPU, so a state file resumes on any device."""
    if isinstance(state, torch.Tensor):
        return state.cpu()
    if isinstance(state, dict):
        return {key: _cpu_state(value) for key, value in state.items()}
    if isinstance(state, list):
        return [_cpu_state(value) for value in state]
    return state
