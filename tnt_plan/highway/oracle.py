"""The oracle predictor: each vehicle's real future, from simulating a copy of the env's road.

It is the upper bound a learned predictor is measured against in the closed loop, and it needs the simulator,
so it lives with the highway-env adapter.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence

import numpy as np

from tnt_plan.forecast import AgentForecast, forecast_agents
from tnt_plan.scene import DT, FUTURE_STEPS, Scene


class Oracle:
    """One mode: each vehicle's real future, from simulating a copy of the env's road.

    ``bind(env)`` before use. In the copy the ego repeats its last action; the other vehicles react
    to it as they would. Vehicles that spawn later are not in the scene, so they are not needed.
    """

    def __init__(self, horizon: int = FUTURE_STEPS, dt: float = DT, copy_range: float = 200.0):
        self.horizon, self.dt, self.copy_range = horizon, dt, copy_range
        self.env = None

    def bind(self, env) -> None:
        self.env = env

    def predict(self, scene: Scene, agent_ids: Sequence[int] | None = None) -> dict[int, AgentForecast]:
        if self.env is None:
            raise ValueError("Oracle.predict needs bind(env) first")
        unwrapped = self.env.unwrapped
        agents = forecast_agents(scene, agent_ids)
        if not agents:
            return {}
        # Only vehicles near the ego can reach the forecast agents within the horizon; copying the
        # rest (and the static road network) would only cost time.
        everyone = unwrapped.road.vehicles
        ego = unwrapped.vehicle.position
        near = [v for v in everyone if np.linalg.norm(v.position - ego) <= self.copy_range]
        positions = np.array([v.position for v in near])
        rows = []
        for agent in agents:
            distance = np.linalg.norm(positions - scene.current(agent)[:2], axis=1)
            if distance.min() > 1e-6:
                raise ValueError(f"agent {agent} is not a vehicle of the bound env within {self.copy_range} m of the ego")
            rows.append(int(np.argmin(distance)))
        unwrapped.road.vehicles = near
        try:
            road = copy.deepcopy(unwrapped.road, memo={id(unwrapped.road.network): unwrapped.road.network})
        finally:
            unwrapped.road.vehicles = everyone
        frequency = int(unwrapped.config["simulation_frequency"])
        substeps = int(round(frequency * self.dt))
        paths = np.zeros((len(agents), self.horizon, 2))
        for t in range(self.horizon):
            for _ in range(substeps):
                road.act()
                road.step(1.0 / frequency)
            paths[:, t] = [road.vehicles[row].position for row in rows]
        # The true future: no position error (the copy's ego repeats its last action, the only approximation).
        exact = np.zeros((1, self.horizon, 2))
        return {agent: AgentForecast(agent, paths[i][None], np.ones(1), self.dt, position_std=exact) for i, agent in enumerate(agents)}
