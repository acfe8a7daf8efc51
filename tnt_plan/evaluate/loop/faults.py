"""Faults injected into a closed loop: noisy and missed detections, late and failing predictions, failing QPs.

Everything acts on what the planner receives (the Scene, the predictor's answer, the QP's answer);
the simulator is untouched. Every draw is seeded by (fault seed, episode seed, what, step, agent),
so the same seed gives the same faults for every policy and predictor, and an episode's faults
do not depend on how many steps another part of the loop asked for.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from tnt_plan.forecast import AgentForecast, ConstantVelocity
from tnt_plan.scene import FUTURE_STEPS, Scene

# Stream ids of the draws, so that e.g. the noise never shares random numbers with the dropout.
_NOISE, _DROPOUT, _PREDICTOR, _QP = range(4)


@dataclass(frozen=True)
class FaultSettings:
    """What goes wrong, and how often (all off by default).

    :param position_noise: sigma of the other agents' observed positions [m]
    :param heading_noise: sigma of their observed headings [rad]
    :param velocity_noise: sigma of their observed velocity components [m/s]
    :param dropout: probability that an agent is missed at a step: that observation is invalid,
        and an agent missed now is not in the scene at all (its id comes back with it)
    :param latency: forecasts are made from the scene this many steps old
    :param align_latency: shift late forecasts to now (drop their first ``latency`` steps, extend
        the end at their last velocity); False uses them as if fresh
    :param predictor_failure: probability that the predictor raises at a step
    :param qp_failure: probability that the QP solver stops early at a step (the planner falls back)
    :param seed: the faults' seed, combined with each episode's
    """

    position_noise: float = 0.0
    heading_noise: float = 0.0
    velocity_noise: float = 0.0
    dropout: float = 0.0
    latency: int = 0
    align_latency: bool = True
    predictor_failure: float = 0.0
    qp_failure: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("position_noise", "heading_noise", "velocity_noise"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"FaultSettings.{name} must be non-negative and finite, got {value}")
        for name in ("dropout", "predictor_failure", "qp_failure"):
            value = getattr(self, name)
            if not 0 <= value < 1:
                raise ValueError(f"FaultSettings.{name} must be in [0, 1), got {value}")
        if isinstance(self.latency, bool) or not isinstance(self.latency, int) or self.latency < 0:
            raise ValueError(f"FaultSettings.latency must be an integer >= 0, got {self.latency!r}")

    @property
    def perception(self) -> bool:
        """Whether the scene the planner gets is perturbed (noise or missed detections)."""
        return bool(self.position_noise or self.heading_noise or self.velocity_noise or self.dropout)

    @property
    def active(self) -> bool:
        return any(getattr(self, name) for name in ("position_noise", "heading_noise", "velocity_noise", "dropout", "latency", "predictor_failure", "qp_failure"))

    def to_dict(self) -> dict:
        return asdict(self)


class InjectedFailure(RuntimeError):
    """The predictor failure a ``FaultSettings.predictor_failure`` draw asked for."""


class Faults:
    """One episode's faults: ``perceive`` the recorded scene, wrap the ``predictor``, wrap the planner's QP.

    :param settings: what goes wrong
    :param episode_seed: the episode's seed (the env's)
    """

    def __init__(self, settings: FaultSettings, episode_seed: int):
        self.settings, self.episode_seed = settings, int(episode_seed)
        self.counts = {"missed": 0, "predictor_failures": 0, "late_forecasts": 0, "qp_failures": 0}
        self._observations: dict[tuple[int, int], tuple[np.ndarray, bool]] = {}  # (step, agent) -> (noise, missed)

    def _rng(self, stream: int, *keys: int) -> np.random.Generator:
        # Shifted: history steps before the episode's first are negative, and seed words must not be.
        return np.random.default_rng([self.settings.seed + 2**31, self.episode_seed + 2**31, stream, *(int(k) + 2**31 for k in keys)])

    def _step(self, scene: Scene) -> int:
        return int(round(scene.time / scene.dt))

    def perceive(self, scene: Scene) -> Scene:
        """The scene as noisy, incomplete perception gives it: the ego exact, the others perturbed and sometimes missed."""
        s = self.settings
        if not s.perception:
            return scene
        now = self._step(scene)
        history, valid = scene.history.copy(), scene.valid.copy()
        steps = now - scene.history_steps + np.arange(scene.history_steps + 1)  # absolute step of each history column
        keep = np.ones(len(scene.agent_ids), dtype=bool)
        for row, agent in enumerate(scene.agent_ids.tolist()):
            if agent == scene.ego_id:
                continue
            for column, step in enumerate(steps):
                noise, missed = self._observation(int(step), agent)
                history[row, column] += noise
                valid[row, column] &= not missed
            keep[row] = valid[row, -1]
        self.counts["missed"] += int(np.count_nonzero(~keep))
        history[~valid] = 0.0  # an invalid observation carries no numbers
        return Scene(scene.time, scene.dt, scene.agent_ids[keep], scene.ego_id, history[keep], valid[keep], scene.size[keep],
                     scene.lanes, scene.lane_region)  # fmt: skip

    def _observation(self, step: int, agent: int) -> tuple[np.ndarray, bool]:
        """The noise on agent's observation at ``step`` and whether it was missed: drawn once, the same whenever it is seen again."""
        key = (step, agent)
        if key not in self._observations:
            s = self.settings
            sigma = np.array([s.position_noise, s.position_noise, s.velocity_noise, s.velocity_noise, s.heading_noise])
            noise = self._rng(_NOISE, step, agent).normal(size=5) * sigma if sigma.any() else np.zeros(5)
            missed = bool(s.dropout) and self._rng(_DROPOUT, step, agent).random() < s.dropout
            self._observations[key] = (noise, missed)
        return self._observations[key]

    def predictor(self, predictor) -> FaultyPredictor:
        return FaultyPredictor(predictor, self)

    def wrap_qp(self, planner) -> None:
        """Make ``planner.solve_qp`` stop early (fail) in a ``qp_failure`` fraction of steps (this instance only)."""
        if not self.settings.qp_failure:
            return
        solve = planner.solve_qp
        calls = [0]

        def failing(qp, problem):
            calls[0] += 1
            if self._rng(_QP, calls[0]).random() < self.settings.qp_failure:
                self.counts["qp_failures"] += 1
                solution = solve(qp, problem)
                solution.ok, solution.status = False, "stopped early (injected)"
                return solution
            return solve(qp, problem)

        planner.solve_qp = failing


