"""``bench``: one subcommand per benchmark, each with its own options, and what it runs (BENCHMARKS.md).

Each subcommand's handler prints the benchmark's table and returns its result, which ``tnt-plan bench --json`` writes.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from tnt_plan.cli.common import HelpFormatter, command_line
from tnt_plan.io import write_json


def add_benchmarks(benchmarks, formatter_class: type[argparse.HelpFormatter], run) -> None:
    """The subcommands of ``bench`` (``benchmarks``: its subparsers), each handled by ``run(args)``."""

    def benchmark(name: str, handler, help: str) -> argparse.ArgumentParser:
        parser = benchmarks.add_parser(name, help=help, formatter_class=formatter_class)
        parser.add_argument("--json", type=Path, help="also write the result here")
        parser.set_defaults(run=run, benchmark=handler)
        return parser

    latency = benchmark("latency", _bench_latency, "TNT().predict time per agent count on recorded dense highway scenes, against constant velocity")
    latency.add_argument("--weights", type=Path, help="TNT weights file (default: the shipped weights)")
    latency.add_argument("--agents", type=int, nargs="+", default=[1, 8, 16, 32], help="agent counts timed")
    latency.add_argument("--repeats", type=int, default=50, help="timed calls per agent count")
    latency.add_argument("--reference", type=Path, help="a second TNT weights file timed in the same run (e.g. the agent-centric encoder)")
    latency.add_argument("--busy", type=int, default=0, help="processes that run TNT beside the timed calls (second episodes)")
    latency.add_argument("--quiet", action="store_true", help="no progress bar")
    plan = benchmark("plan", _bench_plan, "plan() time: the busy road, a hand-built scene and the highway loop, against their QP solves")
    plan.add_argument("--scene-agents", type=int, default=10, help="agents in the hand-built scene")
    plan.add_argument("--modes", type=int, default=6, help="forecast modes per agent in the hand-built scene")
    plan.add_argument("--repeats", type=int, default=50, help="steps timed on the busy road and the hand-built scene")
    plan.add_argument("--steps", type=int, default=300, help="closed-loop highway steps timed (0: none)")
    plan.add_argument("--branches", type=int, nargs="+", default=[], help="also time the scenario tree with these max_branches")
    qp = benchmark("qp", _bench_qp, "every QP backend on the QPs of recorded closed-loop steps")
    qp.add_argument("--steps", type=int, default=300, help="closed-loop steps (seeds 1 and 2) whose QPs every solver replays")
    qp.add_argument("--quiet", action="store_true", help="no progress bar")
    eth = benchmark("eth-ucy", _bench_eth_ucy, "train and evaluate TNT on ETH/UCY pedestrians (leave-one-scene-out)")
    eth.add_argument("--data", type=Path, required=True, help="the folder of ETH/UCY .txt files")
    eth.add_argument("--work", type=Path, default=Path("runs/eth-ucy"), help="caches, checkpoints and the trained weights")
    eth.add_argument("--eval-only", action="store_true", help="evaluate the shipped weights, no training")
    eth.add_argument("--install-weights", action="store_true", help="copy the trained weights into predictor/weights/ (the shipped ones)")
    eth.add_argument("--epochs", type=int, help="training epochs per split (default: the training's own)")
    eth.add_argument("--max-minutes", type=float, help="each split's training budget in minutes (default: none)")
    eth.add_argument("--threads", type=int, help="torch threads for training (default: torch's own)")
    eth.add_argument("--quiet", action="store_true", help="no progress bars")
    av2 = benchmark("av2", _bench_av2, "the shipped highway TNT on Argoverse 2 scenarios (the domain gap)")
    av2.add_argument("--data", type=Path, required=True, help="the folder of Argoverse 2 scenario folders")
    av2.add_argument("--weights", type=Path, help="TNT weights file (default: the shipped weights)")
    av2.add_argument("--quiet", action="store_true", help="no progress bar")


def _bench_av2(args: argparse.Namespace, command: str) -> dict:
    from predictor.tnt import TNT
    from tnt_plan.evaluate.bench.argoverse2 import av2_domain_gap, format_av2

    result = av2_domain_gap(args.data, TNT() if args.weights is None else TNT.load(args.weights), progress=not args.quiet)
    print(format_av2(result))
    return result


def _bench_eth_ucy(args: argparse.Namespace, command: str) -> dict:
    from tnt_plan.evaluate.bench.eth_ucy import bench_eth_ucy, format_eth_ucy

    if args.threads is not None:
        import torch

        torch.set_num_threads(args.threads)
    result = bench_eth_ucy(args.data, work=args.work, eval_only=args.eval_only, epochs=args.epochs, progress=not args.quiet,
                           install_weights=args.install_weights, max_minutes=args.max_minutes)  # fmt: skip
    print(format_eth_ucy(result))
    return result


def _bench_latency(args: argparse.Namespace, command: str) -> dict:
    from predictor.tnt import TNT
    from tnt_plan.evaluate.bench.latency import format_latency, predict_latency

    model = TNT() if args.weights is None else TNT.load(args.weights)
    reference = None if args.reference is None else TNT.load(args.reference)
    result = predict_latency(model, args.agents, args.repeats, busy=args.busy, reference=reference, progress=not args.quiet)
    print(format_latency(result))
    return result


def _bench_plan(args: argparse.Namespace, command: str) -> dict:
    from tnt_plan.evaluate.bench.plan import format_plan_latency, plan_latency

    result = plan_latency(args.scene_agents, args.modes, steps=args.repeats, closed_loop_steps=args.steps, branches=tuple(args.branches))
    print(format_plan_latency(result))
    return result


def _bench_qp(args: argparse.Namespace, command: str) -> dict:
    from tnt_plan.evaluate.bench.qp import format_qp_table, qp_benchmark

    if args.steps < 1:
        raise ValueError(f"--steps must be >= 1, got {args.steps}")
    result = qp_benchmark(steps=args.steps, progress=not args.quiet, command=command)
    print(format_qp_table(result))
    return result


def _bench(args: argparse.Namespace) -> int:
    result = args.benchmark(args, command_line())
    if args.json:
        write_json(args.json, {"command": command_line(), **result})
    return 0


def _add_bench(add_command) -> None:
    bench = add_command("bench", help="benchmarks: one subcommand each, with its own options (BENCHMARKS.md)")
    add_benchmarks(bench.add_subparsers(dest="benchmark_name", required=True), HelpFormatter, run=_bench)


def register(add_command) -> None:
    """Add ``bench`` (``add_command``: the subparsers' ``add_parser``)."""
    _add_bench(add_command)
