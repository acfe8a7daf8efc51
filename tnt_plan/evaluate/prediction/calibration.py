"""Calibrating TNT's probabilities for the planner: the mode temperature and the position errors, fitted on live
validation scenes (``tnt-plan calibrate``; the metrics themselves are ``predictor.metrics``')."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from predictor.inference import tempered
from predictor.metrics import ERROR_BINS, GAUSSIAN_90, calibration_samples, calibration_summary, error_quantiles, pool_calibration, reliability
from predictor.tnt import TNT, PositionErrors
from tnt_plan.evaluate.prediction.open_loop import live_forecasts

# The validation split's traffic (the Makefile's seed-1 generate lines), as ``calibrate`` replays it live.
VALIDATION_SEED = 1
VALIDATION_TRAFFIC = {
    "highway": (4, {"lanes_count": [2, 3, 5], "vehicles_density": [0.7, 1.6]}),
    "merge": (15, None),
    "roundabout": (15, None),
    "intersection": (8, None),
    "exit": (5, {"lanes_count": [2, 3], "vehicles_density": [1.0, 1.6]}),
}
TEMPERATURES = np.exp(np.linspace(np.log(0.25), np.log(4.0), 49))  # the grid T is chosen on
MIN_BIN = 100  # samples a probability bin needs for its own error quantiles


def fit_temperature(probabilities: np.ndarray, closest: np.ndarray, temperatures=TEMPERATURES) -> tuple[float, np.ndarray]:
    """The T of ``TNTConfig.mode_temperature`` that minimises the mean -log p_T of the closest mode, and that loss on
    the grid. p_T = p^(1/T), renormalised: T > 1 flattens over-confident probabilities, T < 1 sharpens."""
    log_p = np.log(np.maximum(np.asarray(probabilities, dtype=float), 1e-300))
    rows = np.arange(len(closest))
    losses = []
    for t in temperatures:
        scaled = log_p / t
        top = scaled.max(axis=1, keepdims=True)
        log_norm = top[:, 0] + np.log(np.exp(scaled - top).sum(axis=1))
        losses.append(float(np.mean(log_norm - scaled[rows, closest])))
    return float(temperatures[int(np.argmin(losses))]), np.array(losses)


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


def calibrate(model: TNT, seed: int = VALIDATION_SEED, traffic: dict | None = None, progress: bool = True, command: str = "") -> tuple[TNT, dict]:
    """Fit ``model``'s mode temperature and position errors on live validation scenes (``live_forecasts``).

    The scenes are the validation split's traffic (``VALIDATION_TRAFFIC``, seed 1), never the test's. T is the one of
    ``TEMPERATURES`` with the least worst-scenario ECE (the pooled NLL's optimum, ``fit_temperature``, is reported
    beside it); then the errors of the closest mode are binned by its calibrated probability (``position_errors_table``).

    :return: the calibrated model (a new ``TNT`` of the same weights) and a report: T, and per scenario the ECE and
        NLL before and after
    """
    traffic = VALIDATION_TRAFFIC if traffic is None else traffic
    raw = TNT(weights=model.to_bytes(), threads=model.threads, runtime=model.runtime)
    raw.config = replace(raw.config, mode_temperature=1.0)
    raw.position_errors = None
    collected = {}
    for scenario, (episodes, ranges) in traffic.items():
        forecasts, truth = live_forecasts({"tnt": raw}, scenario, episodes, seed, ranges, progress=progress)
        collected[scenario] = (np.array([f.trajectories for f in forecasts["tnt"]]), np.array([f.probabilities for f in forecasts["tnt"]]), truth)
    before = {name: calibration_samples(*data) for name, data in collected.items()}
    pooled = pool_calibration(list(before.values()))
    nll_temperature, losses = fit_temperature(pooled["probabilities"], pooled["closest"])

    # The planner weighs every mode by its probability in every scenario, so T is the one whose worst scenario's ECE
    # is least (ties: the lower pooled NLL); the pooled-NLL optimum is reported beside it.
    eces = np.array([[reliability(tempered(b["probabilities"], t), b["closest"])["ece"] for t in TEMPERATURES] for b in before.values()])
    worst = eces.max(axis=0)
    temperature = float(TEMPERATURES[np.lexsort((losses, np.round(worst, 4)))[0]])
    calibrated = TNT(weights=raw.to_bytes(), threads=model.threads, runtime=model.runtime)
    calibrated.config = replace(raw.config, mode_temperature=temperature)

    scaled = {name: tempered(p, temperature) for name, (_, p, _) in collected.items()}
    after = {name: calibration_samples(paths, scaled[name], truth) for name, (paths, _, truth) in collected.items()}
    calibrated.position_errors = position_errors_table(pool_calibration(list(after.values())), command=command)
    final = {
        name: calibration_samples(paths, scaled[name], truth, calibrated.position_std(scaled[name]))
        for name, (paths, _, truth) in collected.items()
    }
    report = {
        "seed": seed,
        "traffic": {name: {"episodes": e, "ranges": r} for name, (e, r) in traffic.items()},
        "temperature": temperature,
        "nll_temperature": nll_temperature,
        "temperature_grid": TEMPERATURES.tolist(),
        "closest_mode_nll": losses.tolist(),
        "ece_by_scenario": {name: row.tolist() for name, row in zip(before, eces)},
        "position_errors": calibrated.position_errors.to_dict(),
        "scenarios": {
            name: {"windows": len(collected[name][2]), "before": calibration_summary(before[name]), "after": calibration_summary(final[name])}
            for name in collected
        },
    }
    return calibrated, report


def format_calibration(report: dict) -> str:
    """``calibrate``'s report as text: T, and per scenario the ECE and the NLL before and after."""
    lines = [
        f"temperature T = {report['temperature']:.3f}: the least worst-scenario ECE (pooled NLL's optimum {report['nll_temperature']:.3f}), "
        f"validation seed {report['seed']}",
        "  NLL: of the endpoint, before with sigma 1 m, after with the fitted position errors",
        f"  {'scenario':<13} {'windows':>7} {'ECE before':>10} {'after':>6} {'NLL before':>10} {'after':>6}",
    ]  # fmt: skip
    for name, entry in report["scenarios"].items():
        b, a = entry["before"], entry["after"]
        lines.append(
            f"  {name:<13} {entry['windows']:>7} {b['reliability']['ece']:>10.3f} {a['reliability']['ece']:>6.3f} {b['nll']:>10.2f} {a['nll']:>6.2f}"
        )
    return "\n".join(lines)
