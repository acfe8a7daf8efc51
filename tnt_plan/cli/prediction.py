"""``eval-pred``, ``eval-live`` and ``calibrate``: the predictor scored open loop, and its probabilities fitted."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from tnt_plan.cli.common import add_engine_arguments, command_line, traffic_ranges
from tnt_plan.highway.envs import SCENARIOS
from tnt_plan.io import write_json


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
        subject, args.scenario, args.episodes, args.seed, ranges=traffic_ranges(args), every=args.every,
        forecast_range=args.forecast_range, progress=not args.quiet, default_traffic=args.traffic == "default",
    )  # fmt: skip
    print(format_result(report))
    if args.json:
        write_json(args.json, {"command": command_line(), **report})
    return 0


def _calibrate(args: argparse.Namespace) -> int:
    from predictor.tnt import TNT
    from tnt_plan.evaluate.prediction.calibration import calibrate, format_calibration

    model = TNT() if args.weights is None else TNT.load(args.weights)
    calibrated, report = calibrate(model, seed=args.seed, progress=not args.quiet, command=command_line())
    print(format_calibration(report))
    calibrated.save(args.out)
    if args.json:
        write_json(args.json, {"command": command_line(), **report})
    return 0


def _add_eval_pred(add_command) -> None:
    evaluate = add_command("eval-pred", help="open-loop prediction metrics of TNT and the baselines")
    evaluate.add_argument("--data", type=Path, nargs="+", required=True, help="data folders written by generate (the test seeds)")
    evaluate.add_argument("--weights", type=Path, help="weights file (default: the shipped weights)")
    evaluate.add_argument("--json", type=Path, help="write the full report here")
    evaluate.add_argument("--stride", type=int, default=10, help="steps between the windows scored")
    evaluate.add_argument("--max-windows", type=int, help="score at most this many windows (default: all)")
    evaluate.add_argument("--history-noise", type=float, default=0.0, help="sigma [m] of position noise on every window's history (TNT and baselines alike)")
    add_engine_arguments(evaluate, unit="data folders")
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


def register(add_command) -> None:
    """Add this area's commands (``add_command``: the subparsers' ``add_parser``)."""
    _add_eval_pred(add_command)
    _add_eval_live(add_command)
    _add_calibrate(add_command)
