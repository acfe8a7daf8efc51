"""Rows of BENCHMARKS.md drive again from their reports alone: the report's cell and its recorded planner config.

A report from before the config was recorded reads as its tree on today's defaults (``recorded_planner_config``). The
episodes come back with the same collisions, steps and outcomes; the continuous figures to 1e-6 relative, since the
ONNX Runtime kernels of another CPU may round the network's last bits differently.
"""

import json
import math
from pathlib import Path

import pytest

from tnt_plan.evaluate.loop.drive_cell import DriveCell, drive_cell, recorded_planner_config
from tnt_plan.evaluate.loop.faults import FaultSettings

REPORTS = Path(__file__).resolve().parents[1] / "docs" / "results" / "drive"


def same(recorded, again, path="episode"):
    if isinstance(recorded, dict):
        assert isinstance(again, dict) and set(recorded) <= set(again), path
        for key in recorded:
            same(recorded[key], again[key], f"{path}.{key}")
    elif isinstance(recorded, list):
        assert isinstance(again, list) and len(again) == len(recorded), path
        for i, (a, b) in enumerate(zip(recorded, again)):
            same(a, b, f"{path}[{i}]")
    elif isinstance(recorded, float) and not isinstance(again, bool):
        assert math.isclose(recorded, again, rel_tol=1e-6, abs_tol=1e-9), f"{path}: {recorded} != {again}"
    else:
        assert recorded == again, f"{path}: {recorded!r} != {again!r}"


@pytest.mark.parametrize("name", ["intersection_mpc_cv", "highway_mpc_tnt", "roundabout_idm"])
def test_a_scoreboard_row_drives_again_from_its_report_alone(name):
    report = json.loads((REPORTS / f"{name}.json").read_text())  # the reproducible part: no timings
    cell = DriveCell(report["scenario"], report["policy"], report["predictor"], report.get("weights"), FaultSettings(**report["faults"]),
                     tracker=report["tracker"], planner=recorded_planner_config(report))  # fmt: skip
    assert cell.identity() == DriveCell.identity_of(report), "the report names other weights than the shipped ones"
    assert report.get("weights_sha256") == cell.weights_sha256
    episode = report["episodes"][0]
    again = json.loads(json.dumps(drive_cell(cell, 1, episode["seed"], progress=False)["episodes"][0]))
    same(episode, again)
