"""The live view of eval-pred: scenes recorded as the planner records them, real TNT and baselines."""

import pytest

from predictor import TNT
from tnt_plan.cli import main
from tnt_plan.evaluate.prediction import evaluate_live, format_report


def test_live_view_scores_the_agents_near_the_ego_against_what_they_did():
    report = evaluate_live(TNT(), "merge", episodes=1, seed=3, every=10, progress=False)
    assert report["view"] == "live" and report["settings"]["forecast_range"] == 60.0
    entry = report["scenarios"]["merge"]
    assert entry["windows"] > 20
    tnt1, tnt6, cv = entry["tnt_k1"]["all"], entry["tnt_k6"]["all"], entry["constant_velocity"]["all"]
    assert tnt1["count"] == tnt6["count"] == cv["count"] == entry["windows"]
    assert tnt6["min_fde"] <= tnt1["min_fde"] and 0.0 < tnt6["min_fde"] < cv["min_fde"], "six modes beat one, TNT beats CV on merge"
    assert "TNT K=6" in format_report(report) and "per stage" not in format_report(report)
    narrower = evaluate_live(TNT(), "merge", episodes=1, seed=3, every=10, forecast_range=20.0, progress=False)
    assert 0 < narrower["scenarios"]["merge"]["windows"] < entry["windows"]


def test_live_view_refuses_bad_settings(capsys):
    with pytest.raises(ValueError, match="episodes"):
        evaluate_live(TNT(), "merge", episodes=0, seed=0)
    assert main(["eval-live", "--scenario", "highway", "--density", "1.0", "--quiet"]) == 2
    assert "LOW,HIGH" in capsys.readouterr().err
