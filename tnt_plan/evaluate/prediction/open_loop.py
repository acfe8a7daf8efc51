"""Open-loop prediction: training sets from highway-env data folders, and two eval-pred views.

- **windows** (``evaluate_folders``): the windows of data folders, cut the way training cuts them
  (lanes around the predicted agent);
- **live** (``evaluate_live``): scenes as the planner receives them, recorded by ``SceneRecorder``
  in episodes with highway-env's IDM ego, every agent within the planner's ``forecast_range`` of
  the ego forecast in one call, scored against what it then did.

A predictor that scores well on the first and badly on the second depends on where its scene was
cut (docs/design.md, "Coverage").
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from predictor.config import TNTConfig
from predictor.data import noisy_windows, windows_training_set
from predictor.metrics import along_path_misses, calibration_samples, calibration_summary, pool_calibration, prediction_metrics, summarize
from predictor.train import run_inference
from predictor.tnt import TNT
from tnt_plan.engines import run_jobs
from tnt_plan.evaluate.prediction.constant_speed_lane import ConstantSpeedLane
from tnt_plan.forecast import ConstantVelocity
from tnt_plan.highway.dataset import WindowDataset

MANEUVER_CV_FDE = 1.0  # m: a window whose constant-velocity FDE exceeds this is "maneuvering"
FAR = 1e6  # stands in for a padded target, so it never wins a min


def _baseline_predictions(folder: Path, config: TNTConfig, stride: int, max_windows: int | None, progress: bool, noise: float = 0.0):
    """Constant-velocity and constant-speed-lane predictions (world frame) from the same (noisy) windows, and the true futures."""
    dataset = WindowDataset.for_predictor(folder, config)
    cv, lane = ConstantVelocity(config.future_steps, config.dt), ConstantSpeedLane(config.future_steps, config.dt)
    futures, cv_paths, lane_paths = [], [], []
    indices = dataset.select(stride, max_windows)
    for scene, window in tqdm(noisy_windows(dataset, indices, noise), total=len(indices), desc=f"baselines {Path(folder).name}", disable=not progress):
        futures.append(window.future)
        cv_paths.append(cv.predict(scene, [window.agent_id])[window.agent_id].trajectories)
        lane_paths.append(lane.predict(scene, [window.agent_id])[window.agent_id].trajectories)
    return np.array(futures), np.array(cv_paths), np.array(lane_paths)


def _errors(predictions: np.ndarray, truth: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Each window's minADE_k and minFDE_k."""
    m = prediction_metrics(predictions, truth, k=k)
    return m["per_ade"], m["per_fde"]


def _summary(errors: tuple[np.ndarray, np.ndarray], subset: np.ndarray) -> dict:
    """minADE, minFDE and miss rate over all windows and over the maneuvering subset."""
    ade, fde = errors
    out = {}
    for name, mask in (("all", np.ones(len(ade), dtype=bool)), ("maneuvering", subset)):
        if not mask.any():
            out[name] = {"min_ade": None, "min_fde": None, "miss_rate": None, "count": 0}
            continue
        out[name] = summarize(ade[mask], fde[mask])
    return out


def _metrics(predictions: np.ndarray, truth: np.ndarray, k: int, subset: np.ndarray) -> dict:
    return _summary(_errors(predictions, truth, k), subset)


@dataclass(frozen=True)
class _Shard:
    """One data folder of an eval-pred run: the unit a worker process or Ray task evaluates."""

    index: int
    folder: Path
    stride: int
    max_windows: int | None
    noise: float
    progress: bool


def _shard_errors(shard: _Shard, weights: bytes) -> dict:
    """Every window's errors in one folder, for TNT (K = 1 and K, and per stage) and both baselines.

    Per-window errors, not means, so that folders of one scenario are pooled exactly, whatever ran them.
    """
    model = TNT(weights=weights)
    config = model.config
    k, m = config.num_modes, config.num_targets
    folder, stride, max_windows, noise, progress = shard.folder, shard.stride, shard.max_windows, shard.noise, shard.progress
    data = windows_training_set(WindowDataset.for_predictor(folder, config), config, stride, max_windows, progress, noise)
    futures_world, cv_paths, lane_paths = _baseline_predictions(folder, config, stride, max_windows, progress, noise)
    clean_cv = _baseline_predictions(folder, config, stride, max_windows, progress)[1] if noise else cv_paths
    truth = data.futures.astype(float)
    cv_fde = np.linalg.norm(clean_cv[:, 0, -1] - futures_world[:, -1], axis=1)
    inference = run_inference(model, data)
    final, probabilities = inference.final()
    std = model.position_std(probabilities)
    targets = np.where(inference.valid[..., None], inference.targets, FAR)[:, :, None]  # endpoints as 1-step paths
    stage2 = np.where(inference.valid[..., None, None], inference.trajectories, FAR)
    errors = {
        "tnt_k1": _errors(final, truth, 1),
        f"tnt_k{k}": _errors(final, truth, k),
        f"s1_m{m}": _errors(targets, truth[:, -1:], m),
        f"s1_k{k}": _errors(targets, truth[:, -1:], k),
        f"s1s2_m{m}": _errors(stage2, truth, m),
        f"s1s2_k{k}": _errors(stage2, truth, k),
        f"s1s2s3_k{k}": _errors(final, truth, k),
        "constant_velocity": _errors(cv_paths, futures_world, 1),
        "constant_speed_lane": _errors(lane_paths, futures_world, 1),
    }
    calibration = calibration_samples(final, probabilities, truth, std)
    return {"index": shard.index, "label": str(data.labels[0]), "maneuvering": cv_fde > MANEUVER_CV_FDE, "errors": errors, "calibration": calibration}


