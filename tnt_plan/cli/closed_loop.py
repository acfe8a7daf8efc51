"""``drive``, ``fault-sweep`` and ``drive-report``: closed-loop episodes, the degradation sweep and their tables."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tnt_plan import engines
from tnt_plan.cli.common import add_engine_arguments, command_line, planner_arguments
from tnt_plan.highway.envs import SCENARIOS
from tnt_plan.io import write_json


def _drive(args: argparse.Namespace) -> int:
    from tnt_plan.evaluate.loop.drive_cell import drive_cell, episode_name
    from tnt_plan.evaluate.report.drive_reports import format_summary
    from tnt_plan.evaluate.report.episode_video import VideoFolder
    from tnt_plan.evaluate.report.video import VIDEO_FORMATS

    if args.video and args.video.suffix.lower() in VIDEO_FORMATS:  # a video's name, surely meant as one file
        raise ValueError(f"--video takes a folder (one video per episode goes into it), not a video's name: {args.video}")
    cell = _drive_cell_of(args)
    videos = None if args.video is None else VideoFolder(str(args.video), args.video_format)
    report = drive_cell(cell, args.episodes, args.seed, out=args.json, workers=args.workers, video=videos,
                        progress=not args.quiet, engine=args.engine, address=args.address, command=command_line(),
                        on_resume=lambda done, todo: print(f"resuming: {done} of {done + todo} episodes already driven, {todo} to go", flush=True))  # fmt: skip
    label = f"{report['policy']}" + (f"+{report['predictor']}" if report["policy"] == "mpc" else "")
    print(f"{args.scenario} {label}: {len(report['episodes'])} episode{'s' * (len(report['episodes']) != 1)} (seeds {args.seed}..{args.seed + args.episodes - 1})")
    print(format_summary(report["aggregate"]))
    if args.video:
        filmed = sum(Path(videos(episode_name(cell, e["seed"])).path).exists() for e in report["episodes"])
        print(f"videos: {filmed} in {args.video}" + ("" if filmed == args.episodes else " (episodes an earlier run drove are not redriven)"))
    return 0


def _drive_cell_of(args: argparse.Namespace):
    """The drive cell the command line names: scenario, policy, predictor, weights, faults, tracker and planner config."""
    from tnt_plan.evaluate.loop.drive_cell import DriveCell
    from tnt_plan.evaluate.loop.faults import FaultSettings

    # What the drive would not read is refused, not ignored (issue 44); --predictor none is what an IDM report records.
    ignored = [f"--predictor {args.predictor}"] if args.predictor not in (None, "none") else []
    ignored += ["--weights"] if args.weights is not None else []
    if args.policy == "idm" and ignored:
        raise ValueError(f"--policy idm drives without a predictor: leave out {' and '.join(ignored)}")
    predictor = args.predictor or "tnt"
    if args.weights is not None and predictor != "tnt":
        raise ValueError(f"--weights is read by --predictor tnt only, not {predictor}")
    faults = FaultSettings(
        position_noise=args.position_noise, heading_noise=args.heading_noise, velocity_noise=args.velocity_noise, dropout=args.dropout,
        latency=args.latency, align_latency=not args.latency_ignored, predictor_failure=args.predictor_failure,
        qp_failure=args.qp_failure, seed=args.fault_seed,
    )  # fmt: skip
    return DriveCell(args.scenario, args.policy, predictor, None if args.weights is None else str(args.weights), faults,
                     tracker=not args.no_tracker, planner=planner_config_of(args).to_dict())  # fmt: skip


def planner_config_of(args: argparse.Namespace):
    """The PlannerConfig of a drive: ``--planner-config FILE`` (default: the defaults), then ``--max-branches``,
    ``--risk`` and ``--unconditioned``, then every ``--set path.to.field=value`` in order."""
    from planner import PlannerConfig

    config = PlannerConfig.from_toml(args.planner_config) if args.planner_config else PlannerConfig()
    shorthands = [f"max_branches={args.max_branches}"] if getattr(args, "max_branches", None) is not None else []
    shorthands += [f"tree.risk={args.risk}"] if getattr(args, "risk", None) is not None else []
    shorthands += ["condition_forecasts=false"] if getattr(args, "unconditioned", False) else []
    return config.with_overrides([*shorthands, *(args.set or [])])


def _fault_sweep(args: argparse.Namespace) -> int:
    """Every (scenario, predictor, fault level) cell as a `drive --json` report in --work, then the table, goals and figure."""
    from tnt_plan.evaluate.loop import degradation
    from tnt_plan.evaluate.report.degradation import degradation_table, goal_lines

    if args.plot:
        from tnt_plan.evaluate.report.plots.style import figure_format

        figure_format(args.plot)  # before any episode, not after the sweep
    levels = [degradation.level(name) for name in (args.levels or degradation.LEVEL_NAMES)]
    if args.episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {args.episodes}")
    args.work.mkdir(parents=True, exist_ok=True)
    cells = [(lv, scenario, predictor) for lv in levels for scenario in args.scenarios for predictor in args.predictors]
    with engines.session(args.engine, args.workers, args.address):  # one Ray for every cell
        reports = degradation.drive_sweep(cells, args.work, args.episodes, args.seed, planner=planner_config_of(args).to_dict(),
                                          fault_seed=args.fault_seed, tracker=not args.no_tracker,
                                          weights=None if args.weights is None else str(args.weights), workers=args.workers,
                                          engine=args.engine, address=args.address, quiet=args.quiet, command=command_line())  # fmt: skip
    print(degradation_table(reports))
    checks = degradation.goals(reports)
    for line in goal_lines(checks):
        print(line)
    if args.plot:
        from tnt_plan.evaluate.report.plots.closed_loop import degradation_figure

        degradation_figure(reports, args.plot)
    if args.json:
        write_json(args.json, degradation.summary(reports, checks, command=command_line(), episodes=args.episodes, seed=args.seed,
                                                  fault_seed=args.fault_seed, tracker=not args.no_tracker))  # fmt: skip
    return 0


def _drive_report(args: argparse.Namespace) -> int:
    """A markdown table of `drive --json` reports (one row per scenario and policy), and optionally a figure."""
    from tnt_plan.evaluate.report.drive_reports import format_table
    from tnt_plan.evaluate.report.plots.inputs import drive_reports

    if args.plot is not None:
        from tnt_plan.evaluate.report.plots.style import figure_format  # matplotlib only when a figure is asked for

        figure_format(args.plot)  # before the table: a figure it cannot write is refused first
    reports = drive_reports(args.reports)
    if args.plot is not None:
        from tnt_plan.evaluate.report.plots.closed_loop import scoreboard_figure

        scoreboard_figure(reports, args.plot)  # before the table: it names what a malformed report lacks
    print(format_table(reports))
    if args.plot is not None:
        print(f"figure: {args.plot}", file=sys.stderr)
    return 0


def _add_drive(add_command) -> None:
    drive = add_command("drive", help="closed-loop episodes: the MPC with a predictor, or the IDM ego")
    drive.add_argument("--scenario", required=True, choices=list(SCENARIOS), help="the scenario to drive")
    drive.add_argument("--episodes", type=int, default=10, help="episodes, seeds SEED .. SEED + EPISODES - 1")
    drive.add_argument("--seed", type=int, default=0, help="first seed; episode i uses seed + i for every policy. Planner choices were made on 0-299; BENCHMARKS.md's rows use 1000+")
    drive.add_argument("--predictor", choices=["tnt", "cv", "oracle", "none"], help="the MPC's predictor (default: tnt; none: agents stand still)")
    drive.add_argument("--policy", choices=["mpc", "idm"], default="mpc", help="idm: highway-env's own IDM/MOBIL ego")
    drive.add_argument("--weights", type=Path, help="TNT weights (default: the shipped ones)")
    add_engine_arguments(drive)
    drive.add_argument("--json", type=Path, help="write per-episode and aggregate metrics here")
    drive.add_argument("--video", type=Path, help="write one video per episode into this folder")
    drive.add_argument("--video-format", choices=["gif", "mp4"], default="gif", help="with --video")
    planner_arguments(drive)
    drive.add_argument("--max-branches", type=int, help="the MPC's scenario tree: at most this many branches (1: one plan); as --set max_branches=N")
    drive.add_argument("--risk", type=float, help="the tree's CVaR level in [0, 1) (0: expected cost over the branches); as --set tree.risk=X")
    drive.add_argument("--unconditioned", action="store_true",
                       help="forecast without the ego's shifted last plan (Scene.ego_plan), to compare with the conditioned default; "
                            "as --set condition_forecasts=false")
    drive.add_argument("--quiet", action="store_true", help="no progress bar")
    faults = drive.add_argument_group("faults", "injected into what the planner receives (the simulator is untouched); seeded per episode")
    faults.add_argument("--position-noise", type=float, default=0.0, help="sigma of the other agents' observed positions [m]")
    faults.add_argument("--heading-noise", type=float, default=0.0, help="sigma of their observed headings [rad]")
    faults.add_argument("--velocity-noise", type=float, default=0.0, help="sigma of their observed velocity components [m/s]")
    faults.add_argument("--dropout", type=float, default=0.0, help="probability that an agent is missed at a step")
    faults.add_argument("--latency", type=int, default=0, help="forecasts come from the scene this many steps old")
    faults.add_argument("--latency-ignored", action="store_true", help="use late forecasts as if fresh (default: shift them to now)")
    faults.add_argument("--predictor-failure", type=float, default=0.0, help="probability that the predictor raises at a step")
    faults.add_argument("--qp-failure", type=float, default=0.0, help="probability that the QP solver stops early at a step")
    faults.add_argument("--fault-seed", type=int, default=0, help="the faults' seed (combined with each episode's)")
    faults.add_argument("--no-tracker", action="store_true",
                        help="hand noisy or missed detections to the planner as they are (default: through tnt_plan.tracking.Tracker)")  # fmt: skip
    drive.set_defaults(run=_drive)


def _add_fault_sweep(add_command) -> None:
    sweep = add_command("fault-sweep", help="degradation curves: drive every scenario, predictor and fault level (resumable)")
    sweep.add_argument("--work", type=Path, default=Path("runs/faults"), help="one drive --json report per cell goes here")
    sweep.add_argument("--scenarios", nargs="+", default=["highway", "intersection", "roundabout"], choices=list(SCENARIOS), help="scenarios swept")
    sweep.add_argument("--predictors", nargs="+", default=["tnt", "cv"], choices=["tnt", "cv", "oracle", "none"], help="predictors swept")
    sweep.add_argument("--levels", nargs="+", help="fault levels to run (default: all, see tnt_plan/evaluate/loop/degradation.py)")
    sweep.add_argument("--episodes", type=int, default=30, help="episodes per cell")
    sweep.add_argument("--seed", type=int, default=1000, help="first seed of every cell; the default is the scoreboard's (BENCHMARKS.md), past the seeds the planner was tuned on (0-299)")
    sweep.add_argument("--fault-seed", type=int, default=0, help="seed of the faults' draws (as drive --fault-seed)")
    sweep.add_argument("--no-tracker", action="store_true", help="as drive --no-tracker (in a --work of its own)")
    planner_arguments(sweep)
    sweep.add_argument("--weights", type=Path, help="TNT weights (default: the shipped ones)")
    add_engine_arguments(sweep)
    sweep.add_argument("--json", type=Path, help="write the cells' aggregates and the goals here")
    sweep.add_argument("--plot", type=Path, help="draw the degradation curves here (.png, .jpg, .pdf or .svg)")
    sweep.add_argument("--quiet", action="store_true", help="no progress lines")
    sweep.set_defaults(run=_fault_sweep)


def _add_drive_report(add_command) -> None:
    report = add_command(
        "drive-report", help="a markdown table of drive --json reports (collisions: the ego at fault / all, docs/collisions.md; "
        "background crashes: episodes where other vehicles crashed into each other; n/a for reports from before these existed)",
    )  # fmt: skip
    report.add_argument("reports", type=Path, nargs="+", help="drive --json reports (a shell glob is fine: timings files are read with their reports)")
    report.add_argument("--plot", type=Path, help="also draw the scoreboard (collisions, at fault hatched; off-road, completion, speed) here (.png, .jpg, .pdf or .svg)")
    report.set_defaults(run=_drive_report)


def register(add_command) -> None:
    """Add this area's commands (``add_command``: the subparsers' ``add_parser``)."""
    _add_drive(add_command)
    _add_fault_sweep(add_command)
    _add_drive_report(add_command)
