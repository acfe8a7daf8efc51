"""One episode step by step: what ``tnt-plan plot episode`` draws.

Per recorded state (the start and after every step): the time, the ego's speed, the gap to the vehicle ahead in its
lane band (``metrics.gap_ahead``) and nuPlan's time to collision (``metrics.time_to_collision``). Per step: the
acceleration and steering highway-env applied to the ego (its vehicle's ``action``: the MPC's command mapped back, or
the IDM driver's own), the plan's junction decision ("go", "yield", "" where nothing crosses; None for the IDM ego)
and whether the plan was a fallback. Infinite gaps and TTCs are None, as JSON holds no infinity.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from tnt_plan.evaluate.loop.metrics import gap_ahead, speeds


@dataclass
class StepLog:
    """What each step did, appended after its ``env.step``."""

    acceleration: list = field(default_factory=list)  # m/s^2
    steering: list = field(default_factory=list)  # rad
    junction: list = field(default_factory=list)
    fallback: list = field(default_factory=list)

    def add(self, env, plan=None) -> None:
        """The ego's applied action, and ``plan``'s decision (None: the IDM ego, which has no plan)."""
        action = getattr(env.unwrapped.vehicle, "action", None) or {}
        self.acceleration.append(_finite_or_none(action.get("acceleration")))
        self.steering.append(_finite_or_none(action.get("steering")))
        self.junction.append(None if plan is None else plan.junction)
        self.fallback.append(None if plan is None else bool(plan.fallback))


def _finite_or_none(value) -> float | None:
    return float(value) if value is not None and np.isfinite(value) else None


def episode_trace(log: StepLog, ego: np.ndarray, others: np.ndarray, valid: np.ndarray, sizes: tuple, dt: float,
                  ttc: np.ndarray) -> dict:  # fmt: skip
    """The episode's trace (module docstring) from its ``log`` and the recorded tracks.

    :param ego: the ego's states (T, 5); ``others`` (A, T, 5) with ``valid`` (A, T); ``sizes``: the ego's (2,) and the
        others' (A, 2) lengths and widths
    :param ttc: (T,) ``metrics.time_to_collision`` of these tracks (the episode's driving metrics read the same)
    """
    if len(log.acceleration) > len(ego):
        raise ValueError(f"{len(log.acceleration)} steps logged but only {len(ego)} states recorded")
    if np.shape(ttc) != (len(ego),):
        raise ValueError(f"ttc must have one value per recorded state, shape ({len(ego)},), got {np.shape(ttc)}")
    ego_size, other_sizes = np.asarray(sizes[0], dtype=float), np.asarray(sizes[1], dtype=float).reshape(-1, 2)
    gap = gap_ahead(ego, others, valid, (float(ego_size[0]), other_sizes[:, 0]))
    finite = lambda values: [round(float(v), 4) if np.isfinite(v) else None for v in values]  # noqa: E731
    return {
        "dt": dt,
        "time": [round(k * dt, 6) for k in range(len(ego))],
        "speed": finite(speeds(ego)),
        "gap_ahead": finite(gap),
        "ttc": finite(ttc),
        "acceleration": [None if v is None else round(v, 4) for v in log.acceleration],
        "steering": [None if v is None else round(v, 5) for v in log.steering],
        "junction": list(log.junction),
        "fallback": list(log.fallback),
    }
