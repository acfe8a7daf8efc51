"""A drive cell's identity: what a report must match before it is extended (the episodes themselves: test_closed_loop)."""

import pytest

from planner import PlannerConfig
from tnt_plan.evaluate.loop.drive_cell import DriveCell, drive_cell
from tnt_plan.evaluate.loop.faults import FaultSettings


def test_the_identity_counts_every_setting_that_changes_the_episodes():
    base = DriveCell("highway", "mpc", "cv")
    assert base.identity() == DriveCell("highway", "mpc", "cv", planner=PlannerConfig().to_dict()).identity()  # {} is the default config
    for other in (DriveCell("highway", "mpc", "cv", planner={"lanes": {"headway": 1.5}}), DriveCell("highway", "mpc", "cv", tracker=False),
                  DriveCell("highway", "mpc", "cv", faults=FaultSettings(dropout=0.1)), DriveCell("merge", "mpc", "cv")):  # fmt: skip
        assert other.identity() != base.identity()
    assert DriveCell("highway", "idm", "tnt").predictor == "none"  # the IDM ego has no predictor


def test_a_report_from_before_the_recorded_config_reads_as_its_tree_on_the_defaults():
    old = {"scenario": "highway", "policy": "mpc", "predictor": "cv", "max_branches": 4, "risk": 0.5}
    assert DriveCell.identity_of(old) == DriveCell("highway", "mpc", "cv", planner={"max_branches": 4, "tree": {"risk": 0.5}}).identity()


def test_bad_cells_and_counts_are_refused():
    with pytest.raises(ValueError, match="did you mean headway"):
        DriveCell("highway", planner={"lanes": {"headwy": 1.0}})
    with pytest.raises(ValueError, match="episodes must be >= 1"):
        drive_cell(DriveCell("highway", "mpc", "cv"), 0, 1000)


def test_a_report_of_an_older_format_is_not_extended(tmp_path):
    """Issue 40 changed what completed means and the TTC: a report from before is redriven, not mixed with new episodes."""
    import json

    from tnt_plan.evaluate.loop.drive_cell import REPORT_FORMAT

    out = tmp_path / "merge.json"
    cell = DriveCell("merge", "idm", "none")
    report = drive_cell(cell, 1, 7, out=out, progress=False)
    assert report["format"] == REPORT_FORMAT == json.loads(out.read_text())["format"]
    assert "arrived" in report["episodes"][0] and "arrival_rate" in report["aggregate"]
    old = json.loads(out.read_text())
    del old["format"]  # as every report written before the format was recorded
    out.write_text(json.dumps(old))
    with pytest.raises(ValueError, match="report format 1.*delete it"):
        drive_cell(cell, 2, 7, out=out, progress=False)
    out.unlink()
    (tmp_path / "merge.json.partial").write_text(json.dumps({k: v for k, v in report["episodes"][0].items() if k != "arrived"}) + "\n")
    with pytest.raises(ValueError, match="before report format 2"):
        drive_cell(cell, 2, 7, out=out, progress=False)


def test_each_episode_trace_goes_beside_the_report_and_an_extended_report_keeps_them(tmp_path):
    """The report stays reproducible without the per-step traces (they would double its size); plot episode reads them."""
    import json

    from tnt_plan.evaluate.loop.reports import load_traces, traces_path

    out = tmp_path / "merge.json"
    cell = DriveCell("merge", "idm", "none")
    first = drive_cell(cell, 1, 7, out=out, progress=False)["episodes"][0]
    assert "trace" not in out.read_text()
    trace = load_traces(out)["7"]
    assert len(trace["time"]) == first["steps"] + 1 and len(trace["acceleration"]) == first["steps"]
    assert trace["junction"] == [None] * first["steps"]  # the IDM ego has no plan to decide with
    drive_cell(cell, 2, 7, out=out, progress=False)  # extended by seed 8: seed 7 is not redriven, and keeps its trace
    traces = json.loads(traces_path(out).read_text())
    assert sorted(traces) == ["7", "8"] and traces["7"] == trace
    traces_path(out).unlink()
    with pytest.raises(ValueError, match="no traces file"):
        load_traces(out)