def evaluate_folders(
    model: TNT,
    folders: list[Path],
    stride: int = 10,
    max_windows: int | None = None,
    progress: bool = True,
    noise: float = 0.0,
    engine: str = "local",
    workers: int = 1,
    address: str | None = None,
) -> dict:
    """The eval-pred report: TNT at K = 1 and K, the per-stage breakdown, both baselines; per scenario and overall.

    Each figure is given on all windows and on the maneuvering subset (constant-velocity FDE > 1 m).
    The maneuvering subset is chosen on clean histories, so it is the same windows at every ``noise``.
    Each folder is one shard, evaluated in ``workers`` processes or as a Ray task (``tnt_plan.engines``).

    :param noise: sigma [m] of position noise on every window's past positions (``perturb_history``), for TNT and the baselines alike
    """
    config = model.config
    k, m = config.num_modes, config.num_targets
    inline = engine == "local" and min(workers, len(folders)) == 1  # the shards' own progress bars show
    shards = [_Shard(i, Path(f), stride, max_windows, noise, progress and inline) for i, f in enumerate(folders)]
    held = {}
    jobs = run_jobs(_shard_errors, shards, model.to_bytes(), engine=engine, workers=workers, address=address)
    for piece in tqdm(jobs, total=len(shards), desc="eval-pred shards", unit="folder", disable=not progress or inline):
        held[piece["index"]] = piece
    pieces = [held[shard.index] for shard in shards]  # the folders' order, whichever finished first
    report = {"stride": stride, "num_modes": k, "num_targets": m, "scenarios": {}}
    labels = sorted({p["label"] for p in pieces})
    groups = {label: [p for p in pieces if p["label"] == label] for label in labels}
    if len(labels) > 1:
        groups["all"] = pieces
    for label, group in groups.items():
        subset = np.concatenate([p["maneuvering"] for p in group])

        def pooled(name: str) -> dict:
            return _summary(tuple(np.concatenate([p["errors"][name][i] for p in group]) for i in (0, 1)), subset)

        report["scenarios"][label] = {
            "windows": len(subset),
            "maneuvering_windows": int(subset.sum()),
            "tnt_k1": pooled("tnt_k1"),
            f"tnt_k{k}": pooled(f"tnt_k{k}"),
            "breakdown": {name: pooled(name) for name in (f"s1_m{m}", f"s1_k{k}", f"s1s2_m{m}", f"s1s2_k{k}", f"s1s2s3_k{k}")},
            "constant_velocity": pooled("constant_velocity"),
            "constant_speed_lane": pooled("constant_speed_lane"),
            "calibration": calibration_summary(pool_calibration([p["calibration"] for p in group])),
        }
    return report


def _live_episode(predictors: dict, scenario: str, seed: int, episode: int, ranges, every: int, forecast_range: float, default: bool):
    """One IDM-ego episode (``conditioning.record_episode``, no forks): every ``every`` steps, each predictor forecasts
    the agents near the ego from the recorder's scene; the forecasts of agents with a full future are scored.

    :return: {predictor name: AgentForecasts}, the (T, 2) futures, in the same order
    """
    from tnt_plan.evaluate.prediction.conditioning import record_episode

    record = record_episode(scenario, seed, episode, ranges, every, forecast_range, default_traffic=default, counterfactuals=False)
    predictions = {name: [] for name in predictors}
    futures = []
    for step, scene, near in record.instants:
        by_name = {name: predictor.predict(scene, near) for name, predictor in predictors.items()}
        for agent in near:
            future = record.recorder.future(agent, step, next(iter(by_name.values()))[agent].horizon)
            if future is None:
                continue
            futures.append(future)
            for name, forecasts in by_name.items():
                predictions[name].append(forecasts[agent])
    return predictions, futures


