"""Drive reports on disk: the timings split off and put back."""

import json
from pathlib import Path

from tnt_plan.evaluate.loop.reports import TIMING_KEYS, merge_timings, split_timings, timings_path

REPORT = Path(__file__).resolve().parents[1] / "docs" / "results" / "drive" / "roundabout_mpc_cv.json"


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

    from tnt_plan.evaluate.loop.reports import report_paths

    given = ["d/a.json", "d/a.timings.json", "d/b.timings.json", "d/c.json"]
    assert report_paths(given) == [Path("d/a.json"), Path("d/b.timings.json"), Path("d/c.json")]  # b's report is not given: read, and refused


def _report(scenario: str, aggregate: dict) -> dict:
    base = {"episodes": 10, "collision_rate": 0.1, "at_fault_collision_rate": 0.1, "background_collision_rate": 0.0, "off_road_rate": 0.0,
            "completion_rate": 0.8, "mean_speed": 10.0, "mean_distance": 100.0, "mean_rms_jerk": 1.0, "max_lateral_acceleration": 1.0,
            "min_gap": 1.0, "planner_time_median": None, "planner_time_p99": None, "fallbacks": 0, "real_time_factor": None,
            "prediction_min_ade": None, "prediction_min_fde": None}  # fmt: skip
    return {"scenario": scenario, "policy": "idm", "predictor": "none", "aggregate": {**base, **aggregate}}


def test_the_table_says_what_completed_arrived_and_the_ttc_mean():
    from tnt_plan.evaluate.report.drive_reports import TABLE_HEADER, format_table

    new = {"arrival_rate": 0.8, "time_to_arrive_median": 11.25, "time_to_arrive_mean": 11.0,
           "ttc_below_bound_episode_rate": 0.3, "ttc_below_bound_step_rate": 0.012, "min_ttc": 0.4}  # fmt: skip
    no_goal = {**new, "arrival_rate": None, "time_to_arrive_median": None, "time_to_arrive_mean": None}
    old = {"min_ttc": 1.9e4, "mean_min_ttc": 28.0}  # a report from before issue 40: unbounded minima, no arrival
    table = format_table([_report("intersection", new), _report("highway", no_goal), _report("intersection", old)])
    lines = table.splitlines()
    header = lines.index(TABLE_HEADER)
    notes, rows = lines[:header], lines[header + 2 :]
    assert "TTC < 0.95 s: episodes / steps" in TABLE_HEADER and "min TTC" not in TABLE_HEADER
    assert notes[0].startswith("completed: intersection: arrived before the time limit") and "highway: ran to the time limit" in notes[0]
    assert "intersection: 25 m down its destination's exit lane" in notes[1] and "highway: no goal" in notes[1]
    assert "0.1 s up to 3 s" in notes[2]
    assert "| 80 % | 80 % (11.2 s) |" in rows[0] and "| 30 % / 1.2 % |" in rows[0]
    assert "| 80 % | - |" in rows[1], "no goal: no arrival"
    assert "| 80 % (older rule) | n/a |" in rows[2] and "28" not in rows[2].split("|")[13], "an old report: n/a, never its mean of minima"
    assert all(len(row.split("|")) == len(TABLE_HEADER.split("|")) for row in rows)


def test_the_table_and_summary_show_the_forced_brakes_and_older_reports_read_as_na():
    from tnt_plan.evaluate.report.drive_reports import TABLE_HEADER, format_summary, format_table

    new = {"forced_brake_episode_rate": 0.2, "forced_brakes_per_minute": 1.5}
    table = format_table([_report("intersection", new), _report("intersection", {})])
    lines = table.splitlines()
    header = lines.index(TABLE_HEADER)
    rows = lines[header + 2 :]
    column = TABLE_HEADER.split("|").index(" forced brakes: episodes / per min ")
    assert rows[0].split("|")[column] == " 20 % / 1.50 " and rows[1].split("|")[column] == " n/a ", "a report from before the figure: n/a"
    assert any(note.startswith("forced brakes: another car braking harder than 3 m/s^2") for note in lines[:header])
    assert all(len(row.split("|")) == len(TABLE_HEADER.split("|")) for row in [lines[header + 1], *rows])
    summary = format_summary({"forced_brake_episode_rate": 0.25, "forced_brakes_per_minute": 2.0, "fallbacks": 0})
    assert "25.0 %" in summary and "2 per minute driven" in summary


def test_the_traces_split_off_and_sit_beside_their_report():
    from tnt_plan.evaluate.loop.reports import split_traces, traces_path

    report = {"aggregate": {}, "episodes": [{"seed": 3, "steps": 2, "trace": {"time": [0.0, 0.1]}}, {"seed": 4, "steps": 1}]}
    reproducible, traces = split_traces(report)
    assert reproducible["episodes"] == [{"seed": 3, "steps": 2}, {"seed": 4, "steps": 1}] and traces == {"3": {"time": [0.0, 0.1]}}
    assert traces_path(Path("runs/cell.json")) == Path("runs/cell.traces.json")
    from tnt_plan.evaluate.loop.reports import report_paths

    assert report_paths(["d/a.json", "d/a.traces.json"]) == [Path("d/a.json")]  # a glob's traces file is read with its report
