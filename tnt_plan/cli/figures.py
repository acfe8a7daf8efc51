"""``plot``: figures from the files training, the benchmarks and the closed loop write."""

from __future__ import annotations

import argparse
from pathlib import Path


def _plot(args: argparse.Namespace) -> int:
    """Figures from the files that training, the benchmarks and the closed loop write."""
    from tnt_plan.evaluate.report.plots import benchmarks, closed_loop, episode, prediction
    from tnt_plan.evaluate.report.plots.inputs import drive_reports, read_input
    from tnt_plan.evaluate.report.plots.style import figure_format

    figure_format(args.out)  # before reading the inputs

    def one_input(what: str) -> Path:
        if len(args.inputs) != 1:
            raise ValueError(f"plot {args.what} takes one {what}, got {len(args.inputs)}")
        return args.inputs[0]

    if args.seed is not None and args.what != "episode":
        raise ValueError(f"--seed names the episode of plot episode; plot {args.what} has none")
    if args.what == "episode":
        if args.seed is None:
            raise ValueError("plot episode takes --seed: which of the report's episodes to draw")
        episode.episode_figure(*episode.episode_inputs(one_input("drive report"), args.seed), args.out)
    elif args.what == "learning-curve":
        prediction.learning_curve_figure(prediction.load_history(one_input("history file")), args.out, title=args.title)
    elif args.what == "latency":
        benchmarks.latency_figure(read_input(one_input("JSON file"), "latency"), args.out)
    elif args.what == "planner-time":
        closed_loop.planner_time_figure(drive_reports(args.inputs), args.out)
    elif args.what == "qp":
        benchmarks.qp_solver_figure(read_input(one_input("JSON file"), "qp"), args.out)
    elif args.what == "reliability":
        prediction.reliability_figure([read_input(path, "evaluation") for path in args.inputs], args.out)
    elif args.what == "degradation":
        closed_loop.degradation_figure(drive_reports(args.inputs), args.out)
    print(f"figure: {args.out}")
    return 0


def _add_plot(add_command) -> None:
    plot = add_command("plot", help="figures from training histories, benchmark and drive reports, and one episode")
    plot.add_argument("what", choices=["learning-curve", "latency", "planner-time", "qp", "reliability", "degradation", "episode"],
                      help="the figure")  # fmt: skip
    plot.add_argument(
        "inputs", type=Path, nargs="+",
        help="learning-curve: OUT.history.json or OUT.state of train; latency: bench latency --json; "
        "planner-time: drive --json reports of the MPC; qp: bench qp --json; reliability: eval-live or eval-pred --json reports; "
        "degradation: the drive reports in a fault-sweep's --work folder; episode: one drive --json report (its traces file beside it)",
    )  # fmt: skip
    plot.add_argument("--out", type=Path, required=True, help="the figure to write, in the format its suffix names: .png, .jpg, .pdf or .svg")
    plot.add_argument("--title", help="learning-curve: the figure's title")
    plot.add_argument("--seed", type=int, help="episode: the seed of the episode to draw")
    plot.set_defaults(run=_plot)


def register(add_command) -> None:
    """Add this area's commands (``add_command``: the subparsers' ``add_parser``)."""
    _add_plot(add_command)
