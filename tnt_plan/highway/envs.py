"""highway-env factory: every scenario with a continuous ego action at 10 Hz.

highway-env 1.12 assumes a discrete meta-action in some rewards (``action in [0, 2]``) and loses the
ego's route when the ego is a plain ``Vehicle`` (it has no ``plan_route_to``). The subclasses below
fix both, so that every listed scenario steps with ``ContinuousAction`` and exposes
``ego_destination``: the road-network node the ego is meant to reach (None: keep driving).
"""

from __future__ import annotations

import copy
import difflib
import functools
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np
from highway_env import utils
from highway_env.envs.exit_env import ExitEnv
from highway_env.envs.highway_env import HighwayEnv
from highway_env.envs.intersection_env import IntersectionEnv
from highway_env.envs.merge_env import MergeEnv
from highway_env.envs.roundabout_env import RoundaboutEnv
from highway_env.envs.u_turn_env import UTurnEnv
from highway_env.vehicle.behavior import IDMVehicle

from tnt_plan.scene import DT

POLICY_FREQUENCY = round(1.0 / DT)  # Hz: one action per scene step (docs/design.md)
_NO_DISCRETE_ACTION = -1  # highway-env rewards test `action in [0, 2]`; a continuous action is neither


class _ContinuousRewards:
    """Evaluate highway-env's rewards with a sentinel instead of the continuous action array."""

    ego_destination: str | None = None

    def _rewards(self, action):
        return super()._rewards(_NO_DISCRETE_ACTION)  # type: ignore[misc]


class TntHighwayEnv(_ContinuousRewards, HighwayEnv):
    """Straight multi-lane highway."""


class TntMergeEnv(_ContinuousRewards, MergeEnv):
    """Highway with an on-ramp merging from the right."""

    ego_destination = "d"


class TntRoundaboutEnv(_ContinuousRewards, RoundaboutEnv):
    """Two-lane roundabout; the ego enters from the south and leaves to the north."""

    ego_destination = "nxr"


def constant_speed_path(vehicle, times: np.ndarray) -> tuple[list[np.ndarray], list[float]]:
    """``Vehicle.predict_trajectory_constant_speed`` of highway-env, on a shallow copy.

    highway-env deep-copies the vehicle, and with it its road: the network and every vehicle on
    it. The intersection's road rules call it for the ego against every other vehicle, which made
    them most of a step. Stepping a copy only rebinds its attributes, except the position (added
    to in place), which is copied; without a road the copy skips finding its lane at each step,
    which the path does not depend on.
    """
    from highway_env.vehicle.kinematics import Vehicle

    steering = {"zero_steering": 0.0, "constant_steering": vehicle.action["steering"]}.get(vehicle.prediction_type)
    if steering is None:
        raise ValueError(f"unknown prediction type {vehicle.prediction_type!r}")
    ghost = copy.copy(vehicle)
    ghost.position = vehicle.position.copy()
    ghost.road = None
    Vehicle.act(ghost, {"acceleration": 0.0, "steering": steering})
    positions, headings = [], []
    for dt in np.diff(np.concatenate(([0.0], times))):
        Vehicle.step(ghost, dt)
        positions.append(ghost.position.copy())
        headings.append(ghost.heading)
    return positions, headings


class IntersectionIDMVehicle(IDMVehicle):
    """highway-env's IDM/MOBIL driver, as the intersection's traffic.

    ``IntersectionEnv`` sets a shorter jam distance and other comfort accelerations on the class of
    ``other_vehicles_type``. On ``IDMVehicle`` itself that leaked into every env made later in the
    same process: an exit episode run after an intersection one drove differently.
    """


def intersection_driver(path: str) -> str:
    """The dotted path of the intersection's own subclass of the driver class at ``path`` (``IntersectionIDMVehicle``
    for IDM), made once: the class ``IntersectionEnv`` sets its attributes on, whichever driver the traffic draws."""
    base = utils.class_from_path(path)
    if base.__name__.startswith("Intersection") and base.__module__ == __name__:
        return path
    name = f"Intersection{base.__name__}"
    if name not in globals():
        globals()[name] = type(name, (base,), {"__doc__": f"{base.__name__}, as the intersection's traffic (IntersectionIDMVehicle)."})
    return f"{__name__}.{name}"


class TntIntersectionEnv(_ContinuousRewards, IntersectionEnv):
    """Four-way unsignalised intersection; the ego's destination is drawn per episode."""

    @classmethod
    def default_config(cls) -> dict:
        config = super().default_config()
        config["other_vehicles_type"] = f"{__name__}.{IntersectionIDMVehicle.__name__}"
        return config

    def _make_vehicles(self, n_vehicles: int = 10) -> None:
        configured = self.config["destination"]
        # Draw the destination here (highway-env draws it too, but forgets it for a plain Vehicle).
        self.ego_destination = configured or "o" + str(self.np_random.integers(1, 4))
        self.config["destination"] = self.ego_destination
        self.config["other_vehicles_type"] = intersection_driver(self.config["other_vehicles_type"])
        try:
            super()._make_vehicles(n_vehicles)
        finally:
            self.config["destination"] = configured
        from highway_env.vehicle.controller import ControlledVehicle

        for vehicle in self.controlled_vehicles:
            if not isinstance(vehicle, ControlledVehicle):  # those predict along their route, without a copy
                vehicle.predict_trajectory_constant_speed = functools.partial(constant_speed_path, vehicle)


