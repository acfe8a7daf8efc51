"""Calibration metrics (predictor.metrics), the temperature fit and position errors (tnt_plan.evaluate.prediction.calibration),
and how TNT ships them (predictor.tnt.PositionErrors, AgentForecast.position_std)."""

import numpy as np
import pytest

from predictor.config import TNTConfig
from predictor.metrics import brier_score, calibration_samples, calibration_summary, endpoint_nll, mode_frame_errors, reliability
from predictor.tnt import PositionErrors, TNT
from tnt_plan import AgentForecast
from tnt_plan.evaluate.prediction.calibration import fit_temperature, position_errors_table


def draws(n: int, temperature: float, seed: int = 0):
    """Probabilities of 6 modes stated at 1, with the closest mode drawn from them at ``temperature``."""
    rng = np.random.default_rng(seed)
    logits = rng.normal(0, 1.5, (n, 6))
    stated = np.exp(logits) / np.exp(logits).sum(axis=1, keepdims=True)
    true = np.exp(logits / temperature) / np.exp(logits / temperature).sum(axis=1, keepdims=True)
    closest = np.array([rng.choice(6, p=row) for row in true])
    return stated, closest


def test_reliability_tells_calibrated_from_over_confident_and_the_fit_finds_the_temperature():
    stated, closest = draws(20000, 1.0)
    assert reliability(stated, closest)["ece"] < 0.02
    stated, closest = draws(20000, 2.0)  # the truth is flatter than stated: over-confident
    r = reliability(stated, closest)
    assert r["ece"] > 0.05 and sum(r["counts"]) == stated.size
    high = np.array(r["confidence"]) > 0.6
    assert (np.array(r["frequency"])[high] < np.array(r["confidence"])[high]).all()
    temperature, losses = fit_temperature(stated, closest)
    assert temperature == pytest.approx(2.0, rel=0.1) and losses.min() == pytest.approx(losses[np.argmin(losses)])
    scaled = stated ** (1 / temperature)
    assert reliability(scaled / scaled.sum(axis=1, keepdims=True), closest)["ece"] < 0.02


def test_mode_frame_errors_split_along_and_across_the_direction_of_travel():
    mode = np.stack([np.arange(1, 4.0), np.zeros(3)], axis=1)[None]  # along +x
    truth = mode + [0.5, -0.2]
    np.testing.assert_allclose(mode_frame_errors(mode, truth)[0], [[0.5, -0.2]] * 3)
    north = mode[:, :, ::-1]  # along +y: "along" is +y, "across" (left) is -x
    np.testing.assert_allclose(mode_frame_errors(north, north + [0.3, 0.5])[0], [[0.5, -0.3]] * 3)
    still = np.zeros((1, 3, 2))  # a mode that stands still is split along x
    np.testing.assert_allclose(mode_frame_errors(still, still + [1.0, 2.0])[0], [[1.0, 2.0]] * 3)


def test_endpoint_nll_is_the_gaussian_mixture_density():
    modes = np.zeros((1, 2, 3, 2))
    modes[0, :, :, 0] = np.arange(1, 4.0)
    modes[0, 1, :, 1] = 4.0  # the second mode 4 m to the left
    truth = modes[:, 0].copy()
    truth[0, -1] += [0.3, 0.4]
    std = np.ones((1, 2, 3, 2))
    std[..., 0] = 2.0  # sigma along 2 m, across 1 m
    p = np.array([[0.7, 0.3]])
    density = 0.7 * np.exp(-0.5 * ((0.3 / 2) ** 2 + 0.4**2)) / (2 * np.pi * 2) + 0.3 * np.exp(-0.5 * ((0.3 / 2) ** 2 + 3.6**2)) / (2 * np.pi * 2)
    assert endpoint_nll(modes, p, truth, std)[0] == pytest.approx(-np.log(density))
    assert endpoint_nll(modes, p, truth)[0] > endpoint_nll(modes, p, truth, std)[0] - 5  # 1 m default, finite


