"""Drive reports on disk: the reproducible report and, beside it, its wall-clock timings.

Two runs of the same episodes give the same collisions, speeds and forecasts, but not the same
planner times. So ``tnt-plan drive --json OUT`` writes OUT without them, reproducible byte for
byte (an interrupted run resumed gives the file an uninterrupted one gives), and the timings to
``timings_path(OUT)`` (``write_report``). Readers put them back together (``load_report``).
Each episode's step-by-step trace (``loop.trace``) goes to ``traces_path(OUT)``, one line of JSON, read only by what
draws one episode (``load_traces``).
The tables and figures drawn from these reports are ``tnt_plan.evaluate.report``'s.
"""

from __future__ import annotations

import json
from pathlib import Path

from tnt_plan.io import read_json, write_json

TIMING_KEYS = ("planner_time_median", "planner_time_p99", "plan_time_median", "plan_time_p99", "real_time_factor")
REPORT_KEYS = ("scenario", "policy", "predictor", "aggregate", "episodes")
WHAT = "a drive report (tnt-plan drive --json)"


def timings_path(report: Path) -> Path:
    """Where the wall-clock timings of the drive report ``report`` go."""
    report = Path(report)
    return report.with_name(report.name.removesuffix(".json") + ".timings.json")


def traces_path(report: Path) -> Path:
    """Where the episodes' step-by-step traces of the drive report ``report`` go."""
    report = Path(report)
    return report.with_name(report.name.removesuffix(".json") + ".traces.json")


def split_traces(report: dict) -> tuple[dict, dict]:
    """A drive report without its episodes' traces, and the traces {seed: trace} of those that have one."""
    traces = {str(e["seed"]): e["trace"] for e in report["episodes"] if e.get("trace") is not None}
    return {**report, "episodes": [{k: v for k, v in e.items() if k != "trace"} for e in report["episodes"]]}, traces


def load_traces(report: Path) -> dict[str, dict]:
    """The traces {seed: trace} beside the drive report ``report``; ValueError naming the file if it is missing or not one."""
    path = traces_path(report)
    if not path.exists():
        raise ValueError(f"{report} has no traces file ({path.name}): reports from before the traces, or whose traces were deleted, "
                         "have none; drive its episodes again into a new --json")  # fmt: skip
    traces = read_json(path, f"the traces of {report}")
    if not isinstance(traces, dict) or not all(isinstance(trace, dict) and "time" in trace for trace in traces.values()):
        raise ValueError(f"{path} is not a traces file: an object of {{seed: trace}} with each trace's time and series")
    return traces


def report_paths(paths) -> list[Path]:
    """The drive reports among ``paths``, as a shell glob such as ``runs/drive/*.json`` names them:
    a timings or traces file is read with its report, so one whose report is also given is left out."""
    paths = [Path(p) for p in paths]
    companions = {timings_path(p) for p in paths} | {traces_path(p) for p in paths}
    return [p for p in paths if p not in companions]


def split_timings(report: dict) -> tuple[dict, dict]:
    """A drive report without its wall-clock fields, and those fields: {"aggregate": {...}, "episodes": {seed: {...}}}."""
    # Only the keys a report has: one written before a timing key existed keeps its shape.
    timings = {"aggregate": {k: report["aggregate"][k] for k in TIMING_KEYS if k in report["aggregate"]},
               "episodes": {str(e["seed"]): {k: e[k] for k in TIMING_KEYS if k in e} for e in report["episodes"]}}  # fmt: skip
    reproducible = {
        **report,
        "aggregate": {k: v for k, v in report["aggregate"].items() if k not in TIMING_KEYS},
        "episodes": [{k: v for k, v in e.items() if k not in TIMING_KEYS} for e in report["episodes"]],
    }
    return reproducible, timings


def merge_timings(report: dict, timings: dict | None) -> dict:
    """The report with its timings put back (None for any it has no timing of, e.g. its timings file is gone)."""
    if not timings:
        return {
            **report,
            "aggregate": {**dict.fromkeys(TIMING_KEYS), **report["aggregate"]},
            "episodes": [{**dict.fromkeys(TIMING_KEYS), **e} for e in report["episodes"]],
        }
    per_episode = timings.get("episodes", {})
    return {
        **report,
        "aggregate": {**dict.fromkeys(TIMING_KEYS), **timings.get("aggregate", {}), **report["aggregate"]},
        "episodes": [{**per_episode.get(str(e["seed"]), dict.fromkeys(TIMING_KEYS)), **e} for e in report["episodes"]],
    }


def write_report(path: Path, report: dict) -> None:
    """The report at ``path`` without its timings and traces, and those beside it (``timings_path``, ``traces_path``)."""
    reproducible, traces = split_traces(report)
    reproducible, timings = split_timings(reproducible)
    # First: a report is never left without the timings and traces of its episodes.
    write_json(timings_path(path), timings)
    if traces:
        write_json(traces_path(path), traces, indent=None)  # some 10 numbers a step: one line, a fifth of the size
    write_json(path, reproducible)


def load_report(path: Path) -> dict:
    """A ``drive --json`` report with its timings put back; ValueError naming the file if it is not one."""
    report = read_json(path, WHAT)
    if not isinstance(report, dict):
        raise ValueError(f"{path} is not a drive report: it holds a {type(report).__name__}, not an object")
    missing = [key for key in REPORT_KEYS if key not in report]
    if missing:
        raise ValueError(f"{path} is not a drive report: no {', '.join(missing)}")
    if not isinstance(report["aggregate"], dict) or not isinstance(report["episodes"], list) or not all(
        isinstance(e, dict) and "seed" in e for e in report["episodes"]
    ):
        raise ValueError(f"{path} is not a drive report: its aggregate must be an object and its episodes objects with a seed")
    timings = timings_path(path)
    if not timings.exists():  # reports from before the timings had a file of their own hold them inline
        return report
    try:
        held = json.loads(timings.read_text())
        if not isinstance(held, dict) or not isinstance(held.get("aggregate", {}), dict) or not isinstance(held.get("episodes", {}), dict):
            raise ValueError("not an object of aggregate and episodes timings")
        return merge_timings(report, held)
    except (OSError, UnicodeDecodeError, ValueError, AttributeError) as error:  # json's errors are ValueErrors
        raise ValueError(f"{timings} is not a readable timings file of {path} ({error}); delete it (the timings are then unknown)") from None


def load_reports(paths) -> list[dict]:
    """The drive reports a shell glob names (``runs/drive/*.json``), each with its timings; the timings files themselves are not reports."""
    return [load_report(path) for path in report_paths(paths)]
