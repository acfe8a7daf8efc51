"""Conditioned forecasts on live scenes: the ego's plan reaches the predictor, forks of highway-env replay faithfully,
and the counterfactual ego stops before the junction it really entered."""

import json

import numpy as np
import pytest

from predictor.metrics import along_path_misses
from tnt_plan.cli import main
from tnt_plan.evaluate.prediction.conditioning import CONDITIONS, condition_metrics, episode_samples, evaluate_conditioning, record_episode
from tnt_plan.evaluate.prediction.counterfactual import CounterfactualSettings, fork, is_junction_lane, junction_entry, simulate
from tnt_plan.forecast import AgentForecast, ConstantVelocity
from tnt_plan.highway import EGO_ID, SceneRecorder
from tnt_plan.highway.datagen import start_episode

T = 30


class PlanEcho:
    """One mode: the scene's ego plan as it came (the agent held where it is when the scene has none), so that a test
    sees which plan reached the predictor."""

    def predict(self, scene, agent_ids=None):
        out = {}
        for agent in agent_ids:
            path = scene.ego_plan if scene.ego_plan is not None else np.repeat(scene.current(agent)[None, :2], T, axis=0)
            out[agent] = AgentForecast(agent, path[None], np.ones(1))
        return out


@pytest.fixture(scope="module")
def intersection():
    """Intersection seed 1, episode 1, 6 s: the IDM ego reaches the crossing at 4.9 s, so the instants at 2 s and 3 s fork."""
    record = record_episode("intersection", 1, 1, every=10, duration=6.0)
    samples, changed = episode_samples({"echo": PlanEcho(), "cv": ConstantVelocity()}, record)
    return record, samples, changed


def test_along_path_misses_splits_misses_by_direction():
    t = np.arange(1, T + 1)[:, None] * 0.1
    mode = np.concatenate([10.0 * t, 0.0 * t], axis=1)  # along +x at 10 m/s, 30 m at 3 s
    far = mode + [0.0, 50.0]  # a second mode, never the closest
    truths = [mode + [-3.0, 0.0], mode + [3.0, 0.5], mode + [0.5, -3.0], mode + [0.5, 0.5], mode + [-2.5, 2.0]]
    predictions = np.array([[mode, far]] * len(truths))
    shares = along_path_misses(predictions, np.array(truths))
    assert shares == {"count": 5, "misses": 4, "along": 3, "behind": 2, "along_share": 0.75, "behind_share": 2 / 3}
    # The closest mode decides, whichever is listed first; no misses, nothing to share.
    assert along_path_misses(predictions[:, ::-1], np.array(truths))["behind"] == 2
    assert along_path_misses(predictions[:1], mode[None])["along_share"] is None


def test_junction_lanes_and_the_entry_ahead():
    assert is_junction_lane("intersection", ("ir0", "il1", 0)) and not is_junction_lane("intersection", ("o0", "ir0", 0))
    assert not is_junction_lane("intersection", ("il1", "o1", 0))
    assert is_junction_lane("roundabout", ("se", "ex", 1)) and not is_junction_lane("roundabout", ("ses", "se", 0))
    assert not is_junction_lane("roundabout", ("sx", "sxs", 0)) and not is_junction_lane("highway", ("0", "1", 0))
    lanes = [("ser", "ses", 0)] * 5 + [("ses", "se", 0)] * 5 + [("se", "ex", 0)] * 5
    assert junction_entry("roundabout", lanes, 2, 8) == (("ses", "se", 0), 8)
    assert junction_entry("roundabout", lanes, 2, 7) is None and junction_entry("roundabout", lanes, 11, 3) is None


def test_a_fork_driven_unchanged_replays_the_recorded_future():
    env, _ = start_episode("intersection", 1, 1, duration=6.0)
    recorder = SceneRecorder()
    recorder.reset(env)
    action = np.zeros(2, dtype=np.float32)
    for _ in range(10):
        env.step(action)
        recorder.record(env)
    vehicles = recorder.vehicles_on_road(env)
    copy_env, copies = fork(env, vehicles)
    for _ in range(T):
        env.step(action)
        recorder.record(env)
    replayed = simulate(copy_env, copies, T)
    compared = 0
    for agent, path in replayed.items():
        future = recorder.future(agent, 10, T)
        assert (future is None) == (not np.isfinite(path).all()), f"agent {agent} left the road in one future only"
        if future is not None:
            assert np.abs(path - future).max() < 1e-6, f"agent {agent}"
            compared += 1
    assert compared >= 5 and EGO_ID in replayed
    # The copy's RNG is the env's, copied: the vehicles it spawned meanwhile are the real ones too.
    assert any(v not in vehicles.values() for v in env.unwrapped.road.vehicles), "a vehicle spawned in these 3 s"
    real = sorted(map(tuple, np.round([v.position for v in env.unwrapped.road.vehicles], 6)))
    assert real == sorted(map(tuple, np.round([v.position for v in copy_env.road.vehicles], 6)))


