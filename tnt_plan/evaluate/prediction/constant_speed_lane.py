"""The constant-speed-along-the-lane baseline, an open-loop reference for TNT.

The other baselines stand beside what they stand in for: constant velocity and vehicles held still are in
``tnt_plan.forecast`` (the planner's fallback and its "none" predictor), and the oracle, which simulates the
road, is ``tnt_plan.highway.oracle.Oracle``. This one follows the planner's lane graph
(``planner.lanes.LaneGraph``), and ``predictor`` may not import ``planner``, so it sits in the evaluation
layer that may import both.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from tnt_plan.forecast import AgentForecast, ConstantVelocity, forecast_agents
from tnt_plan.scene import DT, FUTURE_STEPS, Lane, Scene, arc_length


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
        for agent in forecast_agents(scene, agent_ids):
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
