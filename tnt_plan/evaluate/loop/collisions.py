"""Who caused a closed-loop collision: the ego's contact classified as at fault or not, and background crashes.

highway-env only says that the ego is ``crashed``. A car that drives into a waiting ego counts the
same as the ego driving into a car, and the background drivers also crash into each other.
:class:`CollisionMonitor` keeps 2 s of history and, at the step the ego first crashes, classifies
each contact as nuPlan's ``no_ego_at_fault_collisions`` does, after first reading those 2 s
(docs/collisions.md):

1. the last 2 s: the ego entered the other's lane (a cut-in), or the other hit it from behind after
   the ego shed speed faster than the follower can brake: at fault;
2. nuPlan's taxonomy, in its order: the ego stopped (0.05 m/s or slower): not at fault; the ego
   reversing: at fault (not nuPlan's); the other stopped, or an obstacle: at fault; the other
   behind: not at fault; the ego's front bumper on it: at fault; any other (lateral) contact: at
   fault when the ego is across lanes or off the road, not when it is within one lane.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from highway_env import utils

# nuPlan's thresholds (no_ego_at_fault_collisions.py, observation/idm/utils.py; docs/collisions.md).
STOPPED_SPEED = 0.05  # m/s: this slow or slower, a vehicle is stopped (nuPlan's threshold, for the ego and the other)
BEHIND_ANGLE = np.deg2rad(150.0)  # the other is behind when its centre lies more than this off the ego's heading ...
REAR_AXLE = 1.461 / 5.176  # ... seen from the ego's rear axle, this much of its length behind its centre (nuPlan's Pacifica)
# m: rectangles this close touch. highway-env flags a crash one step ahead and then pushes the two
# cars apart by the overlap it predicted, along their headings, while they move along their steered
# path: they end up a few cm apart (6 cm in an intersection turn), not overlapping.
CONTACT_TOLERANCE = 0.25
NEAR_CONTACT = 1.0  # m: if nothing touches within the tolerance, the crashed vehicles this close are the contact
BUMPER_MARGIN = 0.01  # m: the front bumper is on the other when no farther from it than the ego's closest point, to this
HISTORY = 2.0  # s: a lane change or lane entry this recent makes a contact the ego's
BRAKING_WINDOW = 1.0  # s: the ego's braking is the most speed it shed in any this long within the history
ROUNDING = 1e-6  # braking at the follower's limit, to rounding, is not harder than it
_LANE_JOIN = 0.5  # m: a lane continues another when it starts this close to where the other ends


@dataclass(frozen=True)
class Collision:
    """The ego's first collision: at fault or not, a short description, and the ids of what it touched."""

    at_fault: bool
    kind: str
    others: tuple


def follower_braking_limit(env, follower=None) -> float:
    """How hard a follower can brake [m/s^2, positive]: highway-env's ``ACC_MAX`` of its class (IDMVehicle:
    6, the intersection's drivers too), or of the scenario's ``other_vehicles_type`` for a vehicle without one.

    Not ``COMFORT_ACC_MIN``: that is only IDM's comfortable deceleration ``b`` in its desired gap;
    IDM's acceleration is clipped to +-``ACC_MAX`` and brakes that hard when its gap closes.
    """
    limit = getattr(type(follower), "ACC_MAX", None)
    if limit is None:
        limit = utils.class_from_path(env.unwrapped.config["other_vehicles_type"]).ACC_MAX
    return float(limit)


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


def _leads(ego, other) -> bool:
    """Whether ``other`` is ahead of the ego and in line with it: its rear beyond the ego's front (to half a metre) and
    its centre within the ego's width of the ego's axis. An ego that came into its lane behind it cut in front of no one."""
    x, y = _in_ego_frame(ego, other.position)
    return x - other.LENGTH / 2 > ego.LENGTH / 2 - 0.5 and abs(y) < ego.WIDTH


def is_behind(ego, other) -> bool:
    """nuPlan's ``is_agent_behind``: the other's centre lies more than 150 degrees off the ego's heading, seen
    from the ego's rear axle (``REAR_AXLE`` of its length behind its centre)."""
    direction = np.array([np.cos(ego.heading), np.sin(ego.heading)])
    to_other = np.asarray(other.position, dtype=float) - (ego.position - REAR_AXLE * ego.LENGTH * direction)
    norm = np.linalg.norm(to_other)
    return bool(norm > 0 and np.arccos(np.clip(direction @ to_other / norm, -1.0, 1.0)) > BEHIND_ANGLE)


