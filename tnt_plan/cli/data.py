"""``generate``, ``inspect`` and ``train``: the training data and the model."""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
from pathlib import Path

from tnt_plan.cli.common import add_engine_arguments, traffic_ranges
from tnt_plan.highway.envs import SCENARIOS


def _generate(args: argparse.Namespace) -> int:
    from tnt_plan.highway.datagen import generate

    manifest = generate(
        args.scenario, args.episodes, args.seed, args.out, workers=args.workers, progress=not args.quiet, ranges=traffic_ranges(args),
        engine=args.engine, address=args.address,
    )  # fmt: skip
    print(json.dumps({k: v for k, v in manifest.items() if k != "windows_per_episode"}, indent=2))
    return 0


def _inspect(args: argparse.Namespace) -> int:
    from tnt_plan.highway.dataset import describe_folder

    print(describe_folder(args.data, args.show))
    return 0


def _train(args: argparse.Namespace) -> int:
    if args.nproc is not None:
        return _launch_torchrun(args)
    from predictor.config import TNTConfig
    from predictor.data import training_set
    from predictor.train import train_under_launcher
    from tnt_plan.highway.dataset import WindowDataset

    # The options of train's TNTConfig group are named after its fields: the ones given override its defaults.
    config = TNTConfig(**{f.name: getattr(args, f.name) for f in dataclasses.fields(TNTConfig) if getattr(args, f.name, None) is not None})

    def make_sets(progress: bool):
        def windows(folders):
            return [WindowDataset.for_predictor(folder, config) for folder in folders]

        return (training_set(windows(args.data), config, args.stride, args.max_windows, progress=progress, noise=config.history_noise),
                training_set(windows(args.val), config, args.stride, args.max_windows, progress=progress))  # clean: the model is chosen on clean data  # fmt: skip

    result = train_under_launcher(make_sets, args.out, config, device=args.device, threads=args.threads, seed=args.seed, max_minutes=args.max_minutes,
                                  quiet=args.quiet, log=lambda line: print(line, flush=True))  # fmt: skip
    if result is not None:
        print(f"best validation minFDE_{config.num_modes}: {result['best_val_min_fde']:.3f} m; weights in {result['weights']}")
    return 0


def _launch_torchrun(args: argparse.Namespace) -> int:
    """``train --nproc N``: the same command under ``torchrun --standalone --nproc_per_node N``."""
    import subprocess

    if args.nproc < 1:
        raise ValueError(f"--nproc must be >= 1, got {args.nproc}")
    if "WORLD_SIZE" in os.environ:
        raise ValueError("--nproc launches torchrun; under torchrun already, leave it out")
    from predictor.config import TNTConfig

    batch = args.batch_size or TNTConfig().batch_size
    if batch % args.nproc:
        raise ValueError(f"the batch size {batch} does not split over {args.nproc} processes; give a --batch-size that does")
    argv, rest = [], iter(args.argv)
    for item in rest:
        if item == "--nproc":
            next(rest, None)
        elif not item.startswith("--nproc="):
            argv.append(item)
    command = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={args.nproc}", "-m", "tnt_plan.cli", *argv]
    return subprocess.run(command).returncode


def _add_generate(add_command) -> None:
    gen = add_command("generate", help="simulate IDM/MOBIL traffic and write training windows")
    gen.add_argument("--scenario", required=True, choices=list(SCENARIOS), help="the scenario to simulate")
    gen.add_argument("--episodes", type=int, required=True, help="episodes to simulate (a folder with fewer is extended)")
    gen.add_argument("--seed", type=int, default=0, help="the traffic seed; episode i draws from [seed, i]. The data splits: 0 trains, 1 validates, 2 tests (Makefile)")
    add_engine_arguments(gen)
    gen.add_argument("--out", type=Path, required=True, help="data folder to write (made if missing)")
    gen.add_argument("--lanes", help="highway/exit: lane counts to draw from, e.g. 2,3,5")
    gen.add_argument("--density", help="highway/exit: vehicles_density range LOW,HIGH, e.g. 0.7,1.5")
    gen.add_argument("--quiet", action="store_true", help="no progress bar")
    gen.set_defaults(run=_generate)


