"""Training loop: Adam, progress bars, validation metrics every epoch, best checkpoint, resume."""

from __future__ import annotations

import io
import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DistributedSampler
from tqdm import tqdm

from predictor.config import TNTConfig
from predictor.data import TrainingSet, without_plans
from predictor.inference import Inference, infer, to_tensors
from predictor.losses import TNTLoss
from predictor.metrics import prediction_metrics
from predictor.tnt import TNT
from tnt_plan.io import write_atomic, write_json


def run_inference(model: TNT, data: TrainingSet, batch_size: int = 256, plans: bool = True) -> Inference:
    """Stage outputs for every sample of ``data``, batch by batch; ``plans`` False leaves every plan polyline out
    (``TNTConfig.conditioned``)."""
    parts = []
    for start in range(0, len(data), batch_size):
        indices = np.arange(start, min(start + batch_size, len(data)))
        arrays = data.samples.pad(indices)
        parts.append(infer(model.net, to_tensors(arrays if plans else without_plans(arrays, True)), model.config))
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
        temperature=np.concatenate([np.broadcast_to(p.temperature, len(p.selected)) for p in parts]),
        context=np.concatenate([p.context for p in parts]),
    )


def evaluate(model: TNT, data: TrainingSet) -> dict:
    """minADE/minFDE/MR at K = 1 and K = num_modes on ``data`` (agent frame; distances are frame-free).

    A conditioned model is scored without plans (what it must not do worse than a model trained without them: the
    checkpoint and the early stop read it), and with them under the ``conditioned_`` names.
    """
    model.net.eval()
    k = model.config.num_modes
    result = {}
    for prefix, plans in (("", False), ("conditioned_", True)) if model.config.conditioned else (("", True),):
        trajectories, _ = run_inference(model, data, plans=plans).final()
        for name, modes in (("k1", 1), (f"k{k}", k)):
            metrics = prediction_metrics(trajectories, data.futures, k=modes)
            result.update({f"{prefix}{key}_{name}": metrics[key] for key in ("min_ade", "min_fde", "miss_rate")})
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


def _train_epoch(model: TNT, losses_of, optimizer, scheduler, train_set: TrainingSet, batches, device, *, desc: str, progress: bool,
                 rng: np.random.Generator) -> torch.Tensor:  # fmt: skip
    """One pass over ``batches``, a step of the optimizer (and of ``scheduler``, a per-batch one, when given) each; the
    summed losses (``LOSS_NAMES``). ``rng`` draws which samples' plans are dropped (``TNTConfig.condition_dropout``)."""
    model.net.train()
    config = model.config
    sums = torch.zeros(len(LOSS_NAMES), dtype=torch.float64)
    bar = tqdm(batches, desc=desc, unit="batch", disable=not progress)
    for indices in bar:
        drop = rng.random(len(indices)) < config.condition_dropout if config.conditioned else None
        batch = {name: tensor.to(device) for name, tensor in to_tensors(train_set.batch(np.sort(indices), drop)).items()}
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
    say = log if rank == 0 else (lambda _: None)  # rank 0 alone logs
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    model = TNT(weights=None, config=config)
    config = model.config
    if config.batch_size % world:
        raise ValueError(f"batch size {config.batch_size} does not split over {world} processes")
    epochs = epochs or config.epochs
    optimizer = torch.optim.Adam(model.net.parameters(), lr=config.learning_rate)
    scheduler = _scheduler(optimizer, config, epochs, len(train_set), max_batches)
    history, best, start_epoch = _resume(out, model, optimizer, scheduler, say)
    trainer = _trainer_on(device, model, optimizer, scheduler, distributed, rank, world, say)
    for epoch in range(start_epoch, epochs):
        if (reason := _stop_reason(history, config, max_minutes)) is not None:
            say(f"stopping after epoch {epoch}: {reason}")
            break
        record, snapshot = _run_epoch(trainer, train_set, val_set, seed, epoch, epochs, max_batches, progress=progress)
        history.append(record)
        best = _end_epoch(trainer, snapshot, out, history, best, say)
    model.net.cpu()
    return {"history": history, "best_val_min_fde": best, "weights": str(out), "processes": world}