def test_position_errors_table_and_the_summary_read_the_closest_mode():
    rng = np.random.default_rng(1)
    n, t = 600, 30
    base = np.stack([np.linspace(1, 30, t), np.zeros(t)], axis=1)
    modes = np.stack([base, base + [0, 8.0]], axis=0)[None].repeat(n, axis=0)  # two lanes
    spread = np.linspace(0.1, 1.0, t)[:, None]
    truth = base[None] + rng.normal(0, 1, (n, t, 2)) * spread * [2.0, 0.5]
    p = np.tile([0.9, 0.1], (n, 1))
    samples = calibration_samples(modes, p, truth)
    assert (samples["closest"] == 0).all()
    table = position_errors_table(samples)
    assert table.std.shape == (3, t, 2)
    # The high-probability bin holds every sample: its sigma grows with the horizon, four times as wide along.
    np.testing.assert_allclose(table.std[2, -1], [2.0, 0.5], rtol=0.2)
    assert table.std[2, 0, 0] < table.std[2, -1, 0]
    np.testing.assert_array_equal(table.std[0], table.std[2])  # an empty bin takes all samples' figure
    summary = calibration_summary(samples)
    assert summary["errors"]["counts"] == [0, 0, n] and summary["reliability"]["ece"] == pytest.approx(0.1)
    np.testing.assert_allclose(table.of(np.array([0.05, 0.3, 0.95]))[:, -1, 0], table.std[[0, 1, 2], -1, 0])


def test_position_std_in_the_contract_and_in_the_weights_file(tmp_path, highway_scene):
    with pytest.raises(ValueError, match="position_std"):
        AgentForecast(1, np.zeros((2, 3, 2)), [0.5, 0.5], position_std=np.ones((2, 4, 2)))
    with pytest.raises(ValueError, match="position_std"):
        AgentForecast(1, np.zeros((2, 3, 2)), [0.5, 0.5], position_std=-np.ones((2, 3, 2)))
    model = TNT()  # the shipped weights carry their position errors
    assert model.position_errors is not None and model.position_errors.std.shape[1:] == (30, 2)
    forecast = next(iter(model.predict(highway_scene).values()))
    np.testing.assert_array_equal(forecast.position_std, model.position_errors.of(forecast.probabilities))
    assert model.config.mode_temperature != 1.0 and model.config.selection == "branch"
    # A file with a broken table is refused with its reason.
    model.position_errors = PositionErrors(np.array([0.0, 1.0]), np.ones((1, 30, 2)))
    model.save(tmp_path / "ok.pt")
    assert TNT.load(tmp_path / "ok.pt").position_errors.std.shape == (1, 30, 2)
    object.__setattr__(model.position_errors, "std", np.ones((1, 29, 2)))
    model.save(tmp_path / "bad.pt")
    with pytest.raises(ValueError, match="position errors"):
        TNT.load(tmp_path / "bad.pt")
    with pytest.raises(ValueError, match="edges"):
        PositionErrors(np.array([0.0, 0.5]), np.ones((1, 30, 2)))


def test_calibrate_fits_on_live_scenes_and_the_weights_file_keeps_it(tmp_path):
    from tnt_plan.evaluate.prediction.calibration import TEMPERATURES, calibrate

    calibrated, report = calibrate(TNT(), traffic={"merge": (1, None)}, progress=False)
    assert report["seed"] == 1 and report["scenarios"]["merge"]["windows"] > 10
    assert report["temperature"] in TEMPERATURES and calibrated.config.mode_temperature == report["temperature"]
    assert calibrated.config.context_temperatures == tuple(report["context_temperatures"].values())
    for name, curve in report["contexts"].items():  # a context with enough samples takes its own score's best T
        if curve["brier"] is not None:
            assert report["context_temperatures"][name] == TEMPERATURES[int(np.argmin(curve["brier"]))]
    before, after = report["scenarios"]["merge"]["before"], report["scenarios"]["merge"]["after"]
    assert after["brier"] <= before["brier"] + 1e-9  # T = 1 is on the grid
    assert after["likeliest"]["hit_rate"] == before["likeliest"]["hit_rate"]  # a temperature keeps the modes' order
    calibrated.save(tmp_path / "c.pt")
    loaded = TNT.load(tmp_path / "c.pt")
    np.testing.assert_array_equal(loaded.position_errors.std, calibrated.position_errors.std)
    assert loaded.config == calibrated.config


def test_calibrate_refuses_the_test_split(tmp_path, capsys):
    from tnt_plan.cli import main
    from tnt_plan.evaluate.prediction.calibration import TEST_SEED, calibrate

    with pytest.raises(ValueError, match="test split"):
        calibrate(TNT(), seed=TEST_SEED, traffic={"merge": (1, None)}, progress=False)
    assert main(["calibrate", "--seed", "2", "--out", str(tmp_path / "out.pt"), "--quiet"]) == 2
    assert "test split" in capsys.readouterr().err and not (tmp_path / "out.pt").exists()


