"""The planner's step 1: whom it asks its predictor about, when it reuses the last answer, and how it survives a fault.

- The agents within ``PlannerConfig.forecast_range`` of the ego, less those that cannot be where the ego's shifted
  plan puts it when it is there (``PlannerConfig.reach_acceleration``; all of them without it).
- The predictor's last forecasts, shifted to now, while ``PlannerConfig.predict_every`` says they still serve.
- A predictor is another component: in a running episode its failure (it raises, answers with forecasts that do not
  fit, misses agents, answers later than ``PlannerConfig.prediction_budget``) is a fault to survive, and the fallback
  predictor forecasts the step (docs/design.md, "Two kinds of failure"). The fallback's own failure is not caught.
"""

from __future__ import annotations

import time

import numpy as np

from planner.config import PlannerConfig
from planner.errors import PlanningError
from planner.modes import validate_forecasts
from tnt_plan.forecast import AgentForecast
from tnt_plan.scene import Scene


def check_forecasts_reach(name: str, predictor, config: PlannerConfig) -> None:
    """A predictor that says what it forecasts (``horizon`` steps of ``dt``) must cover the planner's horizon at its
    step: otherwise every forecast would be refused mid-episode and the fallback would drive, with the plan looking fine."""
    steps, dt = getattr(predictor, "horizon", None), getattr(predictor, "dt", None)
    kind = type(predictor).__name__
    if isinstance(dt, (int, float)) and abs(dt - config.dt) > 1e-9:
        raise ValueError(f"{name} {kind} forecasts at dt {dt} s but PlannerConfig.dt is {config.dt} s; they must match")
    if isinstance(steps, int) and steps < config.horizon:
        raise ValueError(
            f"PlannerConfig.horizon is {config.horizon} steps but {name} {kind} forecasts {steps}: every forecast would be "
            f"refused and the fallback would drive. Plan at most {steps} steps, or give a predictor that forecasts {config.horizon}"
        )


def agents_to_forecast(scene: Scene, ego: np.ndarray, intended: np.ndarray | None, config: PlannerConfig) -> list[int]:
    """The agents within ``forecast_range`` of the ego's state ``ego`` that can reach the ego's intended positions."""
    distance = np.linalg.norm(scene.history[:, -1, :2] - ego[:2], axis=1)
    near = [int(a) for a, d in zip(scene.agent_ids, distance) if a != scene.ego_id and d <= config.forecast_range]
    return within_reach(scene, near, intended, config)


def within_reach(scene: Scene, near: list[int], intended: np.ndarray | None, config: PlannerConfig) -> list[int]:
    """``near`` less the agents that cannot be where the ego's shifted plan ``intended`` puts it, when it is there
    (``PlannerConfig.reach_acceleration``; every one of them without it, or without a last plan)."""
    if config.reach_acceleration is None or intended is None or not near:
        return near
    rows = np.array([scene.index_of(a) for a in near])
    now = scene.history[rows, -1]
    t = np.arange(1, len(intended) + 1) * config.dt
    ego_length = scene.size[scene.index_of(scene.ego_id), 0]
    reach = (np.hypot(now[:, 2], now[:, 3])[:, None] * t + 0.5 * config.reach_acceleration * t**2
             + 0.5 * (scene.size[rows, 0] + ego_length)[:, None] + config.collision.margin)  # fmt: skip
    can = (np.linalg.norm(intended[None] - now[:, None, :2], axis=2) <= reach).any(axis=1)
    return [a for a, reaches in zip(near, can) if reaches]


def reused_forecasts(predicted: tuple[float, dict[int, AgentForecast]] | None, time_now: float, near: list[int],
                     config: PlannerConfig, junction: bool) -> dict[int, AgentForecast] | None:  # fmt: skip
    """The predictor's last forecasts ``predicted`` (time, forecasts) shifted to now, while ``predict_every`` says they
    still serve, they cover every agent in ``near`` and the last plan saw no junction conflict (``junction``: there the
    go / yield timing reads the crossing traffic's newest forecast); None: ask the predictor."""
    if config.predict_every == 1 or predicted is None or junction:
        return None
    made, forecasts = predicted
    elapsed = int(round((time_now - made) / config.dt))
    if not 0 < elapsed < config.predict_every or any(a not in forecasts for a in near):
        return None
    return {a: forecasts[a].shifted(elapsed) for a in near}


def predict_or_fall_back(predictor, fallback, scene: Scene, near: list[int], config: PlannerConfig,
                         strict: bool) -> tuple[dict[int, AgentForecast], str]:  # fmt: skip
    """``predictor``'s forecasts of ``near``, or ``fallback``'s and why ("" when the predictor's served).

    :param strict: raise ``PlanningError`` instead of falling back
    """
    start = time.perf_counter()
    try:
        forecasts = validate_forecasts(predictor.predict(scene, near), scene, horizon=config.horizon, dt=config.dt)
        missing = sorted(set(near) - set(forecasts))
        elapsed = time.perf_counter() - start
        if missing:
            fault = f"missing: no forecast for agents {missing}"
        elif config.prediction_budget is not None and elapsed > config.prediction_budget:
            fault = f"late: {1000 * elapsed:.0f} ms, budget {1000 * config.prediction_budget:.0f} ms"
        else:
            return forecasts, ""
    except Exception as error:  # noqa: BLE001 - see the module docstring: the predictor's failure is a fault here
        fault = f"{type(error).__name__}: {error}"
    if strict:
        raise PlanningError(f"predictor failed: {fault}")
    return validate_forecasts(fallback.predict(scene, near), scene, horizon=config.horizon, dt=config.dt), fault
