"""The ``tnt-plan`` command."""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import os
import sys
from pathlib import Path

import numpy as np

from tnt_plan import engines
from tnt_plan.highway.envs import SCENARIOS
from tnt_plan.io import write_json


def _command() -> str:
    """This process's command line, as the JSON reports record it."""
    return "tnt-plan " + " ".join(sys.argv[1:])


def _traffic_ranges(args: argparse.Namespace) -> dict | None:
    """--lanes and --density as ``sample_traffic`` ranges (None when neither is given)."""
    ranges = {}
    try:
        if args.lanes:
            ranges["lanes_count"] = [int(n) for n in args.lanes.split(",")]
        if args.density:
            ranges["vehicles_density"] = [float(d) for d in args.density.split(",")]
    except ValueError:
        raise ValueError(f"--lanes takes counts like 2,3,5 and --density LOW,HIGH; got {args.lanes!r} and {args.density!r}") from None
    if args.density and len(ranges["vehicles_density"]) != 2:
        raise ValueError(f"--density takes LOW,HIGH, got {args.density!r}")
    return ranges or None


def _generate(args: argparse.Namespace) -> int:
    from tnt_plan.highway.datagen import generate

    manifest = generate(
        args.scenario, args.episodes, args.seed, args.out, workers=args.workers, progress=not args.quiet, ranges=_traffic_ranges(args),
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


def _eval_pred(args: argparse.Namespace) -> int:
    from predictor.tnt import TNT
    from tnt_plan.evaluate.prediction.open_loop import evaluate_folders, format_report

    model = TNT() if args.weights is None else TNT.load(args.weights)
    if not np.isfinite(args.history_noise) or args.history_noise < 0:
        raise ValueError(f"--history-noise must be non-negative and finite, got {args.history_noise}")
    report = evaluate_folders(
        model, args.data, stride=args.stride, max_windows=args.max_windows, progress=not args.quiet, noise=args.history_noise,
        engine=args.engine, workers=args.workers, address=args.address,
    )  # fmt: skip
    report["history_noise"] = args.history_noise
    print(format_report(report))
    if args.json:
        write_json(args.json, report)
    return 0


def _eval_live(args: argparse.Namespace) -> int:
    """The live view of TNT and the baselines, or with ``--conditioning`` the same scenes scored three ways."""
    if args.predictors is not None and not args.conditioning:
        raise ValueError("--predictors applies to --conditioning only")
    if args.conditioning:
        from tnt_plan.evaluate.prediction.conditioning import conditioning_predictors, evaluate_conditioning, format_conditioning

        subject = conditioning_predictors((args.predictors or "tnt,cv").split(","), args.weights)
        evaluate, format_result = evaluate_conditioning, format_conditioning
    else:
        from predictor.tnt import TNT
        from tnt_plan.evaluate.prediction.open_loop import evaluate_live, format_report

        subject = TNT() if args.weights is None else TNT.load(args.weights)
        evaluate, format_result = evaluate_live, format_report
    report = evaluate(
        subject, args.scenario, args.episodes, args.seed, ranges=_traffic_ranges(args), every=args.every,
        forecast_range=args.forecast_range, progress=not args.quiet, default_traffic=args.traffic == "default",
    )  # fmt: skip
    print(format_result(report))
    if args.json:
        write_json(args.json, {"command": _command(), **report})
    return 0


def _calibrate(args: argparse.Namespace) -> int:
    from predictor.tnt import TNT
    from tnt_plan.evaluate.prediction.calibration import calibrate, format_calibration

    model = TNT() if args.weights is None else TNT.load(args.weights)
    calibrated, report = calibrate(model, seed=args.seed, progress=not args.quiet, command=_command())
    print(format_calibration(report))
    calibrated.save(args.out)
    if args.json:
        write_json(args.json, {"command": _command(), **report})
    return 0


def _bench(args: argparse.Namespace) -> int:
    result = args.benchmark(args, _command())
    if args.json:
        write_json(args.json, {"command": _command(), **result})
    return 0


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
                        progress=not args.quiet, engine=args.engine, address=args.address, command=_command(),
                        on_resume=lambda done, todo: print(f"resuming: {done} of {done + todo} episodes already driven, {todo} to go", flush=True))  # fmt: skip
    label = f"{report['policy']}" + (f"+{report['predictor']}" if report["policy"] == "mpc" else "")
    print(f"{args.scenario} {label}: {len(report['episodes'])} episodes (seeds {args.seed}..{args.seed + args.episodes - 1})")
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
                                          engine=args.engine, address=args.address, quiet=args.quiet, command=_command())  # fmt: skip
    print(degradation_table(reports))
    checks = degradation.goals(reports)
    for line in goal_lines(checks):
        print(line)
    if args.plot:
        from tnt_plan.evaluate.report.plots.closed_loop import degradation_figure

        degradation_figure(reports, args.plot)
    if args.json:
        write_json(args.json, degradation.summary(reports, checks, command=_command(), episodes=args.episodes, seed=args.seed,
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


def _plot(args: argparse.Namespace) -> int:
    """Figures from the files that training, the benchmarks and the closed loop write."""
    from tnt_plan.evaluate.report.plots import benchmarks, closed_loop, prediction
    from tnt_plan.evaluate.report.plots.inputs import drive_reports, read_input
    from tnt_plan.evaluate.report.plots.style import figure_format

    figure_format(args.out)  # before reading the inputs

    def one_input(what: str) -> Path:
        if len(args.inputs) != 1:
            raise ValueError(f"plot {args.what} takes one {what}, got {len(args.inputs)}")
        return args.inputs[0]

    if args.what == "learning-curve":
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


def _add_engine_arguments(parser: argparse.ArgumentParser, unit: str = "episodes") -> None:
    parser.add_argument("--workers", type=int, default=1, help=f"{unit} at once: local processes, or the CPUs of a local Ray")
    parser.add_argument("--engine", choices=engines.ENGINES, default="local",
                        help=f"local: a process pool; ray: one Ray task per {unit[:-1]} (pip install 'tnt-plan[ray]')")  # fmt: skip
    parser.add_argument("--address", help="with --engine ray: the Ray cluster to join (default: RAY_ADDRESS, else a new local Ray)")


class HelpFormatter(argparse.HelpFormatter):
    """Every option shows its default, unless its help already gives it "(default ...)" or it has none."""

    def _get_help_string(self, action):
        text = action.help or ""
        unset = action.default is None or action.default is False or action.default is argparse.SUPPRESS or action.default == []
        if not action.option_strings or "(default" in text or unset:
            return text
        return f"{text} (default: %(default)s)".strip()


def _planner_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--planner-config", type=Path, metavar="FILE",
                        help="the MPC's PlannerConfig as TOML: top-level fields and one table per part ([lanes], [collision], ...)")
    parser.add_argument("--set", action="append", default=[], metavar="PATH=VALUE",
                        help="one planner setting, e.g. --set lanes.headway=1.5 (repeatable; applied after --planner-config)")


def _add_generate(add_command) -> None:
    gen = add_command("generate", help="simulate IDM/MOBIL traffic and write training windows")
    gen.add_argument("--scenario", required=True, choices=list(SCENARIOS), help="the scenario to simulate")
    gen.add_argument("--episodes", type=int, required=True, help="episodes to simulate (a folder with fewer is extended)")
    gen.add_argument("--seed", type=int, default=0, help="the traffic seed; episode i draws from [seed, i]. The data splits: 0 trains, 1 validates, 2 tests (Makefile)")
    _add_engine_arguments(gen)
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


def _add_eval_pred(add_command) -> None:
    evaluate = add_command("eval-pred", help="open-loop prediction metrics of TNT and the baselines")
    evaluate.add_argument("--data", type=Path, nargs="+", required=True, help="data folders written by generate (the test seeds)")
    evaluate.add_argument("--weights", type=Path, help="weights file (default: the shipped weights)")
    evaluate.add_argument("--json", type=Path, help="write the full report here")
    evaluate.add_argument("--stride", type=int, default=10, help="steps between the windows scored")
    evaluate.add_argument("--max-windows", type=int, help="score at most this many windows (default: all)")
    evaluate.add_argument("--history-noise", type=float, default=0.0, help="sigma [m] of position noise on every window's history (TNT and baselines alike)")
    _add_engine_arguments(evaluate, unit="data folders")
    evaluate.add_argument("--quiet", action="store_true", help="no progress bars")
    evaluate.set_defaults(run=_eval_pred)


def _add_eval_live(add_command) -> None:
    live = add_command(
        "eval-live", help="open-loop prediction metrics on scenes recorded as the planner records them (IDM ego)"
    )
    live.add_argument("--scenario", required=True, choices=list(SCENARIOS), help="the scenario to record")
    live.add_argument("--episodes", type=int, default=5, help="episodes to record")
    live.add_argument("--seed", type=int, default=2, help="traffic seed, as for generate; the default is the test split's (0 trains, 1 validates)")
    live.add_argument("--lanes", help="highway/exit: lane counts to draw from, e.g. 4")
    live.add_argument("--density", help="highway/exit: vehicles_density range LOW,HIGH")
    live.add_argument("--every", type=int, default=10, help="steps between scored instants")
    live.add_argument("--forecast-range", type=float, help="agents this close to the ego are forecast [m] (default: the planner's)")
    live.add_argument(
        "--traffic", choices=["drawn", "default"], default="drawn",
        help="drawn: traffic drawn as generate draws it (default); default: highway-env's own config and drivers",
    )  # fmt: skip
    live.add_argument("--weights", type=Path, help="weights file (default: the shipped weights)")
    live.add_argument(
        "--conditioning", action="store_true",
        help="score the same scenes unconditioned, conditioned on the ego's actual future (Scene.ego_plan), and, at junction "
             "entries (intersection, roundabout), on a forked counterfactual where the ego stops before the entry",
    )  # fmt: skip
    live.add_argument("--predictors", help="with --conditioning: predictors to score, of tnt,cv (default: both)")
    live.add_argument("--json", type=Path, help="write the full report here")
    live.add_argument("--quiet", action="store_true", help="no progress bar")
    live.set_defaults(run=_eval_live)


def _add_calibrate(add_command) -> None:
    calibration = add_command(
        "calibrate", help="fit TNT's mode temperature and position errors on live validation scenes, write the weights with them"
    )
    calibration.add_argument("--weights", type=Path, help="weights file (default: the shipped weights)")
    calibration.add_argument("--out", type=Path, required=True, help="the calibrated weights file to write")
    calibration.add_argument("--seed", type=int, default=1, help="traffic seed; the default is the validation split's; the test split's 2 is refused")
    calibration.add_argument("--json", type=Path, help="write the calibration report here")
    calibration.add_argument("--quiet", action="store_true", help="no progress bar")
    calibration.set_defaults(run=_calibrate)


def _add_drive(add_command) -> None:
    drive = add_command("drive", help="closed-loop episodes: the MPC with a predictor, or the IDM ego")
    drive.add_argument("--scenario", required=True, choices=list(SCENARIOS), help="the scenario to drive")
    drive.add_argument("--episodes", type=int, default=10, help="episodes, seeds SEED .. SEED + EPISODES - 1")
    drive.add_argument("--seed", type=int, default=0, help="first seed; episode i uses seed + i for every policy. Planner choices were made on 0-299; BENCHMARKS.md's rows use 1000+")
    drive.add_argument("--predictor", choices=["tnt", "cv", "oracle", "none"], help="the MPC's predictor (default: tnt; none: agents stand still)")
    drive.add_argument("--policy", choices=["mpc", "idm"], default="mpc", help="idm: highway-env's own IDM/MOBIL ego")
    drive.add_argument("--weights", type=Path, help="TNT weights (default: the shipped ones)")
    _add_engine_arguments(drive)
    drive.add_argument("--json", type=Path, help="write per-episode and aggregate metrics here")
    drive.add_argument("--video", type=Path, help="write one video per episode into this folder")
    drive.add_argument("--video-format", choices=["gif", "mp4"], default="gif", help="with --video")
    _planner_arguments(drive)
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
    _planner_arguments(sweep)
    sweep.add_argument("--weights", type=Path, help="TNT weights (default: the shipped ones)")
    _add_engine_arguments(sweep)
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


def _add_bench(add_command) -> None:
    from tnt_plan.evaluate.bench.commands import add_benchmarks

    bench = add_command("bench", help="benchmarks: one subcommand each, with its own options (BENCHMARKS.md)")
    add_benchmarks(bench.add_subparsers(dest="benchmark_name", required=True), HelpFormatter, run=_bench)


def _add_plot(add_command) -> None:
    plot = add_command("plot", help="figures from training histories and benchmark reports")
    plot.add_argument("what", choices=["learning-curve", "latency", "planner-time", "qp", "reliability", "degradation"], help="the figure")
    plot.add_argument(
        "inputs", type=Path, nargs="+",
        help="learning-curve: OUT.history.json or OUT.state of train; latency: bench latency --json; "
        "planner-time: drive --json reports of the MPC; qp: bench qp --json; reliability: eval-live or eval-pred --json reports; "
        "degradation: the drive reports in a fault-sweep's --work folder",
    )  # fmt: skip
    plot.add_argument("--out", type=Path, required=True, help="the figure to write, in the format its suffix names: .png, .jpg, .pdf or .svg")
    plot.add_argument("--title", help="learning-curve: the figure's title")
    plot.set_defaults(run=_plot)


def _add_inspect(add_command) -> None:
    inspect = add_command("inspect", help="summarise a data folder written by generate")
    inspect.add_argument("data", type=Path, help="a data folder written by generate")
    inspect.add_argument("--show", type=int, default=5, help="number of sample windows to describe")
    inspect.set_defaults(run=_inspect)


def _version() -> str:
    from importlib import metadata

    try:
        return f"%(prog)s {metadata.version('tnt-plan')}"
    except metadata.PackageNotFoundError:  # a checkout run through PYTHONPATH
        return "%(prog)s: version unknown (not installed: pip install -e .)"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="tnt-plan", description="Prediction-aware motion planning with TNT and MPC.")
    parser.add_argument("--version", action="version", version=_version())
    commands = parser.add_subparsers(dest="command", required=True)
    add_command = functools.partial(commands.add_parser, formatter_class=HelpFormatter)

    for add in (_add_generate, _add_train, _add_eval_pred, _add_eval_live, _add_calibrate, _add_drive, _add_fault_sweep, _add_drive_report,
                _add_bench, _add_plot, _add_inspect):  # fmt: skip
        add(add_command)
    return parser


RESUMABLE = ("generate", "train", "drive", "fault-sweep")  # commands that keep finished work and pick it up again


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    args.argv = [str(item) for item in argv]
    try:
        return args.run(args)
    except ValueError as error:
        message = " ".join(str(error).split())  # one line, whatever the message held (a library's own text may not)
        print(f"tnt-plan {args.command}: error: {message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        then = "; the same command resumes where it stopped" if args.command in RESUMABLE else ""
        print(f"\ntnt-plan {args.command}: interrupted{then}", file=sys.stderr)
        return 130  # 128 + SIGINT, as a shell reports it


if __name__ == "__main__":
    sys.exit(main())
