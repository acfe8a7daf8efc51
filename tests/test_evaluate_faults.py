"""Fault injection: seeded and repeatable, noise and dropout on the scene, late and failing predictors, failing QPs."""

import json

import numpy as np
import pytest
from conftest import recorded_scenes

from planner import Planner
from tnt_plan.cli import main
from tnt_plan.evaluate.loop.faults import Faults, FaultSettings, FaultyPredictor, InjectedFailure
from tnt_plan.forecast import ConstantVelocity


@pytest.fixture(scope="module")
def scenes():
    """20 consecutive recorded highway scenes."""
    return recorded_scenes(seed=2, steps=20)


def test_the_same_seed_gives_the_same_faults_and_another_seed_others(scenes):
    settings = FaultSettings(position_noise=0.5, dropout=0.2, seed=7)
    a, b, c = Faults(settings, 1000), Faults(settings, 1000), Faults(FaultSettings(position_noise=0.5, dropout=0.2, seed=8), 1000)
    for scene in scenes[:5]:
        sa, sb, sc = a.perceive(scene), b.perceive(scene), c.perceive(scene)
        np.testing.assert_array_equal(sa.history, sb.history)
        np.testing.assert_array_equal(sa.agent_ids, sb.agent_ids)
    assert not np.array_equal(sa.history[sa.valid], sc.history[sc.valid]) or not np.array_equal(sa.agent_ids, sc.agent_ids)


def test_noise_is_drawn_once_per_observation_and_leaves_the_ego_exact(scenes):
    faults = Faults(FaultSettings(position_noise=0.5), 1000)
    first, second = faults.perceive(scenes[10]), faults.perceive(scenes[11])
    ego = first.index_of(first.ego_id)
    np.testing.assert_array_equal(first.history[ego], scenes[10].history[ego])
    # Step 10's observation is the newest column of the first scene and the one before it in the next.
    np.testing.assert_allclose(first.history[:, -1], second.history[:, -2])
    errors = np.concatenate([(faults.perceive(s).history - s.history)[:, :, :2][np.arange(len(s.agent_ids)) != ego].ravel() for s in scenes])
    assert 0.4 < errors.std() < 0.6, "sigma 0.5 m"


def test_a_missed_agent_is_not_in_the_scene_and_its_old_observations_are_invalid(scenes):
    faults = Faults(FaultSettings(dropout=0.3), 1000)
    perceived = [faults.perceive(s) for s in scenes]
    missed_now = sum(len(s.agent_ids) - len(p.agent_ids) for s, p in zip(scenes, perceived))
    others = sum(len(s.agent_ids) - 1 for s in scenes)
    assert 0.2 < missed_now / others < 0.4 and faults.counts["missed"] == missed_now
    assert all(p.ego_id in p.agent_ids for p in perceived)
    lost = seen = 0
    for scene, p in zip(scenes, perceived):
        rows = [scene.index_of(a) for a in p.agent_ids if a != p.ego_id]
        recorded, kept = scene.valid[rows, :-1], p.valid[p.agent_ids != p.ego_id, :-1]
        lost, seen = lost + np.count_nonzero(recorded & ~kept), seen + np.count_nonzero(recorded)
    assert 0.2 < lost / seen < 0.4, "past observations are missed at the same rate"


def test_late_forecasts_shifted_to_now_are_close_to_fresh_ones_and_ignored_ones_are_not(scenes):
    # Constant velocity on highway traffic: a forecast 3 steps (0.3 s) old, shifted to now, is off only
    # by what the speed changed since; used as if fresh it lags by 0.3 s of travel (~7 m at 25 m/s).
    fresh = ConstantVelocity().predict(scenes[-1])
    errors = {}
    for align in (True, False):
        late = FaultyPredictor(ConstantVelocity(), Faults(FaultSettings(latency=3, align_latency=align), 1000))
        for scene in scenes:
            forecasts = late.predict(scene)
        errors[align] = np.median([np.linalg.norm(forecasts[a].trajectories[0, 0] - fresh[a].trajectories[0, 0]) for a in forecasts])
    assert errors[True] < 0.5 and errors[False] > 3.0, errors


def test_the_predictor_fails_in_the_fraction_asked_for(scenes):
    faults = Faults(FaultSettings(predictor_failure=0.3), 1000)
    predictor = faults.predictor(ConstantVelocity())
    failed = 0
    for scene in scenes * 5:
        try:
            predictor.predict(scene)
        except InjectedFailure:
            failed += 1
    assert failed == faults.counts["predictor_failures"] and 0.15 < failed / 100 < 0.45
    plan = Planner(predictor).plan(scenes[0])  # the planner falls back to its own constant velocity
    assert plan.prediction_fault in ("", "InjectedFailure: predictor failure (injected)")


def test_an_injected_qp_failure_makes_the_planner_fall_back(scenes):
    planner = Planner(ConstantVelocity())
    faults = Faults(FaultSettings(qp_failure=0.5), 1000)
    faults.wrap_qp(planner)
    plans = [planner.plan(s) for s in scenes]
    fell_back = [p for p in plans if p.fallback]
    assert len(fell_back) == faults.counts["qp_failures"] > 0
    assert all("stopped early (injected)" in p.status for p in fell_back)


@pytest.mark.parametrize(
    "settings, match",
    [(dict(position_noise=-1.0), "position_noise"), (dict(dropout=1.0), "dropout"), (dict(latency=-1), "latency"),
     (dict(latency=1.5), "latency"), (dict(qp_failure=float("nan")), "qp_failure")],
)  # fmt: skip
def test_bad_fault_settings(settings, match):
    with pytest.raises(ValueError, match=match):
        FaultSettings(**settings)


def test_drive_with_faults_reports_them_and_keeps_cells_apart(tmp_path, capsys):
    out = tmp_path / "faulty.json"
    args = ["drive", "--scenario", "highway", "--episodes", "1", "--seed", "1000", "--predictor", "cv", "--json", str(out), "--quiet"]
    assert main([*args, "--position-noise", "0.5", "--predictor-failure", "0.3"]) == 0
    report = json.loads(out.read_text())
    assert report["faults"]["position_noise"] == 0.5 and report["aggregate"]["fault_counts"]["predictor_failures"] > 0
    assert report["aggregate"]["prediction_faults"]["InjectedFailure"] == report["aggregate"]["fault_counts"]["predictor_failures"]
    assert main(args) == 2, "a clean run must not extend a faulty report"
    assert "other weights, faults or planner settings" in capsys.readouterr().err
