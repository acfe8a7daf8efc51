"""Who caused a closed-loop collision: the ego's contact classified as at fault or not, and background crashes.

highway-env only says that the ego is ``crashed``. A car that drives into a waiting ego counts the
same as the ego driving into a car, and the background drivers also crash into each other. After
nuPlan's at-fault collisions, :class:`CollisionMonitor` keeps ~2 s of history and, at the step the
ego first crashes, classifies the contact by a geometric rule (docs/collisions.md):

- not at fault: the ego was stopped at contact; or it was hit from behind while it braked no harder
  than the background drivers' comfort limit and had not entered the other's lane within 2 s;
- at fault: everything else (the ego's front or side into another vehicle, a cut-in, hard braking,
  backing up).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from highway_env import utils

STOPPED_SPEED = 0.5  # m/s: slower than this at contact, the ego is standing still
# m: rectangles this close touch. highway-env flags a crash one step ahead and then pushes the two
# cars apart by the overlap it predicted, along their headings, while they move along their steered
# path: they end up a few cm apart (6 cm in an intersection turn), not overlapping.
CONTACT_TOLERANCE = 0.25
NEAR_CONTACT = 1.0  # m: if nothing touches within the tolerance, the crashed vehicles this close are the contact
HISTORY = 2.0  # s: a lane change or lane entry this recent makes a contact the ego's
BRAKING_WINDOW = 1.0  # s: the ego's mean deceleration over this long before contact is compared to the comfort limit


@dataclass(frozen=True)
class Collision:
    """The ego's first collision: at fault or not, a short description, and the ids of what it touched."""

    at_fault: bool
    kind: str
    others: tuple


def comfort_deceleration(env) -> float:
    """The background drivers' comfort deceleration [m/s^2, positive]: ``-COMFORT_ACC_MIN`` of the
    scenario's ``other_vehicles_type`` (highway-env's IDMVehicle: 5; the intersection's: 3).

    Why their limit: a follower is driven by that model, which brakes at most that hard for comfort
    and keeps its gap for a leader that does the same. A leader that out-brakes it leaves it no room,
    so a rear-end after such braking is the ego's doing.
    """
    vehicle_type = utils.class_from_path(env.unwrapped.config["other_vehicles_type"])
    return -float(vehicle_type.COMFORT_ACC_MIN)


