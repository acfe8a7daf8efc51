"""Baseline predictors, each a ``Predictor``: constant velocity (``tnt_plan.forecast``), constant speed
along the lane, vehicles held still, and the oracle."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from tnt_plan.forecast import AgentForecast, ConstantVelocity
from tnt_plan.scene import DT, FUTURE_STEPS, Lane, Scene, arc_length


def _agents(scene: Scene, agent_ids: Sequence[int] | None) -> list[int]:
    if agent_ids is None:
        return [int(a) for a in scene.agent_ids if a != scene.ego_id]
    return [int(a) for a in agent_ids]


class ConstantSpeedLane:
    """One mode: the current speed along the closest lane (and its successors); constant velocity off-lane.

    A lane is a candidate when its centerline is within ``max_offset`` of the agent and its
    direction within ``max_angle`` of the agent's heading. Its successors are the planner's
    (``planner.lanes.LaneGraph.successor``: the lane that starts where it ends, straight on at a fork).
    """

    def __init__(self, horizon: int = FUTURE_STEPS, dt: float = DT, max_offset: float = 3.0, max_angle: float = np.pi / 4):
        self.horizon, self.dt = horizon, dt
        self.max_offset, self.max_angle = max_offset, max_angle
        self.fallback = ConstantVelocity(horizon, dt)

    def _closest(self, lanes: list[Lane], position: np.ndarray, heading: float) -> tuple[int, int] | None:
        """(lane index, nearest point index) of the closest candidate lane, or None."""
        best, best_distance = None, self.max_offset
        for k, lane in enumerate(lanes):
            line = lane.centerline
            distance = np.linalg.norm(line - position, axis=1)
            i = int(np.argmin(distance))
            j = min(i + 1, len(line) - 1)
            k_before = max(j - 1, 0)
            direction = np.arctan2(*(line[j] - line[k_before])[::-1])
            angle = abs((direction - heading + np.pi) % (2 * np.pi) - np.pi)
            if distance[i] < best_distance and angle < self.max_angle:
                best, best_distance = (k, i), distance[i]
        return best

    def predict(self, scene: Scene, agent_ids: Sequence[int] | None = None) -> dict[int, AgentForecast]:
        from planner.lanes import LaneGraph

        graph = LaneGraph(scene.lanes) if any(len(lane.centerline) >= 2 for lane in scene.lanes) else None
        result = {}
        for agent in _agents(scene, agent_ids):
            state = scene.current(agent)
            speed = float(np.hypot(state[2], state[3]))
            found = None if graph is None else self._closest(graph.lanes, state[:2], state[4])
            if found is None:
                result.update(self.fallback.predict(scene, [agent]))
                continue
            lane, i = found
            path, visited = [graph.lanes[lane].centerline[i:]], {lane}
            length = arc_length(path[0])[-1]
            while length < speed * self.horizon * self.dt:
                lane = graph.successor(lane, None)
                if lane is None or lane in visited:
                    break
                visited.add(lane)
                path.append(graph.lanes[lane].centerline[1:])
                length += graph.arcs[lane][-1]
            line = np.concatenate(path)
            arc = arc_length(line)
            s = speed * np.arange(1, self.horizon + 1) * self.dt
            positions = np.stack([np.interp(s, arc, line[:, 0]), np.interp(s, arc, line[:, 1])], axis=1)
            beyond = s > arc[-1]  # past the known lanes: keep going straight along the last direction
            if beyond.any():
                direction = line[-1] - line[-2] if len(line) > 1 else np.array([np.cos(state[4]), np.sin(state[4])])
                direction = direction / max(np.linalg.norm(direction), 1e-9)
                positions[beyond] = line[-1] + (s[beyond] - arc[-1])[:, None] * direction
            result[agent] = AgentForecast(agent, positions[None], np.ones(1), self.dt)
        return result


class Static:
    """One mode: every vehicle held where it is (the planner's "none" predictor)."""

    def __init__(self, horizon: int = FUTURE_STEPS, dt: float = DT):
        self.horizon, self.dt = horizon, dt

    def predict(self, scene: Scene, agent_ids: Sequence[int] | None = None) -> dict[int, AgentForecast]:
        return {
            agent: AgentForecast(agent, np.repeat(scene.current(agent)[None, None, :2], self.horizon, axis=1), np.ones(1), self.dt)
            for agent in _agents(scene, agent_ids)
        }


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
        import copy

        if self.env is None:
            raise ValueError("Oracle.predict needs bind(env) first")
        unwrapped = self.env.unwrapped
        agents = _agents(scene, agent_ids)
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
