"""What the recorded tracks do not hold about the other vehicles and the ego, logged from highway-env at every step,
for the forced-brake metric (``metrics.forced_brakes``, docs/collisions.md "Forced brakes").

The tracks (``SceneRecorder.tracks``) hold every vehicle's ``[x, y, vx, vy, heading]`` and size: enough for a
vehicle's braking and its time to collision into the ego. What its driver brakes for is not in them: highway-env's IDM
brakes for its front vehicle, the nearest one on its lane (or the lane it is changing to) ahead, which on a curve or in
a junction is not the nearest along its heading line; and on the intersection's ``RegulatedRoad`` a driver that is to
yield stops. So this log asks highway-env, every step, which drivers have the ego as their front vehicle within their
desired gap, and which are to yield to the ego; and which vehicles had crashed (highway-env stops a crashed car within
a step, which is no brake).
"""

from __future__ import annotations

import numpy as np
from highway_env.road.regulation import RegulatedRoad
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.controller import ControlledVehicle, MDPVehicle


def yields_to_ego(env) -> list:
    """The vehicles that the road's rules have yield to the ego now: on highway-env's ``RegulatedRoad`` (the
    intersection), those whose constant-speed paths may meet the ego's within 3 s (``is_conflict_possible``) and that
    the priorities make the one to yield (``respect_priorities``: the lower-priority lane, or the one behind), as
    ``enforce_road_rules`` decides (it stops such a driver: target speed 0); none on any other road."""
    unwrapped = env.unwrapped
    road, ego = unwrapped.road, unwrapped.vehicle
    if not isinstance(road, RegulatedRoad):
        return []
    found = []
    for vehicle in road.vehicles:
        # enforce_road_rules stops only these; the rest, and pairs too far apart to meet within its 3 s, never yield
        if vehicle is ego or not isinstance(vehicle, ControlledVehicle) or isinstance(vehicle, MDPVehicle):
            continue
        reach = 3.0 * (abs(vehicle.speed) + abs(ego.speed)) + vehicle.LENGTH + ego.LENGTH
        if np.linalg.norm(vehicle.position - ego.position) > reach:
            continue
        if road.is_conflict_possible(vehicle, ego) and road.respect_priorities(vehicle, ego) is vehicle:
            found.append(vehicle)
    return found


def led_by_ego(env) -> list:
    """The drivers whose IDM has the ego as its front vehicle now, closer than their desired gap: the ego is the nearest
    vehicle ahead on their lane or on the lane they are changing to (``Road.neighbour_vehicles``, as ``IDMVehicle.act``
    looks), at a distance along that lane under ``IDMVehicle.desired_gap`` (there IDM's interaction term alone brakes
    at its comfortable acceleration a or harder)."""
    unwrapped = env.unwrapped
    road, ego = unwrapped.road, unwrapped.vehicle
    found = []
    for vehicle in road.vehicles:
        if vehicle is ego or not isinstance(vehicle, IDMVehicle) or vehicle.crashed:
            continue
        gap = vehicle.desired_gap(vehicle, ego)
        # the distance along a lane is no shorter than the straight one: a car farther than its gap is not within it
        if np.linalg.norm(ego.position - vehicle.position) > gap:
            continue
        for index in dict.fromkeys((vehicle.lane_index, vehicle.target_lane_index)):
            lane = road.network.get_lane(index)
            if road.neighbour_vehicles(vehicle, index)[0] is ego and vehicle.lane_distance_to(ego, lane) < gap:
                found.append(vehicle)
                break
    return found


class InteractionLog:
    """Per recorded frame (the reset, then after every ``env.step``): the drivers the ego led within their desired gap,
    those that were to yield to the ego, and the vehicles that had crashed. Make it once the ego is in place (after
    ``hand_ego_to_idm`` for the IDM ego) and call ``update(env)`` after every ``env.step``."""

    def __init__(self, env):
        self.regulated = isinstance(env.unwrapped.road, RegulatedRoad)
        # the vehicles themselves, not their id(): that of one gone from the road could be reused
        self._frames: dict[str, list[list]] = {"led": [], "yields": [], "crashed": []}
        self.update(env)

    def update(self, env) -> None:
        """Log this frame (call after every ``env.step``)."""
        unwrapped = env.unwrapped
        self._frames["led"].append(led_by_ego(env))
        self._frames["yields"].append(yields_to_ego(env))
        self._frames["crashed"].append([v for v in unwrapped.road.vehicles if v is not unwrapped.vehicle and v.crashed])

    def masks(self, vehicles: list, frames: int) -> dict[str, np.ndarray | None]:
        """{"led", "yields", "crashed"}: (A, frames) masks of ``vehicles`` at the first ``frames`` frames (``forced_brakes``'s
        arguments); yields is None where the road has no such rules. A frame the log lacks (none should) holds none."""
        row = {id(v): i for i, v in enumerate(vehicles)}
        masks = {}
        for name, log in self._frames.items():
            mask = masks[name] = np.zeros((len(vehicles), frames), dtype=bool)
            for frame, held in enumerate(log[:frames]):
                for vehicle in held:
                    if id(vehicle) in row:
                        mask[row[id(vehicle)], frame] = True
        if not self.regulated:
            masks["yields"] = None
        return masks
