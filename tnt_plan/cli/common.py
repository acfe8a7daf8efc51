"""What several commands share: the command line as reports record it, the engine and planner options, the help format."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tnt_plan import engines


def command_line() -> str:
    """This process's command line, as the JSON reports record it."""
    return "tnt-plan " + " ".join(sys.argv[1:])


def traffic_ranges(args: argparse.Namespace) -> dict | None:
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


def add_engine_arguments(parser: argparse.ArgumentParser, unit: str = "episodes") -> None:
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


def planner_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--planner-config", type=Path, metavar="FILE",
                        help="the MPC's PlannerConfig as TOML: top-level fields and one table per part ([lanes], [collision], ...)")
    parser.add_argument("--set", action="append", default=[], metavar="PATH=VALUE",
                        help="one planner setting, e.g. --set lanes.headway=1.5 (repeatable; applied after --planner-config)")