def front_bumper_on(ego, other) -> bool:
    """nuPlan's front collision: the ego's front bumper (the edge between its front corners) on the other.

    highway-env pushes crashed cars a few cm apart, so the bumper is on the other when it lies no
    farther from it than the closest point of the ego does (to ``BUMPER_MARGIN``).
    """
    c, s = np.cos(ego.heading), np.sin(ego.heading)
    forward, left = np.array([c, s]) * ego.LENGTH / 2, np.array([-s, c]) * ego.WIDTH / 2
    front = np.asarray(ego.position, dtype=float) + forward
    bumper = np.array([front + left, front - left, front + left])  # a degenerate closed polygon: the segment
    gap, bumper_gap = polygon_gap(ego.polygon(), other.polygon()), polygon_gap(bumper, other.polygon())
    return bumper_gap <= gap + BUMPER_MARGIN


def _in_lane(lane, point) -> bool:
    s, r = lane.local_coordinates(point)
    return -ROUNDING <= s <= lane.length + ROUNDING and abs(r) <= lane.width_at(s) / 2 + ROUNDING


def _body_in(lane, corners) -> bool:
    """Whether any of the corners lies on the lane's surface."""
    return any(_in_lane(lane, corner) for corner in corners)


def lane_occupancy(env, vehicle) -> str:
    """Where a vehicle's rectangle lies on the road network, as nuPlan reads the ego's corners for its lateral rule.

    "in one lane": every corner on one lane, or on one lane and the lanes that continue it (the next
    segment of its path); "across lanes": every corner on some lane, but on no such one;
    "off the road": a corner on no lane, or ``not on_road``.
    """
    network = env.unwrapped.road.network
    lanes = {(a, b, i): lane for a, tos in network.graph.items() for b, lanes_ in tos.items() for i, lane in enumerate(lanes_)}
    under = [{index for index, lane in lanes.items() if _in_lane(lane, corner)} for corner in vehicle.polygon()[:-1]]
    if not all(under) or not vehicle.on_road:
        return "off the road"
    for index in set().union(*under):
        lane = lanes[index]
        end = lane.position(lane.length, 0.0)
        continued = {index} | {
            j for j, other in lanes.items() if j[0] == index[1] and np.linalg.norm(other.position(0.0, 0.0) - end) < _LANE_JOIN
        }
        if all(corner & continued for corner in under):
            return "in one lane"
    return "across lanes"