def live_forecasts(
    predictors: dict, scenario: str, episodes: int, seed: int, ranges: dict | None = None, every: int = 10,
    forecast_range: float | None = None, progress: bool = True, default_traffic: bool = False,
) -> tuple[dict[str, list], np.ndarray]:  # fmt: skip
    """Each predictor's forecasts on scenes recorded as the planner records them, and the true futures.

    :param predictors: {name: predictor}, all asked about the same agents of the same scenes
    :param scenario: a highway-env scenario of ``tnt_plan.highway.SCENARIOS``
    :param episodes: episodes ``seed`` [0 .. episodes), traffic drawn as ``tnt-plan generate`` draws it
    :param ranges: traffic ranges (``sample_traffic``), e.g. {"lanes_count": [4]}
    :param every: steps between scored instants (10: once a second)
    :param forecast_range: agents this close to the ego are forecast [m]; default the planner's
    :param default_traffic: highway-env's own traffic (``sample_traffic``'s ``default``) rather than generate's draws
    :return: {name: [AgentForecast]}, the (N, T, 2) futures
    """
    from planner import PlannerConfig

    if episodes < 1 or every < 1:
        raise ValueError(f"episodes and every must be >= 1, got {episodes} and {every}")
    forecast_range = PlannerConfig().forecast_range if forecast_range is None else forecast_range
    predictions = {name: [] for name in predictors}
    futures = []
    for episode in tqdm(range(episodes), desc=f"live {scenario}", unit="episode", disable=not progress):
        forecasts, truth = _live_episode(predictors, scenario, seed, episode, ranges, every, forecast_range, default_traffic)
        futures.extend(truth)
        for name in predictors:
            predictions[name].extend(forecasts[name])
    if not futures:
        raise ValueError(f"no {scenario} agent within {forecast_range} m of the ego had a full future to score")
    return predictions, np.array(futures)


def forecast_calibration(forecasts: list, truth: np.ndarray) -> dict:
    """``calibration_samples`` of AgentForecasts against their (N, T, 2) futures (with their ``position_std`` where all have one)."""
    stds = [f.position_std for f in forecasts]
    std = np.array(stds) if all(s is not None for s in stds) else None
    return calibration_samples(np.array([f.trajectories for f in forecasts]), np.array([f.probabilities for f in forecasts]), truth, std)


def evaluate_live(
    model: TNT,
    scenario: str,
    episodes: int,
    seed: int,
    ranges: dict | None = None,
    every: int = 10,
    forecast_range: float | None = None,
    progress: bool = True,
    default_traffic: bool = False,
) -> dict:
    """The live view: TNT at K = 1 and K and both baselines on scenes recorded as the planner records them, and the
    calibration of TNT's probabilities (``live_forecasts``' parameters).

    :return: a report in ``evaluate_folders``' format (no per-stage breakdown), with the view's settings
    """
    from planner import PlannerConfig

    forecast_range = PlannerConfig().forecast_range if forecast_range is None else forecast_range
    config = model.config
    predictors = {
        "tnt": model,
        "constant_velocity": ConstantVelocity(config.future_steps, config.dt),
        "constant_speed_lane": ConstantSpeedLane(config.future_steps, config.dt),
    }
    predictions, truth = live_forecasts(predictors, scenario, episodes, seed, ranges, every, forecast_range, progress, default_traffic)
    stacked = {name: np.array([f.trajectories for f in forecasts]) for name, forecasts in predictions.items()}
    k = model.config.num_modes
    cv_fde = np.linalg.norm(stacked["constant_velocity"][:, 0, -1] - truth[:, -1], axis=1)
    subset = cv_fde > MANEUVER_CV_FDE
    entry = {
        "windows": len(truth),
        "maneuvering_windows": int(subset.sum()),
        "tnt_k1": _metrics(stacked["tnt"], truth, 1, subset),
        f"tnt_k{k}": _metrics(stacked["tnt"], truth, k, subset),
        "constant_velocity": _metrics(stacked["constant_velocity"], truth, 1, subset),
        "constant_speed_lane": _metrics(stacked["constant_speed_lane"], truth, 1, subset),
        "calibration": calibration_summary(forecast_calibration(predictions["tnt"], truth)),
        # where the misses lie: along the closest mode's path (a speed error) or across it, and behind it or ahead
        "along_path": {
            "tnt_k1": along_path_misses(stacked["tnt"][:, :1], truth),
            f"tnt_k{k}": along_path_misses(stacked["tnt"][:, :k], truth),
            "constant_velocity": along_path_misses(stacked["constant_velocity"], truth),
            "constant_speed_lane": along_path_misses(stacked["constant_speed_lane"], truth),
        },
    }
    view = {"episodes": episodes, "seed": seed, "ranges": ranges, "every": every, "forecast_range": forecast_range,
            "traffic": "default" if default_traffic else "drawn"}  # fmt: skip
    return {"view": "live", "settings": view, "num_modes": k, "num_targets": model.config.num_targets, "scenarios": {scenario: entry}}