class TntExitEnv(_ContinuousRewards, ExitEnv):
    """Highway with an exit ramp on the right at x = 500 m."""

    ego_destination = "exit"


class TntUTurnEnv(_ContinuousRewards, UTurnEnv):
    """Two-lane road with a U-turn."""

    ego_destination = "d"


# The videos of the long straight roads: a wide, low strip at 10 px/m, 128 m by 20.8 m: 4 lanes and their shoulders
# (the video's camera holds the road's middle, tnt_plan.evaluate.report.video.RoadCamera).
WIDE_SCREEN = {"screen_width": 1280, "screen_height": 208, "scaling": 10.0}


@dataclass(frozen=True)
class Scenario:
    """One scenario's env class and every setting the project keeps for it.

    A scenario is driven three ways, each with its own settings: the closed loop (``tnt-plan drive``,
    the scoreboard), data generation (``tnt-plan generate``) and video (``--video``, the demo).

    :param name: the name ``make_env`` and the command line take
    :param env_class: its env: a highway-env env with the project's continuous ego and rewards
    :param closed_loop: the scoreboard's highway-env overrides on top of ``make_env``'s (traffic, ``duration`` [s])
    :param data_duration: seconds simulated per data-generation episode
    :param data_ranges: what data generation draws the traffic from (``datagen.sample_traffic``): ``lanes_count``
        (choices), ``vehicles_count`` and ``vehicles_density`` ([low, high]); None keeps highway-env's layout
    :param screen: highway-env's screen settings for a video
    """

    name: str
    env_class: type
    closed_loop: dict = field(default_factory=dict)
    data_duration: float = 20.0
    data_ranges: dict | None = None
    screen: dict = field(default_factory=lambda: dict(WIDE_SCREEN))


SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (
        # The 4-lane dense case in the loop; data generation draws 2-5 lanes and light to dense traffic.
        Scenario("highway", TntHighwayEnv, {"lanes_count": 4, "vehicles_count": 50, "vehicles_density": 2.0, "duration": 20}, 40,
                 {"lanes_count": [2, 3, 4, 5], "vehicles_count": [20, 60], "vehicles_density": [0.7, 2.0]}),
        Scenario("merge", TntMergeEnv, {"duration": 20}, 15),
        Scenario("roundabout", TntRoundaboutEnv, {"duration": 15}, 15, screen={"screen_width": 896, "screen_height": 640}),
        Scenario("intersection", TntIntersectionEnv, {"duration": 15}, 20, screen={"screen_width": 896, "screen_height": 640}),
        # exit runs 30 s in the loop, not highway-env's 18: the ramp is six lane changes away, into lanes whose speed
        # limits fall to 9 and 5.6 m/s, and no episode of 18-20 s gave the MPC time to reach it.
        Scenario("exit", TntExitEnv, {"duration": 30}, 25, {"lanes_count": [2, 3, 4], "vehicles_count": [15, 30], "vehicles_density": [1.0, 2.0]}),
        Scenario("u-turn", TntUTurnEnv, {"duration": 10}, 10, screen={"screen_width": 1024, "screen_height": 448}),
    )
}  # fmt: skip


def find_scenario(name: str) -> Scenario:
    """The scenario called ``name``: a ValueError naming the known ones (and the closest) for any other."""
    if name not in SCENARIOS:
        close = difflib.get_close_matches(str(name), SCENARIOS, n=2)
        hint = f" (did you mean {' or '.join(repr(c) for c in close)}?)" if close else ""
        raise ValueError(f"unknown scenario {name!r}{hint}; known scenarios: {', '.join(SCENARIOS)}")
    return SCENARIOS[name]


# The ego may brake at 6 m/s^2, as highway-env's own drivers do (IDMVehicle.ACC_MAX); its
# ContinuousAction's default of 5 left the planned ego unable to stay behind a car braking at 6
# (highway seed 1070; git history of BENCHMARKS.md).
EGO_ACCELERATION_RANGE = (-6.0, 5.0)

_BASE_CONFIG = {
    "action": {"type": "ContinuousAction", "acceleration_range": EGO_ACCELERATION_RANGE},
    "observation": {"type": "Kinematics"},
    "policy_frequency": POLICY_FREQUENCY,
    "simulation_frequency": POLICY_FREQUENCY,
    "offscreen_rendering": True,
    # highway-env 1.12's fixed neighbour search: a driver also sees the vehicles on the connected
    # lane segments ahead and behind, not only on its own segment, so it no longer drives into a car
    # just past a segment boundary (HighwayEnv PR 667; on in its newest ids, intersection-v2,
    # roundabout-v1, ...). AbstractEnv.reset sets it on the road of every scenario here.
    "neighbour_vehicles_connected_lanes": True,
}