def test_each_condition_hands_the_predictor_its_plan(intersection):
    record, samples, changed = intersection
    recorder = record.recorder
    # (a) no plan: the echo holds each agent where it is; (b) the ego's recorded future, the same for every agent of an instant.
    for forecast, (_, step, agent) in zip(samples["unconditioned"].forecasts["echo"], samples["unconditioned"].keys):
        assert np.allclose(forecast.trajectories[0], recorder.tracks([agent], step, step + 1)[1][0, 0, :2])
    actual = samples["actual_future"]
    assert actual.keys == samples["unconditioned"].keys and len(actual.keys) > 10
    for forecast, plan, (_, step, agent) in zip(actual.forecasts["echo"], actual.plans, actual.keys):
        assert np.array_equal(forecast.trajectories[0], recorder.future(EGO_ID, step, T)) and np.array_equal(plan, forecast.trajectories[0])
    # (c) the fork's ego, which stops short of the entry that the real ego crossed.
    assert sorted(record.counterfactuals) == [20, 30]
    cf = samples["counterfactual"]
    assert {step for _, step, _ in cf.keys} == {20, 30} and len(changed) == len(cf.keys)
    assert samples["counterfactual_unconditioned"].keys == cf.keys
    network = recorder.vehicle(EGO_ID).road.network
    for forecast, (_, step, agent) in zip(cf.forecasts["echo"], cf.keys):
        counterfactual = record.counterfactuals[step]
        assert np.array_equal(forecast.trajectories[0], counterfactual.ego)
        assert np.array_equal(cf.truth[cf.keys.index((0, step, agent))], counterfactual.agents[agent])
    for step, counterfactual in record.counterfactuals.items():
        approach = network.get_lane(counterfactual.approach)
        stopped = approach.local_coordinates(counterfactual.ego[-1])[0]
        real = approach.local_coordinates(recorder.future(EGO_ID, step, T)[-1])[0]
        assert real > approach.length, "the real ego crossed the entry"
        assert stopped < approach.length - 2.0 - 2.5 + 0.5, "the counterfactual ego's front stops about 2 m short of it"
        assert np.linalg.norm(counterfactual.ego[-1] - counterfactual.ego[-2]) < 0.15, "all but at rest by the horizon's end"
        assert counterfactual.short_of_entry > 0 and 1.0 <= counterfactual.deceleration <= 6.0
        assert counterfactual.replay_error is not None and counterfactual.replay_error < 1e-6
    # Constant velocity ignores the plan: the same forecast in every condition.
    for a, b in zip(samples["unconditioned"].forecasts["cv"], actual.forecasts["cv"]):
        assert np.array_equal(a.trajectories, b.trajectories)


def test_condition_metrics_score_what_the_forecasts_say(intersection):
    _, samples, _ = intersection
    actual = samples["actual_future"]
    echo = condition_metrics(actual.forecasts["echo"], actual.truth)
    cv = condition_metrics(actual.forecasts["cv"], actual.truth)
    assert echo["count"] == cv["count"] == len(actual.truth) and echo["modes"] == 1
    # One mode at probability 1: brier-minFDE is minFDE; the ego's path is no forecast of the others.
    assert cv["brier_min_fde"] == pytest.approx(cv["min_fde"]) and cv["min_fde"] < echo["min_fde"]
    assert 0 <= cv["likeliest_ece"] <= 1 and cv["along_path"]["misses"] == round(cv["miss_rate"] * cv["count"])
    padded = condition_metrics(actual.forecasts["cv"][:1] + [_two_modes(actual.forecasts["cv"][1])], actual.truth[:2])
    assert padded["modes"] == 2 and padded["count"] == 2
    assert condition_metrics([], [])["min_fde"] is None


def _two_modes(forecast):
    shifted = forecast.trajectories[0] + [0.0, 3.0]
    return AgentForecast(forecast.agent_id, np.stack([forecast.trajectories[0], shifted]), np.array([0.6, 0.4]))


def test_conditioning_report_and_command(tmp_path, capsys):
    report = evaluate_conditioning({"cv": ConstantVelocity()}, "intersection", 1, 1, progress=False, duration=8.0,
                                   settings=CounterfactualSettings(replay=False))  # fmt: skip
    entry = report["scenarios"]["intersection"]
    cf, cv = entry["counterfactual"], entry["predictors"]["cv"]
    assert report["settings"]["counterfactual"]["max_deceleration"] == 6.0 and cf["replay_error_max"] is None
    assert cf["instants"] == 2 and cf["agents"] == cv["counterfactual"]["count"] == cv["counterfactual_unconditioned"]["count"]
    assert cv["unconditioned"] == cv["actual_future"] and cv["counterfactual"] == cv["counterfactual_unconditioned"]
    assert cf["changed_agents"] == cv["changed"]["counterfactual"]["count"] <= cf["agents_with_real_future"] <= cf["agents"]
    assert cv["forecast_shift_mean"] == 0.0 and set(CONDITIONS) <= set(cv)
    out = tmp_path / "cond.json"
    assert main(["eval-live", "--scenario", "roundabout", "--episodes", "1", "--seed", "1", "--conditioning", "--predictors", "cv",
                 "--json", str(out), "--quiet"]) == 0  # fmt: skip
    printed = capsys.readouterr().out
    assert "cv (c) on the stop" in printed and "minFDE6" in printed
    written = json.loads(out.read_text())
    assert written["view"] == "conditioning" and written["command"].startswith("tnt-plan")
    roundabout = written["scenarios"]["roundabout"]
    assert roundabout["counterfactual"]["instants"] >= 1 and roundabout["counterfactual"]["replay_error_max"] < 1e-6
    assert main(["eval-live", "--scenario", "merge", "--conditioning", "--predictors", "lstm", "--quiet"]) == 2
    assert main(["eval-live", "--scenario", "merge", "--predictors", "cv", "--quiet"]) == 2
    assert "unknown predictors" in capsys.readouterr().err