class CollisionMonitor:
    """Short history of an episode, updated each step, to classify the ego's first collision.

    Make it once the ego is in place (after ``hand_ego_to_idm`` for the IDM ego) and call
    ``update(env)`` after every ``env.step``. It keeps the last ``HISTORY`` seconds of the ego's
    speed, lane index and corners and of every other vehicle's lane index, and counts background
    crashes: other vehicles whose ``crashed`` turns True while they do not touch the ego.
    """

    def __init__(self, env, history: float = HISTORY):
        dt = 1.0 / env.unwrapped.config["policy_frequency"]
        self.dt = dt
        self._braking_steps = max(1, round(BRAKING_WINDOW / dt))
        length = round(history / dt) + 1  # the current step and `history` seconds before it
        self._ego: deque = deque(maxlen=length)  # (speed, lane index, corners)
        self._lanes: deque = deque(maxlen=length)  # {id(vehicle): (vehicle, lane index)}; the vehicle keeps its id unique
        self._crashed_seen: dict[int, object] = {}
        self._ego_contacts: list | None = None  # what the ego touched at its first crash
        self.background_crashed_vehicles = 0
        self.update(env)

    def update(self, env) -> None:
        """Record this step (call after every ``env.step``)."""
        unwrapped = env.unwrapped
        ego = unwrapped.vehicle
        self._ego.append((float(ego.speed), ego.lane_index, ego.polygon()[:-1].copy()))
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

    def hardest_braking(self) -> float:
        """The ego's hardest braking [m/s^2] in the history: the most speed it shed in any ``BRAKING_WINDOW``
        (or over all it holds, when shorter), per second."""
        speeds = [speed for speed, _, _ in self._ego]
        window = min(self._braking_steps, len(speeds) - 1)
        if window == 0:
            return 0.0
        return max(0.0, max(speeds[k] - speeds[k + window] for k in range(len(speeds) - window)) / (window * self.dt))

    def _lane_before(self, vehicle, step: int):
        held = self._lanes[step].get(id(vehicle))
        return None if held is None else held[1]

    def _entered_lane_of(self, env, ego, other) -> str | None:
        """How the ego came into ``other``'s lane within the history, or None if it did not.

        "changing lane": its lane index changed onto the lane ``other`` was already on before the
        change; or, with part of its body in the lane ``other`` has kept all along, and not all the
        time, the ego is still on another lane of the same road. "entering its lane": the same, at a
        crossing or merge (another road).
        """
        if _leads(ego, other):
            return None  # a car ahead of the ego in line was not cut in front of (a leader rolling back into a stopped ego)
        lanes = [lane for _, lane, _ in self._ego]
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
        if not _body_in(lane, ego.polygon()[:-1]) or all(_body_in(lane, corners) for _, _, corners in self._ego):
            return None  # not in its lane, or in it for all the history: no entry within it
        return "changing lane" if own[:2] == other_lane[:2] else "entering its lane"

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
        zone = "rear" if is_behind(ego, other) else "front" if front_bumper_on(ego, other) else "side"
        stopped = abs(ego.speed) <= STOPPED_SPEED
        entered = self._entered_lane_of(env, ego, other)
        braking, limit = self.hardest_braking(), follower_braking_limit(env, other)
        point = contact_point(ego.polygon(), other.polygon())
        # struck: the contact lies at the other's front end and not at the ego's (half a metre each)
        struck = _in_ego_frame(other, point)[0] > other.LENGTH / 2 - 0.5 and _in_ego_frame(ego, point)[0] < ego.LENGTH / 2 - 0.5
        if stopped:
            base = {"rear": f"rear-ended while stopped by {who}", "front": f"hit at the front while stopped by {who}",
                    "side": f"hit on the side while stopped by {who}"}[zone]  # fmt: skip
        else:
            side = f"hit on the side by {who}" if struck else f"side into {who}"
            base = {"rear": f"rear-ended by {who}", "front": f"front into {who}", "side": side}[zone]

        # 1. The last 2 s, before any exemption: a cut-in, or braking harder than the follower can.
        if entered and (stopped or zone != "front"):
            moving_side = zone == "side" and not stopped
            return True, f"{base} while {entered}" if moving_side else f"{base} after cutting into its lane ({entered})"
        if zone == "rear" and braking > limit + ROUNDING:
            return True, f"{base} after braking {braking:.1f} m/s^2 (the follower brakes at most {limit:g})"

        # 2. nuPlan's taxonomy, in its order.
        if stopped:  # STOPPED_EGO_COLLISION
            return False, base
        if ego.speed < 0:  # not nuPlan's: highway-env's IDM rolls back when its gap falls below its jam distance
            where = {"rear": f"back into {who}", "front": f"hit at the front by {who}", "side": f"side into {who}"}[zone]
            return True, f"{where} while reversing at {-ego.speed:.1f} m/s"  # no driver model expects a car to back up
        if abs(getattr(other, "speed", 0.0)) <= STOPPED_SPEED:  # STOPPED_TRACK_COLLISION; an obstacle is always stopped
            thing = f"stopped {who}" if any(v is other for v in env.unwrapped.road.vehicles) else str(who)
            where = {"rear": f"back against {thing}", "front": f"front into {thing}", "side": f"side into {thing}"}[zone]
            return True, where + (f" after {entered}" if entered else "")
        if zone == "rear":  # ACTIVE_REAR_COLLISION
            return False, base + (f" while braking {braking:.1f} m/s^2" if braking > 0.05 else "")
        if zone == "front":  # ACTIVE_FRONT_COLLISION
            return True, base + (f" after {entered}" if entered else "")
        occupancy = lane_occupancy(env, ego)  # ACTIVE_LATERAL_COLLISION: the ego's fault when across lanes or off the road
        if occupancy == "in one lane":
            return False, f"{base} within its lane"
        return True, f"{base} while {occupancy}"