for _name, _scenario in SCENARIOS.items():
    _id = f"tnt_plan/{_name}-v0"
    if _id not in gym.registry:
        gym.register(id=_id, entry_point=f"{__name__}:{_scenario.env_class.__name__}")


@functools.cache
def _known_settings() -> frozenset[str]:
    """Every highway-env setting of any scenario's env (some read ones another declares: the project's closed loop
    gives merge a ``duration``, which its own env does not declare but the episode loop reads)."""
    return frozenset(_BASE_CONFIG).union(*(s.env_class.default_config() for s in SCENARIOS.values()))


def make_env(scenario: str, seed: int | None = None, **config) -> gym.Env:
    """Make a highway-env environment with a continuous ego action at 10 Hz.

    :param scenario: one of ``SCENARIOS`` ("highway", "merge", "roundabout", "intersection", "exit",
        "u-turn")
    :param seed: if given, the env is reset once with this seed, so its first state is reproducible
    :param config: overrides of highway-env's config (lanes_count, vehicles_count, duration, ...); a key that no
        scenario's env knows (a typo) is refused, with the closest ones that exist
    :return: the env, wrapped as ``gymnasium.make`` wraps it, rendering to ``rgb_array``
    """
    find_scenario(scenario)
    known = _known_settings()
    for key in config:
        if key not in known:
            close = difflib.get_close_matches(key, known, n=3)
            hint = f"; did you mean {', '.join(close)}?" if close else ""
            raise ValueError(f"unknown highway-env setting {key!r}{hint}")
    merged = copy.deepcopy(_BASE_CONFIG)
    merged.update(config)
    sim = merged["simulation_frequency"]
    if merged["policy_frequency"] != POLICY_FREQUENCY or sim % POLICY_FREQUENCY:
        raise ValueError(
            f"policy_frequency must be {POLICY_FREQUENCY} Hz and simulation_frequency a multiple of it; "
            f"got {merged['policy_frequency']} and {sim}"
        )
    env = gym.make(f"tnt_plan/{scenario}-v0", render_mode="rgb_array", config=merged)
    if seed is not None:
        env.reset(seed=seed)
    return env


def ego_destination(env: gym.Env) -> str | None:
    """The road-network node the ego is routed to in this episode, or None to keep driving."""
    return getattr(env.unwrapped, "ego_destination", None)


def ego_route(env: gym.Env) -> list[tuple[str, str, int]] | None:
    """Lane indices from the ego's current lane to its destination, or None without one."""
    unwrapped = env.unwrapped
    destination = ego_destination(env)
    if destination is None:
        return None
    lane_index = unwrapped.vehicle.lane_index
    path = unwrapped.road.network.shortest_path(lane_index[1], destination)
    if not path:
        return [lane_index]
    return [lane_index] + [(path[i], path[i + 1], None) for i in range(len(path) - 1)]


def continuous_action(acceleration: float, steering: float, env: gym.Env) -> np.ndarray:
    """Map (acceleration m/s^2, steering rad) to the env's [-1, 1] ContinuousAction."""
    action_type = env.unwrapped.action_type
    a_lo, a_hi = action_type.acceleration_range
    s_lo, s_hi = action_type.steering_range
    a = 2.0 * (acceleration - a_lo) / (a_hi - a_lo) - 1.0
    s = 2.0 * (steering - s_lo) / (s_hi - s_lo) - 1.0
    return np.clip(np.array([a, s], dtype=np.float32), -1.0, 1.0)


def hand_ego_to_idm(env: gym.Env, target_speed: float | None = None):
    """Replace the ego by highway-env's own IDM/MOBIL driver, keeping its state and route.

    Under ContinuousAction the ego is a plain ``Vehicle``, so ``IDMVehicle.create_from`` fails on it;
    the IDM vehicle is built from its position, heading, speed and closest lane instead. The
    continuous action passed to ``env.step`` is then ignored: the IDM driver decides, as the
    scenario's traffic does (``other_vehicles_type``).
    """

    unwrapped = env.unwrapped
    ego = unwrapped.vehicle
    road = unwrapped.road
    lane_index = road.network.get_closest_lane_index(ego.position, ego.heading)
    idm = utils.class_from_path(unwrapped.config["other_vehicles_type"])(
        road,
        np.array(ego.position, dtype=float),
        heading=ego.heading,
        speed=ego.speed,
        target_lane_index=lane_index,
        target_speed=ego.speed if target_speed is None else target_speed,
    )
    destination = ego_destination(env)
    if destination is not None:
        idm.plan_route_to(destination)
    road.vehicles[road.vehicles.index(ego)] = idm
    unwrapped.vehicle = idm
    unwrapped.action_type.controlled_vehicle = idm
    return idm