class FaultyPredictor:
    """A predictor that answers late (from an old scene) and sometimes raises, as ``FaultSettings`` says."""

    def __init__(self, predictor, faults: Faults):
        self.inner, self.faults = predictor, faults
        self._scenes: list[Scene] = []

    def predict(self, scene: Scene, agent_ids=None) -> dict[int, AgentForecast]:
        s, faults = self.faults.settings, self.faults
        self._scenes = [old for old in self._scenes if old.time < scene.time] + [scene]  # a new episode starts over
        self._scenes = self._scenes[-(s.latency + 1) :]
        if s.predictor_failure and faults._rng(_PREDICTOR, faults._step(scene)).random() < s.predictor_failure:
            faults.counts["predictor_failures"] += 1
            raise InjectedFailure("predictor failure (injected)")
        if not s.latency:
            return self.inner.predict(scene, agent_ids)
        old = self._scenes[0]
        delay = int(round((scene.time - old.time) / scene.dt))
        asked = [int(a) for a in (agent_ids if agent_ids is not None else scene.agent_ids) if a != scene.ego_id]
        seen = set(old.agent_ids.tolist())
        late = self.inner.predict(old, [a for a in asked if a in seen]) if any(a in seen for a in asked) else {}
        faults.counts["late_forecasts"] += int(delay > 0)
        # Agents the old scene did not have get constant velocity from the current one.
        fresh = ConstantVelocity(horizon=max((f.horizon for f in late.values()), default=FUTURE_STEPS), dt=scene.dt).predict(scene, [a for a in asked if a not in late])
        if s.align_latency and delay:
            late = {a: f.shifted(delay) for a, f in late.items()}
        return {**late, **fresh}
