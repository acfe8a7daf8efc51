"""Record a highway-env episode at the policy frequency and turn any instant into a Scene."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from tnt_plan.highway.envs import DT
from tnt_plan.highway.lanes import LaneMap
from tnt_plan.scene import Scene

EGO_ID = 0
LANE_RANGE = 150.0  # m of lanes around each vehicle: what TNT reads around an agent (TNTConfig().scene_radius)
# m more: where perception puts a vehicle (noise, a tracker coasting it) can lie off where it is, and
# a scene must still cover what every vehicle in it can reach (Scene, "Coverage").
PERCEPTION_MARGIN = 10.0


def vehicle_state(vehicle) -> np.ndarray:
    """``[x, y, vx, vy, heading]`` of a highway-env vehicle."""
    x, y = vehicle.position
    vx, vy = vehicle.velocity
    return np.array([x, y, vx, vy, vehicle.heading], dtype=float)


class SceneRecorder:
    """Keep every vehicle's track for the episode, with ids that are stable for the episode.

    Call ``reset(env)`` at the start of an episode and ``record(env)`` after every ``env.step``.
    The ego always has id 0; other vehicles get 1, 2, ... in the order they are first seen.

    :param history_steps: H, the number of past steps in a scene's history (current step excluded)
    :param agent_range: a scene holds the vehicles within this distance of the ego [m]; the default
        covers the planner's ``forecast_range`` (60 m) plus TNT's context of 60 m around each agent
    :param lane_range: a scene holds the lane points within this distance of every vehicle in it
        [m]: it is cut around the ego, out to the farthest vehicle's distance plus ``lane_range``
        plus ``PERCEPTION_MARGIN``,
        and says so in ``Scene.lane_region`` (docs/design.md, "Coverage"); the default is what TNT
        reads around an agent (``TNTConfig().scene_radius``)
    :param lane_spacing: distance between centerline points [m]
    """

    def __init__(self, history_steps: int = 10, agent_range: float = 150.0, lane_range: float = LANE_RANGE, lane_spacing: float = 1.0):
        if history_steps < 0:
            raise ValueError(f"history_steps must be >= 0, got {history_steps}")
        if agent_range <= 0 or lane_range <= 0:
            raise ValueError(f"agent_range and lane_range must be positive, got {agent_range} and {lane_range}")
        self.history_steps = history_steps
        self.agent_range = agent_range
        self.lane_range = lane_range
        self.lane_spacing = lane_spacing
        self.lane_map: LaneMap | None = None
        self.step = -1
        self._ids: dict[int, int] = {}  # id(vehicle) -> agent id
        self._vehicles: dict[int, object] = {}  # agent id -> vehicle (keeps it alive, so id() is not reused)
        self._first_step: dict[int, int] = {}
        self._states: dict[int, list[np.ndarray]] = {}
        self._present: list[int] = []

    def reset(self, env: gym.Env) -> None:
        """Start a new episode on ``env`` (already reset) and record its first frame."""
        unwrapped = env.unwrapped
        self.lane_map = LaneMap(unwrapped.road.network, self.lane_spacing)
        self.step = -1
        self._ids.clear()
        self._vehicles.clear()
        self._first_step.clear()
        self._states.clear()
        self._agent_id(unwrapped.vehicle, first_step=0)  # the ego gets EGO_ID
        self.record(env)

    def _agent_id(self, vehicle, first_step: int) -> int:
        key = id(vehicle)
        if key not in self._ids:
            agent = len(self._vehicles)
            self._ids[key] = agent
            self._vehicles[agent] = vehicle
            self._first_step[agent] = first_step
            self._states[agent] = []
        return self._ids[key]

    def record(self, env: gym.Env) -> None:
        """Record the current frame; call after every ``env.step``."""
        if self.lane_map is None:
            raise ValueError("SceneRecorder.record called before reset(env)")
        self.step += 1
        road = env.unwrapped.road
        present = []
        for vehicle in road.vehicles:
            agent = self._agent_id(vehicle, self.step)
            states = self._states[agent]
            # A vehicle that left the road and came back has a gap; keep step alignment with NaN rows.
            while self._first_step[agent] + len(states) < self.step:
                states.append(np.full(5, np.nan))
            states.append(vehicle_state(vehicle))
            present.append(agent)
        self._present = present

    @property
    def time(self) -> float:
        return self.step * DT

    def vehicle(self, agent_id: int):
        """The highway-env vehicle behind ``agent_id``."""
        if agent_id not in self._vehicles:
            raise ValueError(f"unknown agent id {agent_id}")
        return self._vehicles[agent_id]

    def vehicles_on_road(self, env: gym.Env) -> dict[int, object]:
        """{agent id: vehicle} of the env's vehicles this recorder has seen: what a video labels each car with."""
        return {self._ids[id(v)]: v for v in env.unwrapped.road.vehicles if id(v) in self._ids}

    def tracks(self, agent_ids: list[int] | None = None, start: int = 0, stop: int | None = None):
        """States of ``agent_ids`` (default: all seen) at steps [start, stop).

        :return: (agent_ids (A,), states (A, S, 5), valid (A, S), size (A, 2))
        """
        stop = self.step + 1 if stop is None else stop
        ids = list(self._vehicles) if agent_ids is None else list(agent_ids)
        states = np.zeros((len(ids), stop - start, 5))
        valid = np.zeros((len(ids), stop - start), dtype=bool)
        for row, agent in enumerate(ids):
            track = self._states[agent]
            first = self._first_step[agent]
            lo, hi = max(start, first), min(stop, first + len(track))
            if hi > lo:
                chunk = np.asarray(track[lo - first : hi - first])
                ok = np.isfinite(chunk).all(axis=1)
                states[row, lo - start : hi - start] = np.where(ok[:, None], chunk, 0.0)
                valid[row, lo - start : hi - start] = ok
        size = np.array([[self._vehicles[a].LENGTH, self._vehicles[a].WIDTH] for a in ids], dtype=float).reshape(-1, 2)
        return np.array(ids, dtype=np.int64), states, valid, size

    def future(self, agent_id: int, step: int, horizon: int) -> np.ndarray | None:
        """Where ``agent_id`` was at steps ``step + 1 .. step + horizon``: (horizon, 2), or None
        unless it was observed at every one of them (to score a forecast made at ``step``)."""
        if step + horizon > self.step:
            return None
        _, states, valid, _ = self.tracks([agent_id], step + 1, step + 1 + horizon)
        return states[0, :, :2] if valid[0].all() else None

    def scene(self) -> Scene:
        """The Scene now: vehicles within ``agent_range`` of the ego, lanes within ``lane_range`` of each."""
        if self.lane_map is None:
            raise ValueError("SceneRecorder.scene called before reset(env)")
        ego_position = vehicle_state(self._vehicles[EGO_ID])[:2]
        nearby = [
            agent
            for agent in self._present
            if agent == EGO_ID or np.linalg.norm(self._vehicles[agent].position - ego_position) <= self.agent_range
        ]
        if EGO_ID not in nearby:
            nearby.insert(0, EGO_ID)
        ids, states, valid, size = self.tracks(nearby, self.step - self.history_steps, self.step + 1)
        farthest = float(np.max(np.linalg.norm(states[:, -1, :2] - ego_position, axis=1)))
        radius = farthest + self.lane_range + PERCEPTION_MARGIN
        return Scene(
            time=self.time,
            dt=DT,
            agent_ids=ids,
            ego_id=EGO_ID,
            history=states,
            valid=valid,
            size=size,
            lanes=self.lane_map.lanes_near(ego_position, radius, crop=False),
            lane_region=(ego_position, radius),
        )