@dataclass(frozen=True)
class _Trainer:
    """What every epoch of one ``train`` call works with, and this process's place among the processes."""

    model: TNT
    optimizer: torch.optim.Optimizer
    scheduler: torch.optim.lr_scheduler.LRScheduler  # stepped each batch (cosine) or each epoch (plateau)
    losses_of: torch.nn.Module  # TNTLoss, in DistributedDataParallel when distributed
    device: torch.device
    distributed: bool
    rank: int
    world: int


def _state_path(out: Path) -> Path:
    """The file beside the weights ``out`` that a run resumes from."""
    return out.with_name(out.name + ".state")


def _scheduler(
    optimizer: torch.optim.Optimizer, config: TNTConfig, epochs: int, count: int, max_batches: int | None,
) -> torch.optim.lr_scheduler.LRScheduler:  # fmt: skip
    """``config.lr_schedule``'s scheduler (see ``train``): a cosine one runs over the batches of ``epochs`` epochs of
    ``count`` windows (``max_batches`` at most each), a plateau one is stepped once an epoch."""
    batches_per_epoch = -(-count // config.batch_size)
    if max_batches is not None:
        batches_per_epoch = min(batches_per_epoch, max_batches)
    if config.lr_schedule == "cosine":
        return torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=epochs * batches_per_epoch, eta_min=config.lr_min_factor * config.learning_rate)
    return torch.optim.lr_scheduler.ReduceLROnPlateau(optimizer, factor=config.lr_decay, patience=config.lr_patience)


def _resume(
    out: Path, model: TNT, optimizer: torch.optim.Optimizer, scheduler, log: Callable[[str], None],
) -> tuple[list[dict], float, int]:  # fmt: skip
    """Load the state file of ``out``, where there is one, into the model, optimizer and scheduler.

    :return: the history so far, the best validation minFDE_K and the epochs done (none without a state file)
    """
    state_path = _state_path(out)
    if not state_path.exists():
        return [], float("inf"), 0
    config = model.config
    state = torch.load(state_path, map_location="cpu", weights_only=False)
    # early_stop may differ: it changes no step, so the resumed run is the one that patience would have given.
    if {**state["config"], "early_stop": config.early_stop} != config.to_dict():
        raise ValueError(f"{state_path} was written with another config; remove it or train with the same config")
    model.net.load_state_dict(state["model"])
    optimizer.load_state_dict(state["optimizer"])
    scheduler.load_state_dict(state["scheduler"])
    log(f"resuming after epoch {state['epoch']} (best validation minFDE_{config.num_modes} {state['best']:.3f} m)")
    return state["history"], state["best"], state["epoch"]


def _trainer_on(
    device: str, model: TNT, optimizer: torch.optim.Optimizer, scheduler, distributed: bool, rank: int, world: int, log: Callable[[str], None],
) -> _Trainer:  # fmt: skip
    """The model and its (resumed) optimizer moved to ``device``, the local rank's GPU under torchrun, and the loss that
    trains them: in ``DistributedDataParallel`` when distributed, so that each step averages every process's gradients."""
    device = torch.device(device)
    if device.type == "cuda" and distributed:
        device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", 0)))
    model.net.to(device)
    _optimizer_to(optimizer, device)
    config = model.config
    losses_of = TNTLoss(model.net, config)
    if distributed:
        losses_of = DistributedDataParallel(losses_of, device_ids=[device.index] if device.type == "cuda" else None)
        log(f"training on {world} processes ({dist.get_backend()}), {config.batch_size // world} windows each per batch of {config.batch_size}")
    return _Trainer(model, optimizer, scheduler, losses_of, device, distributed, rank, world)