def calibration_line(calibration: dict) -> str:
    """The pooled ECE, the likeliest mode's reliability, the Brier score, the NLL and the closest mode's 90 % errors at 1, 2 and 3 s."""
    errors, steps = calibration["errors"], []
    q90 = errors["quantiles"].index(0.9)
    for t in (9, 19, 29):
        along = [b[q90][t] for b in errors["along"] if b is not None and t < len(b[q90])]
        across = [b[q90][t] for b in errors["across"] if b is not None and t < len(b[q90])]
        if along:
            steps.append(f"{(t + 1) / 10:.0f} s {max(along):.2f}/{max(across):.2f}")
    likeliest = calibration.get("likeliest")  # reports from before it was measured lack it
    top = (f"likeliest mode p {likeliest['mean_probability']:.2f}, within 2 m {100 * likeliest['hit_rate']:.1f} %, its ECE {likeliest['ece']:.3f}; "
           f"Brier {calibration['brier']:.3f}; " if likeliest else "")  # fmt: skip
    return (
        f"  calibration: {top}pooled ECE {calibration['reliability']['ece']:.3f}, endpoint NLL {calibration['nll']:.2f} (sigma: {calibration['nll_std']})\n"
        f"  closest mode's 90 % error along/across, worst probability bin [m]: {', '.join(steps)}"
    )


def along_path_line(along_path: dict) -> str:
    """The along-path miss shares of a live report's predictors, one line."""
    names = {"tnt_k1": "TNT K=1", "constant_velocity": "CV", "constant_speed_lane": "lane"}

    def cell(name: str, entry: dict) -> str:
        label = names.get(name, name.replace("tnt_k", "TNT K="))
        if not entry["misses"]:
            return f"{label} no misses"
        behind = f" ({100 * entry['behind_share']:.0f} % behind)" if entry["behind_share"] is not None else ""
        return f"{label} {100 * entry['along_share']:.0f} % of {entry['misses']}{behind}"

    return "  misses along the closest mode's path (behind it: slower than predicted): " + ", ".join(cell(n, e) for n, e in along_path.items())


def format_report(report: dict) -> str:
    """The report as text tables."""
    k, m = report["num_modes"], report["num_targets"]
    lines = []

    def row(name: str, metrics: dict) -> str:
        def cell(entry: dict) -> str:
            if not entry["count"]:
                return f"{'-':>7} {'-':>7} {'-':>6}"
            return f"{entry['min_ade']:7.3f} {entry['min_fde']:7.3f} {100 * entry['miss_rate']:5.1f}%"

        return f"  {name:<22} {cell(metrics['all'])}   {cell(metrics['maneuvering'])}"

    for label, result in report["scenarios"].items():
        lines.append(f"{label}: {result['windows']} windows, {result['maneuvering_windows']} maneuvering (CV FDE > {MANEUVER_CV_FDE} m)")
        lines.append(f"  {'':<22} {'all: ADE':>7} {'FDE':>7} {'MR@2m':>6}   {'maneuvering: ADE':>7} {'FDE':>7} {'MR@2m':>6}")
        lines.append(row("TNT K=1", result["tnt_k1"]))
        lines.append(row(f"TNT K={k}", result[f"tnt_k{k}"]))
        lines.append(row("constant velocity", result["constant_velocity"]))
        lines.append(row("const. speed on lane", result["constant_speed_lane"]))
        if "calibration" in result:
            lines.append(calibration_line(result["calibration"]))
        if "along_path" in result:  # the live view's; reports from before it lack it
            lines.append(along_path_line(result["along_path"]))
        if "breakdown" not in result:  # the live view has none
            continue
        b = result["breakdown"]
        lines.append("  per stage (S1 rows: ADE is the endpoint error)")
        lines.append(row(f"S1 M={m}", b[f"s1_m{m}"]))
        lines.append(row(f"S1 K={k}", b[f"s1_k{k}"]))
        lines.append(row(f"S1+S2 M={m}", b[f"s1s2_m{m}"]))
        lines.append(row(f"S1+S2 K={k}", b[f"s1s2_k{k}"]))
        lines.append(row(f"S1+S2+S3 K={k}", b[f"s1s2s3_k{k}"]))
    return "\n".join(lines)