def _add_train(add_command) -> None:
    train = add_command("train", help="train TNT on data folders written by generate")
    train.add_argument("--data", type=Path, nargs="+", required=True, help="training data folders")
    train.add_argument("--val", type=Path, nargs="+", required=True, help="validation data folders (other seeds)")
    train.add_argument("--out", type=Path, required=True, help="weights file; the best epoch is kept here, state in OUT.state")
    train.add_argument("--max-minutes", type=float, help="stop after the epoch that passes this much training time")
    train.add_argument("--threads", type=int, help="torch threads (default: torch's own)")
    model = train.add_argument_group("TNTConfig", "each sets the TNTConfig field of its name (--lr: learning_rate); default: TNTConfig's")
    model.add_argument("--epochs", type=int, help="at most this many epochs (early stopping usually ends training first)")
    model.add_argument("--encoder", choices=["scene", "agent"], help="scene-centric (default) or the paper's agent-centric VectorNet")
    model.add_argument("--batch-size", type=int, help="windows per batch")
    model.add_argument("--lr", type=float, dest="learning_rate", metavar="LR", help="Adam learning rate")
    model.add_argument("--lr-schedule", choices=["cosine", "plateau"], help="cosine (default): to 1 %% of --lr over --epochs; plateau: x0.3 when validation stalls")
    model.add_argument("--early-stop", type=int,
                       help="epochs without a better validation minFDE_6 before stopping (default 3; more resumes a stopped run)")
    model.add_argument("--score-temperature", type=float, help="alpha [m^2] of the stage-3 score targets softmax(-D / alpha) (paper and default: 0.01)")
    model.add_argument("--candidate-heading", action=argparse.BooleanOptionalAction,
                       help="stage 1 also reads each lane candidate's direction (off by default: the paper's position alone)")
    model.add_argument("--candidate-path", action=argparse.BooleanOptionalAction,
                       help="with --candidate-heading: stage 1 also reads each candidate's arc length beyond speed x horizon")
    model.add_argument("--score-target-probability", action=argparse.BooleanOptionalAction,
                       help="stage 3 also reads stage 1's log probability of each trajectory's target")
    model.add_argument("--conditioned", action=argparse.BooleanOptionalAction,
                       help="the context also holds a nearby agent's true future as its plan, dropped for half the samples "
                            "(TNTConfig.conditioned: TNT then reads Scene.ego_plan)")
    model.add_argument("--history-noise", type=float, help="sigma [m] of position noise on the training windows' histories (augmentation; off by default)")
    train.add_argument("--stride", type=int, default=5, help="use windows whose step is a multiple of this")
    train.add_argument("--max-windows", type=int, help="at most this many windows per folder (a seeded subset)")
    train.add_argument("--seed", type=int, default=0, help="initialisation and shuffling seed (not a traffic seed)")
    train.add_argument("--device", choices=["cpu", "cuda"], default="cpu", help="cuda: one GPU per process (never needed)")
    train.add_argument("--nproc", type=int, help="train in N DistributedDataParallel processes on this machine (runs torchrun)")
    train.add_argument("--quiet", action="store_true", help="no progress bars")
    train.set_defaults(run=_train)


def _add_inspect(add_command) -> None:
    inspect = add_command("inspect", help="summarise a data folder written by generate")
    inspect.add_argument("data", type=Path, help="a data folder written by generate")
    inspect.add_argument("--show", type=int, default=5, help="number of sample windows to describe")
    inspect.set_defaults(run=_inspect)


def register(add_command) -> None:
    """Add this area's commands (``add_command``: the subparsers' ``add_parser``)."""
    _add_generate(add_command)
    _add_train(add_command)
    _add_inspect(add_command)