def _segment_distances(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Distance of each point to the closest edge of a closed polygon (its last point repeats the first)."""
    start, end = polygon[:-1], polygon[1:]
    edge = end - start
    t = np.einsum("pej,ej->pe", points[:, None, :] - start[None], edge) / np.maximum(np.einsum("ej,ej->e", edge, edge), 1e-12)
    closest = start[None] + np.clip(t, 0.0, 1.0)[..., None] * edge[None]
    return np.linalg.norm(points[:, None, :] - closest, axis=2).min(axis=1)


def polygon_gap(a: np.ndarray, b: np.ndarray) -> float:
    """The distance between two convex polygons as ``RoadObject.polygon()`` gives them (0 when they overlap)."""
    zero = np.zeros(2)
    if utils.are_polygons_intersecting(a, b, zero, zero)[0]:
        return 0.0
    return float(min(_segment_distances(a[:-1], b).min(), _segment_distances(b[:-1], a).min()))


def _inside(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Which points lie inside a closed convex polygon."""
    edge = polygon[1:] - polygon[:-1]
    rel = points[:, None, :] - polygon[None, :-1]
    cross = edge[None, :, 0] * rel[..., 1] - edge[None, :, 1] * rel[..., 0]
    return (cross >= 0).all(axis=1) | (cross <= 0).all(axis=1)


def contact_point(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Where two touching polygons meet: the mean of the corners of each inside, or nearest to, the other."""
    corners = np.vstack([a[:-1], b[:-1]])
    gaps = np.concatenate([_segment_distances(a[:-1], b), _segment_distances(b[:-1], a)])
    inside = np.concatenate([_inside(a[:-1], b), _inside(b[:-1], a)])
    gaps[inside] = 0.0
    return corners[gaps <= gaps.min() + CONTACT_TOLERANCE].mean(axis=0)


def touching(a, b, tolerance: float = CONTACT_TOLERANCE) -> bool:
    """Whether two road objects' rectangles overlap or lie within ``tolerance`` of each other."""
    reach = (np.hypot(a.LENGTH, a.WIDTH) + np.hypot(b.LENGTH, b.WIDTH)) / 2 + tolerance
    if np.linalg.norm(np.asarray(a.position) - np.asarray(b.position)) > reach:
        return False
    return polygon_gap(a.polygon(), b.polygon()) <= tolerance


def _in_ego_frame(ego, point) -> np.ndarray:
    c, s = np.cos(ego.heading), np.sin(ego.heading)
    dx, dy = np.asarray(point, dtype=float) - ego.position
    return np.array([c * dx + s * dy, -s * dx + c * dy])


class CollisionMonitor:
    """Short history of an episode, updated each step, to classify the ego's first collision.

    Make it once the ego is in place (after ``hand_ego_to_idm`` for the IDM ego) and call
    ``update(env)`` after every ``env.step``. It keeps the last ``HISTORY`` seconds of the ego's
    speed and lane index and of every other vehicle's lane index, and counts background crashes:
    other vehicles whose ``crashed`` turns True while they do not touch the ego.
    """

    def __init__(self, env, history: float = HISTORY):
        dt = 1.0 / env.unwrapped.config["policy_frequency"]
        self.dt = dt
        self.comfort = comfort_deceleration(env)
        self._braking_steps = max(1, round(BRAKING_WINDOW / dt))
        length = round(history / dt) + 1  # the current step and `history` seconds before it
        self._ego: deque = deque(maxlen=length)  # (speed, lane index)
        self._lanes: deque = deque(maxlen=length)  # {id(vehicle): (vehicle, lane index)}; the vehicle keeps its id unique
        self._crashed_seen: dict[int, object] = {}
        self._ego_contacts: list | None = None  # what the ego touched at its first crash
        self.background_crashed_vehicles = 0
        self.update(env)

    def update(self, env) -> None:
        """Record this step (call after every ``env.step``)."""
        unwrapped = env.unwrapped
        ego = unwrapped.vehicle
        self._ego.append((float(ego.speed), ego.lane_index))
        self._lanes.append({id(v): (v, v.lane_index) for v in unwrapped.road.vehicles if v is not ego})
        if ego.crashed and self._ego_contacts is None:
            self._ego_contacts = self._contacts(env)
        for vehicle in unwrapped.road.vehicles:
            if vehicle is ego or not vehicle.crashed or id(vehicle) in self._crashed_seen:
                continue
            self._crashed_seen[id(vehicle)] = vehicle
            ego_contact = ego.crashed and (any(vehicle is v for v in self._ego_contacts) or touching(ego, vehicle))
            if not ego_contact:
                self.background_crashed_vehicles += 1

    @property
    def background_collision(self) -> bool:
        return self.background_crashed_vehicles > 0

    def mean_deceleration(self) -> float:
        """The ego's mean deceleration [m/s^2] from its speed ``BRAKING_WINDOW`` before now (or the oldest step kept)."""
        speeds = [speed for speed, _ in self._ego]
        back = min(self._braking_steps, len(speeds) - 1)
        return (speeds[-1 - back] - speeds[-1]) / (back * self.dt) if back > 0 else 0.0

    def _lane_before(self, vehicle, step: int):
        held = self._lanes[step].get(id(vehicle))
        return None if held is None else held[1]

    def _entered_lane_of(self, env, ego, other) -> str | None:
        """How the ego came into ``other``'s lane within the history, or None if it did not.

        "changing lane": its lane index changed onto the lane ``other`` was already on before the
        change; or, with part of its body already in the lane ``other`` has kept all along, the ego
        is still on another lane of the same road. "entering its lane": the same, at a crossing or
        merge (another road).
        """
        lanes = [lane for _, lane in self._ego]
        for k in range(1, len(lanes)):
            if lanes[k] != lanes[k - 1] and lanes[k] is not None and self._lane_before(other, k - 1) == lanes[k]:
                same_road = lanes[k - 1] is not None and lanes[k - 1][:2] == lanes[k][:2]
                return "changing lane" if same_road else "entering its lane"
        other_lane, own = getattr(other, "lane_index", None), ego.lane_index
        held = [self._lane_before(other, k) for k in range(len(self._lanes))]
        if other_lane is None or own is None or own == other_lane or any(lane != other_lane for lane in held):
            return None  # the other changed lane itself (or is no vehicle on a lane): it did not occupy the gap first
        if own[1] == other_lane[0] or other_lane[1] == own[0] or (own[0] == other_lane[0] and own[1] != other_lane[1]):
            return None  # one path's consecutive segments, or lanes that split apart: the ego drove on, it cut in nowhere
        lane = env.unwrapped.road.network.get_lane(other_lane)
        for corner in ego.polygon()[:-1]:
            s, r = lane.local_coordinates(corner)
            if 0.0 <= s <= lane.length and abs(r) <= lane.width_at(s) / 2:
                return "changing lane" if own[:2] == other_lane[:2] else "entering its lane"
        return None

    def _contacts(self, env) -> list:
        """What the ego touches now: vehicles and road objects (obstacles), closest first."""
        unwrapped = env.unwrapped
        ego = unwrapped.vehicle
        candidates = [v for v in unwrapped.road.vehicles if v is not ego] + list(unwrapped.road.objects)
        gaps = [(polygon_gap(ego.polygon(), o.polygon()), i, o) for i, o in enumerate(candidates) if touching(ego, o, NEAR_CONTACT)]
        close = [(gap, i, o) for gap, i, o in gaps if gap <= CONTACT_TOLERANCE]
        if not close:  # pushed apart by highway-env's impact: the crashed ones nearby
            close = [(gap, i, o) for gap, i, o in gaps if getattr(o, "crashed", False)]
        return [o for _, _, o in sorted(close, key=lambda item: (item[0], item[1]))]

    def classify(self, env, id_of: Callable | None = None) -> Collision:
        """The ego's collision now (call at the step it first becomes crashed, after ``update``).

        :param id_of: a vehicle's id in the report (default: its index in ``road.vehicles``); a road
            object (obstacle) is named by its class and index in ``road.objects``
        """
        unwrapped = env.unwrapped
        road, ego = unwrapped.road, unwrapped.vehicle

        def name(other):
            for index, vehicle in enumerate(road.vehicles):
                if vehicle is other:
                    agent = id_of(other) if id_of is not None else None
                    return index if agent is None else agent
            index = next(i for i, o in enumerate(road.objects) if o is other)
            return f"{type(other).__name__.lower()} {index}"

        contacts = self._contacts(env)
        if not contacts:
            return Collision(True, "no contact found", ())
        verdicts = [self._classify_one(env, ego, other, name(other)) for other in contacts]
        return Collision(any(fault for fault, _ in verdicts), "; ".join(kind for _, kind in verdicts), tuple(name(o) for o in contacts))

    def _classify_one(self, env, ego, other, who) -> tuple[bool, str]:
        x, y = _in_ego_frame(ego, other.position)
        zone = "rear" if x < -ego.LENGTH / 2 else "front" if x > ego.LENGTH / 2 else "side"
        rear_ended = "rear-ended" if abs(y) <= ego.WIDTH else "hit at the back"  # far to the side: a corner clipped
        if abs(ego.speed) < STOPPED_SPEED:
            return False, {"rear": f"{rear_ended} while stopped by {who}", "front": f"hit at the front while stopped by {who}",
                           "side": f"hit on the side while stopped by {who}"}[zone]  # fmt: skip
        entered = self._entered_lane_of(env, ego, other)
        if ego.speed <= -STOPPED_SPEED:  # highway-env's IDM rolls back when its gap falls below its jam distance
            where = {"rear": f"back into {who}", "front": f"hit at the front by {who}", "side": f"side into {who}"}[zone]
            return True, f"{where} while reversing at {-ego.speed:.1f} m/s"  # no driver model expects a car to back up
        if zone == "front":
            return True, f"front into {who}" + (f" after {entered}" if entered else "")
        if zone == "side":  # at fault even when the other's front hit it: the ego was across its path
            # Struck: the contact lies at the other's front end and not at the ego's (half a metre each).
            point = contact_point(ego.polygon(), other.polygon())
            struck = _in_ego_frame(other, point)[0] > other.LENGTH / 2 - 0.5 and _in_ego_frame(ego, point)[0] < ego.LENGTH / 2 - 0.5
            return True, (f"hit on the side by {who}" if struck else f"side into {who}") + (f" while {entered}" if entered else "")
        if entered:
            return True, f"{rear_ended} by {who} after cutting into its lane ({entered})"
        braking = self.mean_deceleration()
        if braking > self.comfort:
            return True, f"{rear_ended} by {who} after braking {braking:.1f} m/s^2 (comfort limit {self.comfort:g})"
        if braking > 0.05:
            return False, f"{rear_ended} while braking {braking:.1f} m/s^2 by {who}"
        return False, f"{rear_ended} while not braking by {who}"
