"""What the figures read: the result files told apart by kind, so that a file given to the wrong figure is named with
the figure that takes it, and the checks of the fields a figure draws."""

from __future__ import annotations

import math
from collections.abc import Iterable
from pathlib import Path

from tnt_plan.evaluate.loop.reports import REPORT_KEYS, load_report, report_paths
from tnt_plan.io import read_json

# kind: (what it is, what writes it, what draws it)
KINDS = {
    "drive": ("a drive report", "tnt-plan drive --json", "tnt-plan plot planner-time, plot degradation, plot episode and drive-report --plot draw it"),
    "latency": ("a predict latency result", "tnt-plan bench latency --json", "tnt-plan plot latency draws it"),
    "qp": ("a QP solver benchmark", "tnt-plan bench qp --json", "tnt-plan plot qp draws it"),
    "evaluation": ("an evaluation report", "tnt-plan eval-live or eval-pred --json", "tnt-plan plot reliability draws it"),
    "history": ("a training history", "train's OUT.history.json or OUT.state", "tnt-plan plot learning-curve draws it"),
    "sweep": ("a fault-sweep summary", "tnt-plan fault-sweep --json", "no figure draws it (plot degradation takes the drive reports in its --work)"),
}


def describe(kind: str) -> str:
    """"a drive report (tnt-plan drive --json)"."""
    what, made_by, _ = KINDS[kind]
    return f"{what} ({made_by})"


def kind_of(content) -> str | None:
    """Which of ``KINDS`` a file's JSON content is, by the keys only that kind has; None where it is none of them."""
    if isinstance(content, list):
        return "history" if content and all(isinstance(r, dict) and "epoch" in r for r in content) else None
    if not isinstance(content, dict):
        return None
    if all(key in content for key in REPORT_KEYS):
        return "drive"
    if "history" in content:
        return "history"
    if "solvers" in content:
        return "qp"
    if "goals" in content and "cells" in content:
        return "sweep"
    if "scenarios" in content and "num_targets" in content:
        return "evaluation"
    # The series of a latency result: {agent count: {"median_ms": ...}} (tnt, constant_velocity, ...).
    if any(isinstance(t, dict) and t and all(isinstance(v, dict) and "median_ms" in v for v in t.values()) for t in content.values()):
        return "latency"
    return None


def check_kind(content, kind: str, path: str | Path) -> None:
    """A ValueError naming the file, what it is and what draws it, if ``content`` is a known kind other than ``kind``."""
    found = kind_of(content)
    if found is not None and found != kind:
        raise ValueError(f"{path} is {describe(found)}, not {describe(kind)}: {KINDS[found][2]}")


def read_input(path: str | Path, kind: str):
    """The JSON of ``path``, refused in one sentence if it is empty, not JSON, or a file of another kind."""
    content = read_json(path, describe(kind))
    check_kind(content, kind, path)
    return content


def drive_reports(paths: Iterable[str | Path]) -> list[dict]:
    """The drive reports a shell glob names, each with its timings (``loop.reports.load_reports``), a file of another
    kind refused by name."""
    reports = []
    for path in report_paths(paths):
        read_input(path, "drive")
        reports.append(load_report(path))
    return reports


def require(mapping, keys: Iterable[str], what: str) -> None:
    if not isinstance(mapping, dict):
        raise ValueError(f"{what} is a {type(mapping).__name__}, not a dict")
    missing = [k for k in keys if k not in mapping]
    if missing:
        raise ValueError(f"{what} lacks {', '.join(repr(k) for k in missing)}")


def number(value, what: str, optional: bool = False, positive: bool = False) -> float | None:
    """``value`` as a finite float, or a ValueError naming ``what`` (None passes where ``optional``)."""
    if value is None and optional:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or (positive and value <= 0):
        raise ValueError(f"{what} is {value!r}, not a {'positive ' if positive else ''}finite number")
    return float(value)
