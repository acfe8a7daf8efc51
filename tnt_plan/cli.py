"""The ``tnt-plan`` command."""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from pathlib import Path

import numpy as np


def _generate(args: argparse.Namespace) -> int:
    from tnt_plan.highway.datagen import generate

    ranges = {}
    if args.lanes:
        ranges["lanes_count"] = [int(n) for n in args.lanes.split(",")]
    if args.density:
        ranges["vehicles_density"] = [float(d) for d in args.density.split(",")]
        if len(ranges["vehicles_density"]) != 2:
            raise ValueError(f"--density takes LOW,HIGH, got {args.density!r}")
    manifest = generate(
        args.scenario, args.episodes, args.seed, args.out, workers=args.workers, progress=not args.quiet, ranges=ranges or None
    )
    print(json.dumps({k: v for k, v in manifest.items() if k != "windows_per_episode"}, indent=2))
    return 0


def _inspect(args: argparse.Namespace) -> int:
    from tnt_plan.highway.dataset import WindowDataset, load_episode

    dataset = WindowDataset(args.data)
    agents, steps, lanes, scenarios = 0, 0, 0, Counter()
    for path in dataset.files:
        episode = load_episode(path)
        agents += len(episode["agent_ids"])
        steps += episode["states"].shape[1]
        lanes += len(episode["lane_ids"])
        scenarios[str(episode["scenario"])] += 1
    print(f"{args.data}: {len(dataset.files)} episodes ({dict(scenarios)}), {agents} vehicles, {steps} recorded steps, {len(dataset)} windows")
    rng = np.random.default_rng(0)
    shown = rng.choice(len(dataset), size=min(args.show, len(dataset)), replace=False) if len(dataset) else []
    for index in shown:
        window = dataset[int(index)]
        scene = window.scene
        state = scene.current(window.agent_id)
        travelled = np.linalg.norm(window.future[-1] - state[:2])
        print(
            f"  window {int(index)} [{window.scenario}] agent {window.agent_id} at t={scene.time:.1f}s: "
            f"{scene.num_agents} agents, {int(scene.valid[scene.index_of(window.agent_id)].sum())}/{scene.history.shape[1]} history steps, "
            f"{len(scene.lanes)} lanes ({sum(len(l.centerline) for l in scene.lanes)} points), "
            f"speed {np.hypot(*state[2:4]):.1f} m/s, moves {travelled:.1f} m in {len(window.future) * scene.dt:.1f} s"
        )
    return 0


def _train(args: argparse.Namespace) -> int:
    from predictor.config import TNTConfig
    from predictor.train import train
    from tnt_plan.evaluate.prediction import training_set

    overrides = {k: v for k, v in (("batch_size", args.batch_size), ("learning_rate", args.lr), ("epochs", args.epochs)) if v is not None}
    config = TNTConfig(**overrides)
    train_set = training_set(args.data, config, args.stride, args.max_windows, progress=not args.quiet)
    val_set = training_set(args.val, config, args.stride, args.max_windows, progress=not args.quiet)
    print(f"training on {len(train_set)} windows, validating on {len(val_set)}")
    result = train(train_set, val_set, args.out, config=config, progress=not args.quiet, seed=args.seed)
    print(f"best validation minFDE_{config.num_modes}: {result['best_val_min_fde']:.3f} m; weights in {result['weights']}")
    return 0


def _eval_pred(args: argparse.Namespace) -> int:
    from predictor.tnt import TNT
    from tnt_plan.evaluate.prediction import evaluate_folders, format_report

    model = TNT() if args.weights is None else TNT.load(args.weights)
    report = evaluate_folders(model, args.data, stride=args.stride, max_windows=args.max_windows, progress=not args.quiet)
    print(format_report(report))
    if args.json:
        from tnt_plan.io import write_atomic

        write_atomic(args.json, lambda handle: handle.write(json.dumps(report, indent=2).encode()))
    return 0