def _stop_reason(history: list[dict], config: TNTConfig, max_minutes: float | None) -> str | None:
    """Why training stops before the next epoch (validation stalled, the time budget spent), or None to go on."""
    k = config.num_modes
    fde = [h[f"val_min_fde_k{k}"] for h in history]
    if fde and len(fde) - 1 - int(np.argmin(fde)) >= config.early_stop:
        return f"validation minFDE_{k} has not improved for {config.early_stop} epochs"
    if max_minutes is not None and history and sum(h["seconds"] for h in history) >= 60 * max_minutes:
        return f"the time budget of {max_minutes:g} min is spent"
    return None


def _run_epoch(
    trainer: _Trainer, train_set: TrainingSet, val_set: TrainingSet, seed: int, epoch: int, epochs: int, max_batches: int | None, *,
    progress: bool,
) -> tuple[dict, TNT]:  # fmt: skip
    """Train epoch ``epoch`` (from 0) of ``epochs`` and validate it on rank 0.

    :return: the epoch's history record (rank 0's, on every process) and the model to validate and save
    """
    model, config, world = trainer.model, trainer.model.config, trainer.world
    began = time.perf_counter()
    batches = _epoch_batches(len(train_set), config.batch_size, seed, epoch, world, trainer.rank, max_batches)
    per_batch = trainer.scheduler if config.lr_schedule == "cosine" else None
    sums = _train_epoch(model, trainer.losses_of, trainer.optimizer, per_batch, train_set, batches, trainer.device,
                        desc=f"epoch {epoch + 1}/{epochs}", progress=progress and trainer.rank == 0,
                        rng=np.random.default_rng([seed, epoch, trainer.rank]))  # fmt: skip
    if trainer.distributed:  # every process's mean loss, averaged
        dist.all_reduce(sums)
        sums /= world
    trained = time.perf_counter() - began
    record = {"epoch": epoch + 1, "lr": trainer.optimizer.param_groups[0]["lr"]}
    record.update({f"loss_{name}": float(total) / len(batches) for name, total in zip(LOSS_NAMES, sums)})
    # Validation and the files use a CPU copy on a GPU, so DDP's parameters never change device.
    snapshot = model if trainer.device.type == "cpu" else _cpu_copy(model)
    if trainer.rank == 0:
        record.update({f"val_{name}": value for name, value in evaluate(snapshot, val_set).items()})
        record["seconds"] = round(time.perf_counter() - began, 1)
        record["samples_per_second"] = round(sum(len(b) for b in batches) * world / trained, 1)  # the batches alone, no validation
    if trainer.distributed:  # rank 0's validation decides the schedule and the stop for everyone
        shared = [record]
        dist.broadcast_object_list(shared, src=0)
        record = shared[0]
    if config.lr_schedule == "plateau":
        trainer.scheduler.step(record[f"val_min_fde_k{config.num_modes}"])
    return record, snapshot


def _end_epoch(
    trainer: _Trainer, snapshot: TNT, out: Path, history: list[dict], best: float, log: Callable[[str], None],
) -> float:  # fmt: skip
    """Rank 0 logs the last epoch of ``history`` and writes the files: the weights where they are the best so far, the
    state to resume from and the history.

    :return: the best validation minFDE_K so far
    """
    config = trainer.model.config
    fde = history[-1][f"val_min_fde_k{config.num_modes}"]
    if trainer.rank == 0:
        log(json.dumps(history[-1]))
        if fde < best:
            snapshot.save(out)
        _save_state(
            _state_path(out),
            {"config": config.to_dict(), "model": snapshot.net.state_dict(), "optimizer": _cpu_state(trainer.optimizer.state_dict()),
             "scheduler": trainer.scheduler.state_dict(), "history": history, "best": min(best, fde), "epoch": history[-1]["epoch"]},
        )  # fmt: skip
        write_json(out.with_name(out.name + ".history.json"), {"config": config.to_dict(), "history": history}, indent=1)
    if trainer.distributed:  # no process reads a file rank 0 is still writing
        dist.barrier()
    return min(best, fde)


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
