"""scripts/risk_curve.py: one point per drive report, and a clear error for a report without episodes."""

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
from risk_curve import point  # noqa: E402

RISK = Path(__file__).resolve().parents[1] / "docs" / "results" / "junction" / "risk" / "risk_0.3.json"


def test_a_report_gives_its_risk_and_rates():
    p = point(RISK)
    report = json.loads(RISK.read_text())
    assert p["risk"] == report["planner_config"]["junction"]["risk"] == 0.3
    assert p["n"] == len(report["episodes"]) and 0 <= p["collisions"] <= 1 and 0 <= p["arrived"] <= 1


def test_a_report_without_episodes_is_refused(tmp_path):
    empty = tmp_path / "empty.json"
    empty.write_text(json.dumps({**json.loads(RISK.read_text()), "episodes": []}))
    with pytest.raises(ValueError, match="without episodes"):
        point(empty)
