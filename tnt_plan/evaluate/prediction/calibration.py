"""Calibrating TNT's probabilities for the planner: the mode temperatures (one per road context) and the position errors, fitted on live
validation scenes (``tnt-plan calibrate``; the metrics themselves are ``predictor.metrics``')."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from predictor.branches import ROAD_CONTEXTS
from predictor.inference import tempered
from predictor.metrics import ERROR_BINS, GAUSSIAN_90, brier_score, calibration_samples, calibration_summary, error_quantiles, pool_calibration
from predictor.tnt import TNT, PositionErrors
from tnt_plan.evaluate.prediction.conditioning import actual_future_forecasts
from tnt_plan.evaluate.prediction.open_loop import live_forecasts

# The validation split's traffic (the Makefile's seed-1 generate lines), as ``calibrate`` replays it live.
VALIDATION_SEED = 1
TEST_SEED = 2  # the test split's (the Makefile's seed-2 generate and eval-live lines): never calibrated on
VALIDATION_TRAFFIC = {
    "highway": (4, {"lanes_count": [2, 3, 5], "vehicles_density": [0.7, 1.6]}),
    "merge": (15, None),
    "roundabout": (15, None),
    "intersection": (8, None),
    "exit": (5, {"lanes_count": [2, 3], "vehicles_density": [1.0, 1.6]}),
}
TEMPERATURES = np.exp(np.linspace(np.log(0.25), np.log(8.0), 61))  # the grid T is chosen on (steps of 6 %)
MIN_BIN = 100  # samples a probability bin needs for its own error quantiles
MIN_CONTEXT = 100  # samples a road context needs for a temperature of its own


SCORES = ("brier", "nll")  # the proper scores a temperature can be fitted on


def temperature_losses(probabilities: np.ndarray, closest: np.ndarray, temperatures=TEMPERATURES, score: str = "brier") -> np.ndarray:
    """A proper score of p_T = p^(1/T), renormalised, on each T of the grid: the mean Brier score over the K modes
    (``brier_score``) or the mean -log p_T of the closest mode ("nll")."""
    if score not in SCORES:
        raise ValueError(f"unknown score {score!r}; known: {', '.join(SCORES)}")
    closest = np.asarray(closest)
    rows = np.arange(len(closest))
    losses = []
    for t in temperatures:
        scaled = tempered(np.asarray(probabilities, dtype=float), t)
        if score == "brier":
            losses.append(brier_score(scaled, closest))
        else:
            losses.append(float(-np.log(np.maximum(scaled[rows, closest], 1e-300)).mean()))
    return np.array(losses)


def fit_temperature(probabilities: np.ndarray, closest: np.ndarray, temperatures=TEMPERATURES, score: str = "brier") -> tuple[float, np.ndarray]:
    """The T of ``TNTConfig.mode_temperature`` with the least ``temperature_losses``, and those losses on the grid.
    T > 1 flattens over-confident probabilities, T < 1 sharpens."""
    losses = temperature_losses(probabilities, closest, temperatures, score)
    return float(np.asarray(temperatures)[int(np.argmin(losses))]), losses


def position_errors_table(samples: dict, edges=ERROR_BINS, command: str = "") -> PositionErrors:
    """``PositionErrors`` from pooled ``calibration_samples``: per bin of the closest mode's probability, the 90 % quantile
    of its |along| and |across| error over 1.645; a bin with fewer than ``MIN_BIN`` samples takes all samples' figure."""
    closest = samples["closest"]
    p = samples["probabilities"][np.arange(len(closest)), closest]
    binned = error_quantiles(samples["errors"], p, edges, quantiles=(0.9,))
    pooled = error_quantiles(samples["errors"], p, (0.0, 1.0), quantiles=(0.9,))

    def q90(quantiles: dict, b: int) -> np.ndarray:
        return np.stack([quantiles["along"][b][0], quantiles["across"][b][0]], axis=-1)  # (T, 2)

    std = np.array([q90(binned, b) if n >= MIN_BIN else q90(pooled, 0) for b, n in enumerate(binned["counts"])]) / GAUSSIAN_90
    return PositionErrors(np.asarray(edges, dtype=float), std, command)


class _WithContext:
    """A TNT that remembers the road context (``branches.road_context``) of each forecast it makes, keyed by the forecast."""

    def __init__(self, model: TNT):
        self.model, self.context = model, {}

    def predict(self, scene, agent_ids):
        forecasts, context = self.model.predict_with_context(scene, agent_ids)
        for agent, forecast in forecasts.items():
            self.context[id(forecast)] = context[agent]
        return forecasts


def fit_context_temperatures(probabilities: np.ndarray, closest: np.ndarray, context: np.ndarray, score: str = "brier") -> tuple[float, tuple, dict]:
    """The pooled T (``fit_temperature``) and one T per road context (``ROAD_CONTEXTS``), each of the least ``score`` on
    its own samples; a context with fewer than ``MIN_CONTEXT`` samples takes the pooled T.

    :return: the pooled T, the three context Ts, and per context its sample count and score on the grid
    """
    pooled, _ = fit_temperature(probabilities, closest, score=score)
    temperatures, curves = [], {}
    for c, name in enumerate(ROAD_CONTEXTS):
        chosen = context == c
        if chosen.sum() < MIN_CONTEXT:
            temperatures.append(pooled)
            curves[name] = {"samples": int(chosen.sum()), score: None}
            continue
        t, losses = fit_temperature(probabilities[chosen], closest[chosen], score=score)
        temperatures.append(t)
        curves[name] = {"samples": int(chosen.sum()), score: losses.tolist()}
    return pooled, tuple(temperatures), curves


