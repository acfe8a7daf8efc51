"""The live view of eval-pred: scenes recorded as the planner records them, real TNT and baselines."""

import pytest

from predictor import TNT
from tnt_plan.cli import main
from tnt_plan.evaluate.prediction.open_loop import evaluate_live, format_report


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
    # The calibration of the same forecasts: every mode of every window in the reliability bins, the position errors
    # of the shipped weights in the likelihood, quantiles that grow with the horizon.
    calibration = entry["calibration"]
    assert sum(calibration["reliability"]["counts"]) == 6 * entry["windows"] and 0 <= calibration["reliability"]["ece"] <= 1
    assert calibration["nll_std"] == "forecast" and calibration["count"] == entry["windows"]
    top = calibration["errors"]["along"][2]
    assert top is not None and top[1][-1] > top[1][0] and top[1][-1] >= top[0][-1]
    likeliest = calibration["likeliest"]
    assert sum(likeliest["counts"]) == entry["windows"] and 0 <= likeliest["ece"] <= 1 and 0 <= calibration["brier"] <= 2
    # Within 2 m is what the miss rate counts: the likeliest mode can hit no more often than some mode does.
    assert likeliest["hit_rate"] <= 1 - tnt6["miss_rate"] + 1e-9 and likeliest["hit_rate"] == pytest.approx(1 - tnt1["miss_rate"])
    assert "likeliest mode p" in format_report(report) and "Brier" in format_report(report)
    # Where the misses lie (predictor.metrics.along_path_misses), for every predictor of the view.
    along = entry["along_path"]
    assert set(along) == {"tnt_k1", "tnt_k6", "constant_velocity", "constant_speed_lane"}
    for name in along:
        metrics = entry[name]["all"]
        assert along[name]["count"] == entry["windows"] and along[name]["misses"] == round(metrics["miss_rate"] * entry["windows"])
        assert along[name]["behind"] <= along[name]["along"] <= along[name]["misses"]
    assert "misses along the closest mode's path" in format_report(report)


def test_reliability_plot_of_live_reports(tmp_path):
    import json

    report = evaluate_live(TNT(), "merge", episodes=1, seed=3, every=10, progress=False)
    (tmp_path / "merge.json").write_text(json.dumps(report))
    assert main(["plot", "reliability", str(tmp_path / "merge.json"), "--out", str(tmp_path / "r.png")]) == 0
    assert (tmp_path / "r.png").stat().st_size > 10_000
    del report["scenarios"]["merge"]["calibration"]["likeliest"]  # a report from before the likeliest mode was measured
    (tmp_path / "old.json").write_text(json.dumps(report))
    assert main(["plot", "reliability", str(tmp_path / "old.json"), "--out", str(tmp_path / "o.png")]) == 2


def test_default_traffic_is_highway_envs_own():
    import numpy as np

    from tnt_plan.highway.datagen import sample_traffic

    assert sample_traffic("roundabout", np.random.default_rng(0), default=True) == {"duration": 15, "speed_spread": 0.0}
    drawn = sample_traffic("highway", np.random.default_rng(0), {"lanes_count": [4], "vehicles_density": [2.0, 2.0]}, default=True)
    assert drawn["lanes_count"] == 4 and drawn["vehicles_density"] == 2.0 and "other_vehicles_type" not in drawn
    with pytest.raises(ValueError, match="ranges"):
        sample_traffic("merge", np.random.default_rng(0), {"lanes_count": [2]}, default=True)


def test_live_view_refuses_bad_settings(capsys):
    with pytest.raises(ValueError, match="episodes"):
        evaluate_live(TNT(), "merge", episodes=0, seed=0)
    assert main(["eval-live", "--scenario", "highway", "--density", "1.0", "--quiet"]) == 2
    assert "LOW,HIGH" in capsys.readouterr().err
