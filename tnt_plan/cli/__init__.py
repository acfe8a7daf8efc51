"""The ``tnt-plan`` command: a parser per command and a short handler that calls one library function and prints.

One module per area: ``data`` (generate, inspect, train), ``prediction`` (eval-pred, eval-live, calibrate),
``closed_loop`` (drive, fault-sweep, drive-report), ``bench``, ``figures`` (plot); ``common`` holds what they share.
A caller's bad input is a ``ValueError``, printed as one line with exit status 2 (docs/design.md).
"""

from __future__ import annotations

import argparse
import functools
import sys

from tnt_plan.cli import bench, closed_loop, data, figures, prediction
from tnt_plan.cli.closed_loop import planner_config_of
from tnt_plan.cli.common import HelpFormatter

__all__ = ["build_parser", "main", "planner_config_of"]
AREAS = (data, prediction, closed_loop, bench, figures)  # the order of the commands in --help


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

    for area in AREAS:
        area.register(add_command)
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