def calibrate(model: TNT, seed: int = VALIDATION_SEED, traffic: dict | None = None, progress: bool = True, command: str = "") -> tuple[TNT, dict]:
    """Fit ``model``'s mode temperatures and position errors on live validation scenes (``live_forecasts``).

    The scenes are the validation split's traffic (``VALIDATION_TRAFFIC``, seed 1); the test split's seed is refused. A
    conditioned model (``TNTConfig.conditioned``) is fitted on each scene twice, without ``ego_plan`` and given the ego's
    actual future (``conditioning.actual_future_forecasts``), since the planner asks it the second way. Each
    road context (open road, roads meet, fork within reach) gets the T of least Brier score over the modes, a proper score
    (``fit_context_temperatures``; on validation it calibrated the likeliest mode better than the NLL did); then the errors of the closest mode are binned by its calibrated probability
    (``position_errors_table``).

    :return: the calibrated model (a new ``TNT`` of the same weights) and a report: the Ts, and per scenario the pooled
        ECE, the likeliest mode's reliability, the Brier score and the NLL before and after
    """
    if seed == TEST_SEED:
        raise ValueError(f"seed {TEST_SEED} is the test split's traffic: calibrate on validation scenes (seed {VALIDATION_SEED}), never on those it is scored on")
    traffic = VALIDATION_TRAFFIC if traffic is None else traffic
    raw = TNT(weights=model.to_bytes(), threads=model.threads, runtime=model.runtime)
    raw.config = replace(raw.config, mode_temperature=1.0, context_temperatures=None)
    raw.position_errors = None
    collected = {}
    for scenario, (episodes, ranges) in traffic.items():
        recorded = _WithContext(raw)
        forecasts, truth = live_forecasts({"tnt": recorded}, scenario, episodes, seed, ranges, progress=progress)
        made = forecasts["tnt"]
        if raw.config.conditioned:  # as the planner asks it: given the ego's plan, here the ego's actual future, as well as without
            given, truth_given = actual_future_forecasts(recorded, scenario, episodes, seed, ranges, progress=progress)
            made, truth = made + given, np.concatenate([truth, truth_given])
        collected[scenario] = (np.array([f.trajectories for f in made]), np.array([f.probabilities for f in made]), truth,
                               np.array([recorded.context[id(f)] for f in made], dtype=int))  # fmt: skip
    before = {name: calibration_samples(*data[:3]) for name, data in collected.items()}
    pooled = pool_calibration(list(before.values()))
    context = np.concatenate([data[3] for data in collected.values()])
    pooled_temperature, temperatures, curves = fit_context_temperatures(pooled["probabilities"], pooled["closest"], context)
    calibrated = TNT(weights=raw.to_bytes(), threads=model.threads, runtime=model.runtime)
    calibrated.config = replace(raw.config, mode_temperature=pooled_temperature, context_temperatures=temperatures)

    scaled = {name: tempered(p, np.asarray(temperatures)[c]) for name, (_, p, _, c) in collected.items()}
    after = {name: calibration_samples(paths, scaled[name], truth) for name, (paths, _, truth, _) in collected.items()}
    calibrated.position_errors = position_errors_table(pool_calibration(list(after.values())), command=command)
    final = {
        name: calibration_samples(paths, scaled[name], truth, calibrated.position_std(scaled[name]))
        for name, (paths, _, truth, _) in collected.items()
    }
    report = {
        "seed": seed,
        "traffic": {name: {"episodes": e, "ranges": r} for name, (e, r) in traffic.items()},
        "score": "Brier score over the modes",
        "conditions": ["unconditioned", "actual_future"] if raw.config.conditioned else ["unconditioned"],
        "temperature": pooled_temperature,
        "context_temperatures": dict(zip(ROAD_CONTEXTS, temperatures)),
        "temperature_grid": TEMPERATURES.tolist(),
        "contexts": curves,
        "position_errors": calibrated.position_errors.to_dict(),
        "scenarios": {
            name: {
                "windows": len(collected[name][2]),
                "contexts": {c: int((collected[name][3] == i).sum()) for i, c in enumerate(ROAD_CONTEXTS)},
                "before": calibration_summary(before[name]),
                "after": calibration_summary(final[name]),
            }
            for name in collected
        },
    }
    return calibrated, report


def format_calibration(report: dict) -> str:
    """``calibrate``'s report as text: the Ts, and per scenario the calibration before and after."""
    temperatures = ", ".join(f"{name} {t:.3f}" for name, t in report["context_temperatures"].items())
    lines = [
        f"temperature T by road context: {temperatures} (least Brier score over the modes; pooled {report['temperature']:.3f}), "
        f"validation seed {report['seed']}",
        "  likeliest: the likeliest mode's mean p / how often within 2 m, and its ECE; NLL: of the endpoint, before with sigma 1 m,",
        "  after with the fitted position errors",
        f"  {'scenario':<13} {'windows':>7} {'pooled ECE':>10} {'after':>6} {'likeliest p / hit':>17} {'after':>11} {'ECE':>6} {'after':>6}"
        f" {'Brier':>6} {'after':>6} {'NLL':>6} {'after':>6}",
    ]  # fmt: skip
    for name, entry in report["scenarios"].items():
        b, a = entry["before"], entry["after"]
        lb, la = b["likeliest"], a["likeliest"]
        lines.append(
            f"  {name:<13} {entry['windows']:>7} {b['reliability']['ece']:>10.3f} {a['reliability']['ece']:>6.3f}"
            f" {lb['mean_probability']:>10.2f} / {lb['hit_rate']:.2f} {la['mean_probability']:>5.2f} / {la['hit_rate']:.2f}"
            f" {lb['ece']:>6.3f} {la['ece']:>6.3f} {b['brier']:>6.3f} {a['brier']:>6.3f} {b['nll']:>6.2f} {a['nll']:>6.2f}"
        )
    return "\n".join(lines)
