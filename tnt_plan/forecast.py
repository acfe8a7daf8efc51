"""The forecast contract: K weighted future trajectories per agent, and the Predictor protocol.

Numpy only; imports nothing else from the project except ``tnt_plan.scene`` (its time step, the Scene type).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

from tnt_plan.scene import DT, FUTURE_STEPS

if TYPE_CHECKING:
    from tnt_plan.scene import Scene

PROBABILITY_TOLERANCE = 1e-4
CV_ACCELERATION_STD = 2.2  # m/s^2; see ConstantVelocity


def _frozen(values, dtype=float) -> np.ndarray:
    """A read-only copy: a forecast is checked once, when it is made, and cannot change after."""
    array = np.array(values, dtype=dtype)
    array.setflags(write=False)
    return array


def _owned(values) -> np.ndarray:
    """``_frozen`` of an array that nothing else holds: itself, made read-only, where it is float64 already."""
    if not isinstance(values, np.ndarray) or values.dtype != np.float64:
        return _frozen(values)
    values.setflags(write=False)
    return values


@dataclass(frozen=True)
class TargetSelection:
    """What a target-driven predictor chose its modes from (TNT's stage 1), world frame; for plots.

    Its arrays are read-only copies.

    :param candidates: (C, 2) target candidates
    :param candidate_probabilities: (C,) their stage-1 probabilities
    :param targets: (M, 2) the M kept targets (candidate + offset), likeliest first
    :param target_probabilities: (M,) their stage-1 probabilities
    """

    candidates: np.ndarray
    candidate_probabilities: np.ndarray
    targets: np.ndarray
    target_probabilities: np.ndarray

    def __post_init__(self) -> None:
        for points, scores in (("candidates", "candidate_probabilities"), ("targets", "target_probabilities")):
            xy = _frozen(getattr(self, points))
            p = _frozen(getattr(self, scores))
            if xy.ndim != 2 or xy.shape[1] != 2 or p.shape != (len(xy),):
                raise ValueError(f"TargetSelection: {points} must be (N, 2) and {scores} (N,), got {xy.shape} and {p.shape}")
            if not (np.isfinite(xy).all() and np.isfinite(p).all()):
                raise ValueError(f"TargetSelection: {points} or {scores} contain NaN or infinite values")
            object.__setattr__(self, points, xy)
            object.__setattr__(self, scores, p)


@dataclass(frozen=True)
class AgentForecast:
    """K world-frame trajectories at dt, 2 dt, ..., T dt, with probabilities sorted descending.

    ``target_selection`` is optional: a target-driven predictor may say which targets it chose from.
    ``position_std`` is optional too: how far the agent may lie from each mode at each step, should it take that mode,
    as a standard deviation along the mode's direction of travel and across it [m] (TNT's comes from its validation
    errors, ``tnt-plan calibrate``). Any predictor may give one; a planner reads it without knowing which.
    The arrays are read-only copies, checked here once: whoever receives a forecast can rely on them.
    """

    agent_id: int
    trajectories: np.ndarray  # (K, T, 2)
    probabilities: np.ndarray  # (K,)
    dt: float = DT
    target_selection: TargetSelection | None = None
    position_std: np.ndarray | None = None  # (K, T, 2) [along, across], m

    def __post_init__(self) -> None:
        trajectories = _frozen(self.trajectories)
        if trajectories.ndim != 3 or trajectories.shape[2] != 2 or 0 in trajectories.shape[:2]:
            raise ValueError(f"agent {self.agent_id}: trajectories must have shape (K, T, 2) with K, T >= 1, got {trajectories.shape}")
        if not np.isfinite(trajectories).all():
            raise ValueError(f"agent {self.agent_id}: trajectories contain NaN or infinite values")
        probabilities = _frozen(self.probabilities)
        if probabilities.shape != (trajectories.shape[0],):
            raise ValueError(f"agent {self.agent_id}: probabilities must have shape ({trajectories.shape[0]},), got {probabilities.shape}")
        if not np.isfinite(probabilities).all():
            raise ValueError(f"agent {self.agent_id}: probabilities contain NaN or infinite values")
        if (probabilities < 0).any():
            raise ValueError(f"agent {self.agent_id}: probabilities must be non-negative, got {probabilities}")
        if abs(probabilities.sum() - 1.0) > PROBABILITY_TOLERANCE:
            raise ValueError(f"agent {self.agent_id}: probabilities must sum to 1, got sum {probabilities.sum():.6f}")
        if (probabilities[1:] - probabilities[:-1] > PROBABILITY_TOLERANCE).any():
            raise ValueError(f"agent {self.agent_id}: probabilities must be sorted descending, got {probabilities}")
        if not np.isfinite(self.dt) or self.dt <= 0:
            raise ValueError(f"agent {self.agent_id}: dt must be positive, got {self.dt}")
        if self.target_selection is not None and not isinstance(self.target_selection, TargetSelection):
            raise ValueError(f"agent {self.agent_id}: target_selection must be a TargetSelection, got {type(self.target_selection).__name__}")
        if self.position_std is not None:
            std = _frozen(self.position_std)
            if std.shape != trajectories.shape:
                raise ValueError(f"agent {self.agent_id}: position_std must have the trajectories' shape {trajectories.shape}, got {std.shape}")
            if not np.isfinite(std).all() or (std < 0).any():
                raise ValueError(f"agent {self.agent_id}: position_std must be finite and non-negative")
            object.__setattr__(self, "position_std", std)
        object.__setattr__(self, "agent_id", int(self.agent_id))
        object.__setattr__(self, "trajectories", trajectories)
        object.__setattr__(self, "probabilities", probabilities)
        object.__setattr__(self, "dt", float(self.dt))

    @classmethod
    def stacked(cls, agent_ids: Sequence[int], trajectories: np.ndarray, probabilities: np.ndarray, dt: float = DT,
                position_std: np.ndarray | None = None, target_selections: Sequence[TargetSelection | None] | None = None,
                copy: bool = True) -> list[AgentForecast]:  # fmt: skip
        """One forecast per agent of stacked arrays (trajectories (S, K, T, 2), probabilities (S, K), position_std
        (S, K, T, 2) or None): what the constructor makes of each row, its checks made once over the stack (a
        predictor's batch: checking 16 agents one by one costs more than forecasting them). Each forecast's arrays are
        read-only views of one read-only copy of the stack. Where any check may fail, every forecast is made by the
        constructor, which says which agent and why. ``copy``: False takes float64 arrays that nothing else holds (a
        predictor's own fresh results) as the copy, made read-only in place."""
        agent_ids = [int(a) for a in agent_ids]
        selections = [None] * len(agent_ids) if target_selections is None else list(target_selections)
        own = _frozen if copy else _owned
        stack, p = own(trajectories), own(probabilities)
        std = None if position_std is None else own(position_std)
        sure = (
            stack.ndim == 4 and stack.shape[3] == 2 and 0 not in stack.shape[1:3] and len(stack) == len(agent_ids) == len(selections)
            and p.shape == stack.shape[:2] and np.isfinite(stack).all() and np.isfinite(p).all() and not (p < 0).any()
            # half the tolerance: a row that the constructor's own sum might take past it is left to the constructor
            and not (np.abs(p.sum(axis=1) - 1.0) > 0.5 * PROBABILITY_TOLERANCE).any()
            and not (p[:, 1:] - p[:, :-1] > PROBABILITY_TOLERANCE).any() and bool(np.isfinite(dt) and dt > 0)
            and all(s is None or isinstance(s, TargetSelection) for s in selections)
            and (std is None or (std.shape == stack.shape and np.isfinite(std).all() and not (std < 0).any()))
        )  # fmt: skip
        if not sure:
            return [
                cls(agent, trajectories[i], probabilities[i], dt, target_selection=selections[i], position_std=None if position_std is None else position_std[i])
                for i, agent in enumerate(agent_ids)
            ]  # fmt: skip
        dt, made, new, setattr_ = float(dt), [], object.__new__, object.__setattr__
        for i, agent in enumerate(agent_ids):
            forecast = new(cls)
            setattr_(forecast, "agent_id", agent)
            setattr_(forecast, "trajectories", stack[i])
            setattr_(forecast, "probabilities", p[i])
            setattr_(forecast, "dt", dt)
            setattr_(forecast, "target_selection", selections[i])
            setattr_(forecast, "position_std", None if std is None else std[i])
            made.append(forecast)
        return made

    @property
    def num_modes(self) -> int:
        return self.trajectories.shape[0]

    @property
    def horizon(self) -> int:
        return self.trajectories.shape[1]

    def shifted(self, steps: int) -> AgentForecast:
        """The forecast ``steps`` steps later: its first ``steps`` points dropped, the end extended at the last
        velocity, as uncertain there as at its last step (a forecast reused between predictions, or a late one); the
        target selection it was made from stays."""
        if int(steps) != steps or steps < 0:
            raise ValueError(f"agent {self.agent_id}: steps must be a non-negative integer, got {steps!r}")
        if steps == 0:
            return self
        trajectories = self.trajectories
        velocity = trajectories[:, -1] - trajectories[:, -2] if trajectories.shape[1] > 1 else np.zeros_like(trajectories[:, -1])
        extension = trajectories[:, -1:] + velocity[:, None] * np.arange(1, steps + 1)[None, :, None]
        moved = np.concatenate([trajectories[:, steps:], extension], axis=1)[:, : trajectories.shape[1]]
        std = self.position_std
        if std is not None:
            std = np.concatenate([std[:, steps:], np.repeat(std[:, -1:], steps, axis=1)], axis=1)[:, : std.shape[1]]
        return AgentForecast(self.agent_id, moved, self.probabilities, self.dt, target_selection=self.target_selection, position_std=std)


@runtime_checkable
class Predictor(Protocol):
    """Anything that forecasts agents of a scene: TNT, constant velocity, an oracle, your model.

    A predictor may also say what it forecasts, as every one here does: ``horizon`` (steps) and ``dt``
    (seconds between them). A planner then refuses, when it is built, a predictor whose forecasts it
    could never use (``planner.Planner``), rather than falling back on every step.
    """

    def predict(self, scene: Scene, agent_ids: Sequence[int] | None = None) -> dict[int, AgentForecast]:
        """Forecast ``agent_ids`` (default: every agent but the ego) in the world frame."""
        ...


def forecast_agents(scene: Scene, agent_ids: Sequence[int] | None) -> list[int]:
    """The agents asked about: every agent but the ego when none are named."""
    if agent_ids is None:
        return [int(a) for a in scene.agent_ids if a != scene.ego_id]
    return [int(a) for a in agent_ids]


class ConstantVelocity:
    """One mode: the current velocity held for the whole horizon. The simplest ``Predictor``: the
    baseline every other is measured against, and the planner's fallback when its predictor fails.

    Its ``position_std`` is that of an unknown constant acceleration, ``acceleration_std * t^2 / 2`` along
    and across the mode. The default 2.2 m/s^2 is the least-squares fit of that curve to the 90 % |error| / 1.645
    of its forecasts on live validation scenes of all five scenarios, pooled (seed 1; 1.3 m at 1 s, 5.1 m at 2 s,
    9.1 m at 3 s along).
    """

    def __init__(self, horizon: int = FUTURE_STEPS, dt: float = DT, acceleration_std: float = CV_ACCELERATION_STD):
        if not np.isfinite(acceleration_std) or acceleration_std < 0:
            raise ValueError(f"acceleration_std must be non-negative and finite, got {acceleration_std}")
        self.horizon, self.dt, self.acceleration_std = horizon, dt, acceleration_std

    def predict(self, scene: Scene, agent_ids: Sequence[int] | None = None) -> dict[int, AgentForecast]:
        steps = np.arange(1, self.horizon + 1)[:, None] * self.dt
        std = np.repeat(0.5 * self.acceleration_std * steps**2, 2, axis=1)[None]  # (1, T, 2)
        result = {}
        for agent in forecast_agents(scene, agent_ids):
            state = scene.current(agent)
            result[agent] = AgentForecast(agent, (state[:2] + steps * state[2:4])[None], np.ones(1), self.dt, position_std=std)
        return result


class Static:
    """One mode: every vehicle held where it is (the planner's "none" predictor)."""

    def __init__(self, horizon: int = FUTURE_STEPS, dt: float = DT):
        self.horizon, self.dt = horizon, dt

    def predict(self, scene: Scene, agent_ids: Sequence[int] | None = None) -> dict[int, AgentForecast]:
        return {
            agent: AgentForecast(agent, np.repeat(scene.current(agent)[None, None, :2], self.horizon, axis=1), np.ones(1), self.dt)
            for agent in forecast_agents(scene, agent_ids)
        }

