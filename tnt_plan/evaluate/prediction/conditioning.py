"""Open-loop scores of forecasts conditioned on the ego's plan (``Scene.ego_plan``), on live scenes.

The scenes are those of the live view (``open_loop.live_forecasts``): recorded by ``SceneRecorder`` in episodes with
highway-env's IDM ego, every agent within ``forecast_range`` of the ego scored. The same scenes are forecast three ways:

- **unconditioned**: the scene as recorded (``ego_plan`` None), scored against what the agents did;
- **actual future**: ``ego_plan`` = the ego's true next T positions (``recorder.future(EGO_ID, step, T)``), against the
  same truth. The scenes are kept and forecast after the episode, once the ego's future is known;
- **counterfactual** (intersection, roundabout): at the scored instants where the real ego enters the junction within
  T steps, the simulation is forked there (``fork``: a deep copy of the env, whose RNG is copied with it, so that a fork
  driven as the real env was reproduces its future: ``replay_error``), the ego is made to stop before the entry instead
  (``StopBeforeEntry``), T steps are simulated, and the other agents' futures in the fork are the truth and the ego's
  positions the plan. Scored are the forecast conditioned on that plan and the unconditioned forecast, both against the
  counterfactual truth; and both again on the agents whose true future the counterfactual moved (endpoint more than
  ``changed_threshold`` from the real one): where conditioning can matter at all. The junction, its entry and how the
  ego stops: ``counterfactual``.

The machinery is generic over predictors: anything with ``predict(scene, agent_ids) -> {id: AgentForecast}``; one that
ignores ``ego_plan`` (constant velocity) gives the same forecast in every condition.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace

import numpy as np
from tqdm import tqdm

from predictor.metrics import MISS_THRESHOLD, along_path_misses, calibration_samples, calibration_summary, prediction_metrics
from tnt_plan.evaluate.prediction.counterfactual import (
    JUNCTION_SCENARIOS, SKIPS, Counterfactual, CounterfactualSettings, counterfactual_stop, fork, is_junction_lane, replay_error,
    simulate,
)  # fmt: skip
from tnt_plan.forecast import AgentForecast
from tnt_plan.highway import DT, EGO_ID, SceneRecorder
from tnt_plan.highway.datagen import start_episode
from tnt_plan.scene import FUTURE_STEPS, Scene

NUM_MODES = 6  # minFDE_6 and brier-minFDE_6, Argoverse 2's K
CONDITIONS = ("unconditioned", "actual_future", "counterfactual", "counterfactual_unconditioned")


@dataclass
class EpisodeRecord:
    """One recorded episode: the recorder, the scored instants (step, scene, agents near the ego), the ego's lane at
    every step, the counterfactuals, and how many junction instants gave none, by reason (``SKIPS``: the ego could not
    stop before the entry; no road from the ego's lane to the approach lane)."""

    recorder: SceneRecorder
    instants: list[tuple[int, Scene, list[int]]]
    ego_lanes: list[tuple]
    counterfactuals: dict[int, Counterfactual] = field(default_factory=dict)
    skipped: dict[str, int] = field(default_factory=lambda: dict.fromkeys(SKIPS, 0))


def record_episode(
    scenario: str, seed: int, episode: int, ranges: dict | None = None, every: int = 10, forecast_range: float = 60.0,
    default_traffic: bool = False, horizon: int = FUTURE_STEPS, settings: CounterfactualSettings | None = None,
    duration: float | None = None, counterfactuals: bool = True,
) -> EpisodeRecord:  # fmt: skip
    """One IDM-ego episode as the live view drives it (``open_loop._live_episode``), keeping the scored scenes, and, in
    a junction scenario, forking the env at every scored instant off the junction; after the episode, each fork whose
    instant the real ego entered the junction within ``horizon`` steps is driven with the ego stopping before the entry
    (module docstring), the others discarded.

    :param duration: seconds to simulate (default the scenario's ``data_duration``, as the live view)
    :param counterfactuals: False: no forks, only the scenes (what the actual-future condition needs)
    """
    settings = CounterfactualSettings() if settings is None else settings
    env, traffic = start_episode(scenario, seed, episode, duration=duration, ranges=ranges, default=default_traffic)
    recorder = SceneRecorder()  # the planner's own recorder and defaults
    recorder.reset(env)
    steps = int(round(traffic["duration"] / DT))
    junction = counterfactuals and scenario in JUNCTION_SCENARIOS
    lanes = [tuple(env.unwrapped.vehicle.lane_index)]
    record = EpisodeRecord(recorder, [], lanes)
    forks = {}  # step -> (env copy, {agent: vehicle copy}), and a second copy to replay unchanged
    for step in range(steps):
        if step % every == 0:
            scene = recorder.scene()
            ego = scene.current(EGO_ID)[:2]
            near = [int(a) for a in scene.agent_ids if a != EGO_ID and np.linalg.norm(scene.current(a)[:2] - ego) <= forecast_range]
            if near:
                record.instants.append((recorder.step, scene, near))
                if junction and not is_junction_lane(scenario, lanes[-1]):
                    vehicles = {a: recorder.vehicle(a) for a in [EGO_ID, *near]}
                    forks[recorder.step] = [fork(env, vehicles) for _ in range(2 if settings.replay else 1)]
        env.step(np.zeros(2, dtype=np.float32))  # the IDM ego ignores the action
        recorder.record(env)
        lanes.append(tuple(env.unwrapped.vehicle.lane_index))
        if env.unwrapped.vehicle.crashed:
            break
    env.close()
    for step, copies in forks.items():
        result = counterfactual_stop(scenario, *copies[0], lanes, step, horizon, settings)
        if isinstance(result, str):
            record.skipped[result] += 1
        elif result is not None:
            if settings.replay:
                replayed = simulate(*copies[1], horizon)
                result.replay_error = replay_error(replayed, recorder, step)
            record.counterfactuals[step] = result
    return record


@dataclass
class Samples:
    """One condition's scored samples: per predictor its forecasts, and the truths, plans and (episode, step, agent) keys."""

    forecasts: dict[str, list[AgentForecast]]
    truth: list[np.ndarray] = field(default_factory=list)
    plans: list[np.ndarray | None] = field(default_factory=list)
    keys: list[tuple[int, int, int]] = field(default_factory=list)

    @classmethod
    def empty(cls, names) -> Samples:
        return cls({name: [] for name in names})

    def add(self, key, truth, plan, forecasts: dict[str, AgentForecast]) -> None:
        self.keys.append(key)
        self.truth.append(truth)
        self.plans.append(plan)
        for name, forecast in forecasts.items():
            self.forecasts[name].append(forecast)

    def extend(self, other: Samples) -> None:
        self.truth += other.truth
        self.plans += other.plans
        self.keys += other.keys
        for name in self.forecasts:
            self.forecasts[name] += other.forecasts[name]


def _predict(predictors: dict, scene: Scene, agents: list[int], horizon: int) -> dict[str, dict[int, AgentForecast]]:
    out = {}
    for name, predictor in predictors.items():
        forecasts = predictor.predict(scene, agents)
        for agent in agents:
            if forecasts[agent].horizon != horizon:
                raise ValueError(f"predictor {name!r} forecast {forecasts[agent].horizon} steps, the evaluation's horizon is {horizon}")
        out[name] = forecasts
    return out


def episode_samples(predictors: dict, record: EpisodeRecord, episode: int = 0, horizon: int = FUTURE_STEPS,
                    changed_threshold: float = 1.0) -> tuple[dict[str, Samples], list[bool]]:  # fmt: skip
    """Every condition's samples of one recorded episode (``CONDITIONS``), and per counterfactual sample whether its
    agent's future changed (its real future known and its endpoint moved more than ``changed_threshold``).

    The unconditioned and actual-future samples are the same agents of the same scenes: those whose own future and the
    ego's are known; the two counterfactual conditions are the same agents too (those whose counterfactual future is).
    """
    names = list(predictors)
    samples = {condition: Samples.empty(names) for condition in CONDITIONS}
    changed = []
    recorder = record.recorder
    for step, scene, near in record.instants:
        unconditioned = _predict(predictors, scene, near, horizon)
        plan = recorder.future(EGO_ID, step, horizon)
        if plan is not None:
            actual = _predict(predictors, replace(scene, ego_plan=plan), near, horizon)
            for agent in near:
                future = recorder.future(agent, step, horizon)
                if future is None:
                    continue
                key = (episode, step, agent)
                samples["unconditioned"].add(key, future, None, {n: unconditioned[n][agent] for n in names})
                samples["actual_future"].add(key, future, plan, {n: actual[n][agent] for n in names})
        counterfactual = record.counterfactuals.get(step)
        if counterfactual is None or not np.isfinite(counterfactual.ego).all():
            continue
        agents = [a for a in near if np.isfinite(counterfactual.agents[a]).all()]
        if not agents:
            continue
        forked = _predict(predictors, replace(scene, ego_plan=counterfactual.ego), agents, horizon)
        for agent in agents:
            truth, key = counterfactual.agents[agent], (episode, step, agent)
            samples["counterfactual"].add(key, truth, counterfactual.ego, {n: forked[n][agent] for n in names})
            samples["counterfactual_unconditioned"].add(key, truth, None, {n: unconditioned[n][agent] for n in names})
            real = recorder.future(agent, step, horizon)
            changed.append(real is not None and float(np.linalg.norm(truth[-1] - real[-1])) > changed_threshold)
    return samples, changed


def stack_forecasts(forecasts: list[AgentForecast]) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """(N, K, T, 2) trajectories, (N, K) probabilities and (N, K, T, 2) position std (None unless all have one), with
    forecasts of fewer modes than the most padded by their likeliest mode at probability 0 (which changes no min, no
    likeliest mode and no closest mode: a tie goes to the first)."""
    k = max(f.num_modes for f in forecasts)

    def pad(array: np.ndarray, fill: np.ndarray) -> np.ndarray:
        return np.concatenate([array, np.repeat(fill[None], k - len(array), axis=0)]) if len(array) < k else array

    trajectories = np.array([pad(f.trajectories, f.trajectories[0]) for f in forecasts])
    probabilities = np.array([np.concatenate([f.probabilities, np.zeros(k - f.num_modes)]) for f in forecasts])
    stds = [f.position_std for f in forecasts]
    std = np.array([pad(s, s[0]) for s in stds]) if all(s is not None for s in stds) else None
    return trajectories, probabilities, std


def brier_min_fde(predictions: np.ndarray, probabilities: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """(N,) Argoverse 2's brier-minFDE: the endpoint error of the mode whose endpoint is closest to the truth's, plus
    (1 - its probability)^2."""
    fde = np.linalg.norm(np.asarray(predictions)[:, :, -1] - np.asarray(truth)[:, None, -1], axis=-1)
    closest = fde.argmin(axis=1)
    rows = np.arange(len(closest))
    return fde[rows, closest] + (1.0 - np.asarray(probabilities)[rows, closest]) ** 2


def condition_metrics(forecasts: list[AgentForecast], truth, k: int = NUM_MODES) -> dict:
    """minFDE_k, MR@2m, brier-minFDE_k, the likeliest mode's ECE (``calibration_summary``'s "likeliest"), the
    along-path miss shares (``along_path_misses``) at k of forecasts against their (N, T, 2) truths."""
    if not forecasts:
        return {"count": 0, "modes": None, "min_fde": None, "min_ade": None, "miss_rate": None, "brier_min_fde": None,
                "likeliest_ece": None, "likeliest_hit_rate": None, "likeliest_probability": None, "along_path": None}  # fmt: skip
    truth = np.asarray(truth, dtype=float)
    trajectories, probabilities, std = stack_forecasts(forecasts)
    k = min(k, trajectories.shape[1])
    at_k = trajectories[:, :k]
    accuracy = prediction_metrics(at_k, truth)
    likeliest = calibration_summary(calibration_samples(trajectories, probabilities, truth, std))["likeliest"]
    return {
        "count": len(forecasts),
        "modes": k,
        "min_fde": accuracy["min_fde"],
        "min_ade": accuracy["min_ade"],
        "miss_rate": accuracy["miss_rate"],
        "brier_min_fde": float(brier_min_fde(at_k, probabilities[:, :k], truth).mean()),
        "likeliest_ece": likeliest["ece"],
        "likeliest_hit_rate": likeliest["hit_rate"],
        "likeliest_probability": likeliest["mean_probability"],
        "along_path": along_path_misses(at_k, truth),
    }


def _likeliest_endpoints(forecasts: list[AgentForecast]) -> np.ndarray:
    return np.array([f.trajectories[int(np.argmax(f.probabilities)), -1] for f in forecasts]).reshape(-1, 2)


def _mean(values: np.ndarray) -> float | None:
    return float(np.mean(values)) if len(values) else None


def conditioning_entry(predictors: dict, samples: dict[str, Samples], changed: list[bool], records: list[EpisodeRecord]) -> dict:
    """The report of one scenario from its pooled samples (``episode_samples``) and records."""
    changed = np.asarray(changed, dtype=bool)
    cf, cf_plain = samples["counterfactual"], samples["counterfactual_unconditioned"]
    real_shift = []  # how far the counterfactual moved each agent's endpoint, where its real future is known
    for (episode, step, agent), truth in zip(cf.keys, cf.truth):
        real = records[episode].recorder.future(agent, step, len(truth))
        real_shift.append(np.nan if real is None else float(np.linalg.norm(truth[-1] - real[-1])))
    real_shift = np.asarray(real_shift)
    counterfactuals = [c for r in records for c in r.counterfactuals.values()]
    replays = [c.replay_error for c in counterfactuals if c.replay_error is not None]
    entry = {
        "instants": sum(len(r.instants) for r in records),
        "samples": len(samples["unconditioned"].truth),
        "counterfactual": {
            "instants": len(counterfactuals),
            "skipped": {reason: sum(r.skipped[reason] for r in records) for reason in SKIPS},
            "agents": len(cf.truth),
            "agents_with_real_future": int(np.isfinite(real_shift).sum()),
            "changed_agents": int(changed.sum()),
            "truth_shift_mean": _mean(real_shift[np.isfinite(real_shift)]),
            "replay_error_max": max(replays) if replays else None,
            "forks": [{"episode": e, "step": c.step, "entry_in": c.entry_in, "approach": list(c.approach), "to_stop": c.to_stop,
                       "deceleration": c.deceleration, "short_of_entry": c.short_of_entry, "replay_error": c.replay_error}
                      for e, r in enumerate(records) for c in r.counterfactuals.values()],  # fmt: skip
        },
        "predictors": {},
    }
    for name, predictor in predictors.items():
        config = getattr(predictor, "config", None)
        shift = np.linalg.norm(_likeliest_endpoints(cf.forecasts[name]) - _likeliest_endpoints(cf_plain.forecasts[name]), axis=1)
        entry["predictors"][name] = {
            "reads_ego_plan": getattr(config, "conditioned", None) if config is not None else None,
            **{condition: condition_metrics(samples[condition].forecasts[name], samples[condition].truth) for condition in CONDITIONS},
            "changed": {
                condition: condition_metrics([f for f, c in zip(samples[condition].forecasts[name], changed) if c],
                                             [t for t, c in zip(samples[condition].truth, changed) if c])
                for condition in ("counterfactual", "counterfactual_unconditioned")
            },  # fmt: skip
            # how far conditioning on the stop moved the likeliest endpoint, beside how far the stop moved the truth
            "forecast_shift_mean": _mean(shift),
            "forecast_shift_changed_mean": _mean(shift[changed]),
        }
    return entry


def evaluate_conditioning(
    predictors: dict, scenario: str, episodes: int, seed: int, ranges: dict | None = None, every: int = 10,
    forecast_range: float | None = None, progress: bool = True, default_traffic: bool = False,
    settings: CounterfactualSettings | None = None, duration: float | None = None,
) -> dict:  # fmt: skip
    """The conditioning report: every predictor unconditioned, conditioned on the ego's actual future, and on a
    counterfactual stop before the junction (module docstring), on live scenes of ``episodes`` IDM-ego episodes
    (``open_loop.live_forecasts``' parameters).

    :param predictors: {name: predictor}, each with ``predict(scene, agent_ids)``
    :return: {"view": "conditioning", "settings", "scenarios": {scenario: ``conditioning_entry``}}
    """
    from planner import PlannerConfig

    if episodes < 1 or every < 1:
        raise ValueError(f"episodes and every must be >= 1, got {episodes} and {every}")
    if not predictors:
        raise ValueError("no predictors to evaluate")
    settings = CounterfactualSettings() if settings is None else settings
    forecast_range = PlannerConfig().forecast_range if forecast_range is None else forecast_range
    pooled = {condition: Samples.empty(predictors) for condition in CONDITIONS}
    changed, records = [], []
    for episode in tqdm(range(episodes), desc=f"conditioning {scenario}", unit="episode", disable=not progress):
        record = record_episode(scenario, seed, episode, ranges, every, forecast_range, default_traffic, FUTURE_STEPS, settings, duration)
        samples, flags = episode_samples(predictors, record, episode, FUTURE_STEPS, settings.changed_threshold)
        records.append(record)
        for condition in CONDITIONS:
            pooled[condition].extend(samples[condition])
        changed += flags
    if not pooled["unconditioned"].truth:
        raise ValueError(f"no {scenario} agent within {forecast_range} m of the ego had a full future to score")
    view = {"episodes": episodes, "seed": seed, "ranges": ranges, "every": every, "forecast_range": forecast_range,
            "traffic": "default" if default_traffic else "drawn", "horizon": FUTURE_STEPS, "duration": duration,
            "counterfactual": asdict(settings), "predictors": list(predictors)}  # fmt: skip
    return {"view": "conditioning", "settings": view, "num_modes": NUM_MODES, "miss_threshold": MISS_THRESHOLD,
            "scenarios": {scenario: conditioning_entry(predictors, pooled, changed, records)}}  # fmt: skip


PREDICTOR_NAMES = ("tnt", "cv")


def conditioning_predictors(names: list[str], weights=None) -> dict:
    """{name: predictor} for the names of ``PREDICTOR_NAMES``: "tnt" (the shipped weights, or ``weights``), "cv"
    (constant velocity, which ignores the plan: the reference every condition shares)."""
    unknown = [n for n in names if n not in PREDICTOR_NAMES]
    if unknown or not names:
        raise ValueError(f"unknown predictors {unknown or names}; known: {', '.join(PREDICTOR_NAMES)}")
    out = {}
    for name in names:
        if name == "tnt":
            from predictor.tnt import TNT

            out[name] = TNT() if weights is None else TNT.load(weights)
        else:
            from tnt_plan.forecast import ConstantVelocity

            out[name] = ConstantVelocity()
    return out


LABELS = {
    "unconditioned": "(a) unconditioned",
    "actual_future": "(b) on actual future",
    "counterfactual": "(c) on the stop",
    "counterfactual_unconditioned": "(c) unconditioned",
}


def _cell(value, spec: str, percent: bool = False) -> str:
    """``value`` formatted by ``spec`` (as a percentage with a % sign), "-" in its width when None."""
    width = int(spec.split(".")[0]) + percent
    return f"{'-':>{width}}" if value is None else (f"{100 * value:{spec}}%" if percent else f"{value:{spec}}")


def format_conditioning(report: dict) -> str:
    """The report as a text table per scenario: per predictor and condition N, minFDE_6, MR@2m, brier-minFDE, the
    likeliest mode's ECE and the along-path miss shares; the counterfactual's counts above it."""
    lines = []
    threshold = report["settings"]["counterfactual"]["changed_threshold"]
    for scenario, entry in report["scenarios"].items():
        cf = entry["counterfactual"]
        replay = "-" if cf["replay_error_max"] is None else f"{cf['replay_error_max']:.1e} m"
        lines.append(f"{scenario}: {entry['instants']} instants, {entry['samples']} agents scored; counterfactual stops at "
                     f"{cf['instants']} junction instants ({cf['skipped']['cannot_stop']} could not stop), {cf['agents']} agents, "
                     f"{cf['changed_agents']} of {cf['agents_with_real_future']} moved > {threshold:g} m; unchanged fork's replay error {replay}")  # fmt: skip
        lines.append(f"  {'':<28} {'N':>5} {'minFDE6':>8} {'MR@2m':>6} {'brier':>6} {'ECE':>6} {'along':>6} {'behind':>6}")

        def row(label: str, m: dict) -> str:
            along = m["along_path"] or {}
            return (f"  {label:<28} {m['count']:5d} {_cell(m['min_fde'], '8.3f')} {_cell(m['miss_rate'], '5.1f', True)} "
                    f"{_cell(m['brier_min_fde'], '6.3f')} {_cell(m['likeliest_ece'], '6.3f')} "
                    f"{_cell(along.get('along_share'), '5.1f', True)} {_cell(along.get('behind_share'), '5.1f', True)}")  # fmt: skip

        for name, result in entry["predictors"].items():
            for condition in CONDITIONS:
                lines.append(row(f"{name} {LABELS[condition]}", result[condition]))
            for condition, metrics in result["changed"].items():
                lines.append(row(f"{name} {LABELS[condition]}, moved", metrics))
            shift = result["forecast_shift_mean"]
            if shift is not None:
                lines.append(f"  {name}: conditioning on the stop moved the likeliest endpoint {shift:.2f} m on average "
                             f"(the truth moved {cf['truth_shift_mean'] or 0.0:.2f} m)")  # fmt: skip
        lines.append("  along: share of misses (> 2 m) along the closest mode's path; behind: of those, the truth behind it (slower)")
    return "\n".join(lines)


def actual_future_forecasts(predictor, scenario: str, episodes: int, seed: int, ranges: dict | None = None, every: int = 10,
                            forecast_range: float = 60.0, progress: bool = True) -> tuple[list[AgentForecast], np.ndarray]:  # fmt: skip
    """``predictor``'s forecasts of the live view's scenes conditioned on the ego's actual future (``ego_plan``), and the
    (N, T, 2) true futures: the agents whose own and the ego's futures are known (``episode_samples``' actual_future)."""
    forecasts, truth = [], []
    for episode in tqdm(range(episodes), desc=f"actual-future {scenario}", unit="episode", disable=not progress):
        record = record_episode(scenario, seed, episode, ranges, every, forecast_range, counterfactuals=False)
        for step, scene, near in record.instants:
            plan = record.recorder.future(EGO_ID, step, FUTURE_STEPS)
            if plan is None:
                continue
            made = predictor.predict(replace(scene, ego_plan=plan), near)
            for agent in near:
                future = record.recorder.future(agent, step, FUTURE_STEPS)
                if future is not None:
                    forecasts.append(made[agent])
                    truth.append(future)
    return forecasts, np.array(truth).reshape(-1, FUTURE_STEPS, 2)
