"""Drive highway-env's ego with a planner: env -> Scene and route, plan -> ContinuousAction.

The planner knows no simulator (docs/design.md); this is its highway-env side, beside
``SceneRecorder``. It imports nothing of the planner either: any object with ``plan(scene,
route=...)``, ``route_through(edges, ends)``, ``reset()``, ``last_plan`` and a ``config`` with the
planner's dt, substeps and control bounds can be driven (``planner.Planner`` is one).

    driver = Driver(Planner(predictor=TNT()))
    driver.reset()
    for _ in range(200):
        obs, reward, terminated, truncated, info = env.step(driver.act(env))
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import numpy as np

from tnt_plan.highway.envs import continuous_action, ego_route, make_env
from tnt_plan.highway.recorder import EGO_ID, SceneRecorder


class Driver:
    """One planner driving the ego of a highway-env env, one ``act(env)`` per step.

    :param planner: the planner (see the module docstring)
    :param perceive: turns the recorded scene into the one the planner gets (e.g. noisy perception,
        ``tnt_plan.evaluate.loop.faults``); None hands it over as recorded
    """

    def __init__(self, planner, perceive=None):
        if not callable(getattr(planner, "plan", None)):
            raise ValueError(f"planner must have a plan(scene) method, got {type(planner).__name__}")
        if perceive is not None and not callable(perceive):
            raise ValueError(f"perceive must be callable, got {type(perceive).__name__}")
        self.planner, self.perceive = planner, perceive
        self.recorder = SceneRecorder()
        self.reset()

    def reset(self) -> None:
        """Start a new episode: the planner forgets its warm start and lane memory, the recording starts over."""
        self.planner.reset()
        self._recording = False
        self._env_time = None
        self._route = None

    @property
    def last_plan(self):
        return self.planner.last_plan

    def act(self, env) -> np.ndarray:
        """The ContinuousAction in [-1, 1] for ``env.step``: record the env, plan, map the first control.

        The first call after ``reset()`` (or after the env was reset underneath) starts the
        recording; later calls record one frame each (a repeated call without ``env.step`` in
        between plans again on the same frame).

        :param env: the env as ``tnt_plan.highway.make_env`` returns it (wrappers included)
        :return: float32 array [acceleration, steering] in [-1, 1]
        """
        unwrapped = env.unwrapped
        if self._recording and self.recorder.vehicle(EGO_ID) is not unwrapped.vehicle:
            self.reset()  # the env was reset without driver.reset(): a new episode
        if not self._recording:
            self._check_env(env)
            self.recorder.reset(env)
            self._recording = True
        elif unwrapped.time != self._env_time:
            self.recorder.record(env)
        self._env_time = unwrapped.time
        scene = self.recorder.scene()
        if self.perceive is not None:
            scene = self.perceive(scene)
        plan = self.planner.plan(scene, route=self.route(env))
        return continuous_action(float(plan.controls[0, 0]), float(plan.controls[0, 1]), env)

    def _check_env(self, env) -> None:
        unwrapped = env.unwrapped
        c = self.planner.config
        policy = unwrapped.config["policy_frequency"]
        if abs(1.0 / policy - c.dt) > 1e-9:
            raise ValueError(f"env policy_frequency {policy} Hz does not match the planner's dt {c.dt} s")
        substeps = unwrapped.config["simulation_frequency"] / policy
        if substeps != c.substeps:
            raise ValueError(
                f"env runs {substeps:g} simulation steps per action; "
                f"set PlannerConfig(substeps={substeps:g}) so the model matches"
            )
        action = unwrapped.action_type
        if not hasattr(action, "acceleration_range"):
            raise ValueError(f"the env's action must be ContinuousAction, got {type(action).__name__}")
        (a_lo, a_hi), (s_lo, s_hi) = action.acceleration_range, action.steering_range
        if c.min_acceleration < a_lo - 1e-9 or c.max_acceleration > a_hi + 1e-9 or c.max_steering > min(-s_lo, s_hi) + 1e-9:
            raise ValueError(
                f"planner bounds (acceleration [{c.min_acceleration}, {c.max_acceleration}], "
                f"steering +-{c.max_steering:.3f}) exceed the "
                f"env's action ranges ({action.acceleration_range}, {action.steering_range})"
            )

    def route(self, env):
        """The ego's route with admissible lanes per edge, from the env's road network.

        Planned once per episode and kept: highway-env's ``lane_index`` is the closest lane, which
        near a junction can be a branch the ego is not taking, and a route re-planned from there
        would lead elsewhere. It is re-planned only when neither that lane nor the lane the planner
        follows is on it any more (the ego really left it).
        """
        if self._route is not None:
            on_route = {(e.start, e.end) for e in self._route}
            here = tuple(env.unwrapped.vehicle.lane_index[:2])
            last = self.planner.last_plan
            followed = tuple(last.lane_id.split(":")[:2]) if last is not None and last.lane_id else None  # lane ids are "from:to:i"
            if here in on_route or followed in on_route:
                return self._route
        route = ego_route(env)
        if route is None:
            return None
        edges = tuple((a, b) for a, b, _ in route)
        graph = env.unwrapped.road.network.graph
        ends = {
            (a, b): [(np.asarray(lane.position(0.0, 0.0)), np.asarray(lane.position(lane.length, 0.0))) for lane in graph[a][b]]
            for a, b in edges
            if a in graph and b in graph[a]
        }
        self._route = self.planner.route_through(edges, ends)
        return self._route


def drive_seeds(driver: Driver, scenario: str, seeds: Sequence[int], steps: int, **config) -> Iterator[int]:
    """Drive ``driver`` through one episode per seed, ``steps`` steps in all split evenly over them.

    For benchmarks that look at the planner step by step (``driver.last_plan`` after each yield):
    an episode ends early when it terminates, is truncated or the ego crashes.

    :param scenario: a ``make_env`` scenario; ``config`` its env config
    :return: yields the index of the episode each step belongs to, after ``act`` and before ``env.step``
    """
    counts = [steps // len(seeds) + (i < steps % len(seeds)) for i in range(len(seeds))]
    for episode, (seed, count) in enumerate(zip(seeds, counts)):
        env = make_env(scenario, **config)
        env.reset(seed=seed)
        driver.reset()
        try:
            for _ in range(count):
                action = driver.act(env)
                yield episode
                _, _, terminated, truncated, _ = env.step(action)
                if terminated or truncated or env.unwrapped.vehicle.crashed:
                    break
        finally:
            env.close()