def _bench(args: argparse.Namespace) -> int:
    if args.what == "latency":
        from predictor.tnt import TNT
        from tnt_plan.evaluate.bench import predict_latency

        model = TNT() if args.weights is None else TNT.load(args.weights)
        result = predict_latency(model, args.agents, args.repeats)
        print(f"predict latency on a {result['scene_agents']}-agent highway scene ({result['machine']}):")
        for count in args.agents:
            tnt, cv = result["tnt"][count], result["constant_velocity"][count]
            print(
                f"  {count:3d} agents: TNT median {tnt['median_ms']:.2f} ms, p95 {tnt['p95_ms']:.2f} ms;"
                f" constant velocity median {cv['median_ms']:.3f} ms"
            )
    if args.json:
        from tnt_plan.io import write_atomic

        write_atomic(args.json, lambda handle: handle.write(json.dumps(result, indent=2).encode()))
    return 0


def build_parser() -> argparse.ArgumentParser:
    from tnt_plan.highway.envs import SCENARIOS

    parser = argparse.ArgumentParser(prog="tnt-plan", description="Prediction-aware motion planning with TNT and MPC.")
    commands = parser.add_subparsers(dest="command", required=True)

    gen = commands.add_parser("generate", help="simulate IDM/MOBIL traffic and write training windows")
    gen.add_argument("--scenario", required=True, choices=list(SCENARIOS))
    gen.add_argument("--episodes", type=int, required=True)
    gen.add_argument("--seed", type=int, default=0)
    gen.add_argument("--workers", type=int, default=1)
    gen.add_argument("--out", type=Path, required=True)
    gen.add_argument("--lanes", help="highway/exit: lane counts to draw from, e.g. 2,3,5")
    gen.add_argument("--density", help="highway/exit: vehicles_density range LOW,HIGH, e.g. 0.7,1.5")
    gen.add_argument("--quiet", action="store_true", help="no progress bar")
    gen.set_defaults(run=_generate)

    train = commands.add_parser("train", help="train TNT on data folders written by generate")
    train.add_argument("--data", type=Path, nargs="+", required=True, help="training data folders")
    train.add_argument("--val", type=Path, nargs="+", required=True, help="validation data folders (other seeds)")
    train.add_argument("--out", type=Path, required=True, help="weights file; the best epoch is kept here, state in OUT.state")
    train.add_argument("--epochs", type=int)
    train.add_argument("--batch-size", type=int)
    train.add_argument("--lr", type=float)
    train.add_argument("--stride", type=int, default=5, help="use windows whose step is a multiple of this")
    train.add_argument("--max-windows", type=int, help="at most this many windows per folder (a seeded subset)")
    train.add_argument("--seed", type=int, default=0)
    train.add_argument("--quiet", action="store_true")
    train.set_defaults(run=_train)

    evaluate = commands.add_parser("eval-pred", help="open-loop prediction metrics of TNT and the baselines")
    evaluate.add_argument("--data", type=Path, nargs="+", required=True)
    evaluate.add_argument("--weights", type=Path, help="weights file (default: the shipped weights)")
    evaluate.add_argument("--json", type=Path, help="write the full report here")
    evaluate.add_argument("--stride", type=int, default=10)
    evaluate.add_argument("--max-windows", type=int)
    evaluate.add_argument("--quiet", action="store_true")
    evaluate.set_defaults(run=_eval_pred)

    bench = commands.add_parser("bench", help="benchmarks")
    bench.add_argument("what", choices=["latency"])
    bench.add_argument("--weights", type=Path)
    bench.add_argument("--agents", type=int, nargs="+", default=[1, 8, 16, 32])
    bench.add_argument("--repeats", type=int, default=50)
    bench.add_argument("--json", type=Path)
    bench.set_defaults(run=_bench)

    inspect = commands.add_parser("inspect", help="summarise a data folder written by generate")
    inspect.add_argument("data", type=Path)
    inspect.add_argument("--show", type=int, default=5, help="number of sample windows to describe")
    inspect.set_defaults(run=_inspect)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except ValueError as error:
        print(f"tnt-plan {args.command}: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
