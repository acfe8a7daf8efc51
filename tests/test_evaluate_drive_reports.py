"""Drive reports on disk: the timings split off and put back."""

import json
from pathlib import Path

from tnt_plan.evaluate.report.drive_reports import TIMING_KEYS, merge_timings, split_timings, timings_path

REPORT = Path(__file__).resolve().parents[1] / "docs" / "results" / "drive" / "merge_mpc_cv.json"


def test_split_then_merge_gives_the_report_back():
    # The report on disk has no timings (drive writes them beside it): the whole one is the two merged.
    report = merge_timings(json.loads(REPORT.read_text()), json.loads(timings_path(REPORT).read_text()))
    assert report["aggregate"]["planner_time_median"] is not None
    reproducible, timings = split_timings(report)
    assert not any(key in reproducible["aggregate"] for key in TIMING_KEYS)
    assert not any(key in episode for episode in reproducible["episodes"] for key in TIMING_KEYS)
    assert merge_timings(reproducible, json.loads(json.dumps(timings))) == report  # through JSON: the seeds become strings


def test_lost_timings_read_as_unknown():
    reproducible, _ = split_timings(json.loads(REPORT.read_text()))
    merged = merge_timings(reproducible, None)
    assert merged["aggregate"]["planner_time_median"] is None and all(e["real_time_factor"] is None for e in merged["episodes"])


def test_the_timings_file_sits_beside_its_report():
    assert timings_path(Path("runs/cell.json")) == Path("runs/cell.timings.json")
    assert timings_path(Path("cell")) == Path("cell.timings.json")


def test_report_paths_leave_out_the_timings_files_of_reports_given_beside_them():
    from pathlib import Path

    from tnt_plan.evaluate.report.drive_reports import report_paths

    given = ["d/a.json", "d/a.timings.json", "d/b.timings.json", "d/c.json"]
    assert report_paths(given) == [Path("d/a.json"), Path("d/b.timings.json"), Path("d/c.json")]  # b's report is not given: read, and refused