def test_the_likeliest_modes_reliability_and_the_brier_score():
    # Two modes 10 m apart; the truth sits on the likeliest one 70 % of the time and on neither otherwise.
    rng = np.random.default_rng(3)
    n, t = 4000, 3
    modes = np.zeros((n, 2, t, 2))
    modes[:, 0, :, 0] = np.arange(1, t + 1)
    modes[:, 1] = modes[:, 0] + [0.0, 10.0]
    hit = rng.random(n) < 0.7
    truth = modes[:, 0].copy()
    truth[~hit] += [0.0, -10.0]  # a miss by 10 m, whichever mode is closest
    stated = np.tile([0.7, 0.3], (n, 1))
    samples = calibration_samples(modes, stated, truth)
    assert samples["likeliest_hit"].mean() == pytest.approx(hit.mean())
    summary = calibration_summary(samples)
    # The pooled view counts every miss as a hit of the closest mode, so it reads 0.7 stated as 100 % right ...
    assert summary["reliability"]["ece"] > 0.1
    # ... while the likeliest mode, stated at 0.7 and within 2 m 70 % of the time, is calibrated.
    assert summary["likeliest"]["ece"] < 0.03 and summary["likeliest"]["mean_probability"] == pytest.approx(0.7)
    over = calibration_summary(calibration_samples(modes, np.tile([0.95, 0.05], (n, 1)), truth))
    assert over["likeliest"]["ece"] == pytest.approx(0.95 - hit.mean(), abs=1e-9)
    # Brier: sum_k (p_k - [k closest])^2, 0 for a sure right answer, 2 for a sure wrong one.
    assert brier_score(np.array([[1.0, 0.0]]), np.array([0])) == 0.0 and brier_score(np.array([[1.0, 0.0]]), np.array([1])) == 2.0
    assert brier_score(np.array([[0.7, 0.3]]), np.array([0])) == pytest.approx(0.18)


def test_temperatures_per_road_context(highway_scene):
    from predictor.branches import road_context
    from predictor.config import TNTConfig
    from predictor.inference import tempered

    paths = np.array([[1, 1, 0], [1, 3, 7], [1, 3, 5], [1, 5, 0]])
    mask = np.array([[True, True, False], [True, True, True], [True, True, True], [True, False, False]])
    np.testing.assert_array_equal(road_context(paths, mask), [0, 1, 2, 0])  # a fork only on padding does not count
    p = np.array([[0.8, 0.2], [0.8, 0.2]])
    np.testing.assert_allclose(tempered(p, np.array([1.0, 2.0])), [[0.8, 0.2], [2 / 3, 1 / 3]])
    with pytest.raises(ValueError, match="context_temperatures"):
        TNTConfig(context_temperatures=(1.0, -1.0, 2.0))
    assert TNTConfig(mode_temperature=2.0).temperatures == (2.0, 2.0, 2.0)
    config = TNTConfig(context_temperatures=(1.5, 2.0, 3.0))
    assert TNTConfig.from_dict(config.to_dict()) == config
    # The shipped model forecasts the highway, one road, at the open road's T.
    model = TNT()
    forecasts, context = model.predict_with_context(highway_scene)
    assert set(context.values()) == {0} and set(forecasts) == set(context)
    assert model.config.temperatures[0] != model.config.temperatures[2]


def test_calibrate_command_refuses_a_missing_weights_file(tmp_path, capsys):
    from tnt_plan.cli import main

    assert main(["calibrate", "--weights", str(tmp_path / "none.pt"), "--out", str(tmp_path / "out.pt"), "--quiet"]) == 2
    assert "does not exist" in capsys.readouterr().err and not (tmp_path / "out.pt").exists()


def test_a_conditioned_model_is_calibrated_with_and_without_the_egos_actual_future():
    from tnt_plan.evaluate.prediction.calibration import calibrate

    plain = TNT(weights=None, config=TNTConfig(conditioned=False), runtime="torch")
    conditioned = TNT(weights=None, config=TNTConfig(conditioned=True), runtime="torch")
    _, once = calibrate(plain, traffic={"merge": (1, None)}, progress=False)
    _, twice = calibrate(conditioned, traffic={"merge": (1, None)}, progress=False)
    assert once["conditions"] == ["unconditioned"] and twice["conditions"] == ["unconditioned", "actual_future"]
    # the same scenes, each scored twice (the agents whose and the ego's futures are known, at most all of them again)
    assert once["scenarios"]["merge"]["windows"] < twice["scenarios"]["merge"]["windows"] <= 2 * once["scenarios"]["merge"]["windows"]
