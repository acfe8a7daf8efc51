"""Reference paths along lanes, road bounds, route following and lane choice.

Everything here works on a Scene's lanes (id "from:to:i", centerline in driving order ~1 m apart,
width, speed_limit) and on the stacked forecast modes; nothing touches the simulator. The route,
when there is one, arrives as a list of ``RouteEdge`` (``tnt_plan.highway.Driver`` builds it from the
env's road network).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from tnt_plan.scene import Lane, resample_polyline

if TYPE_CHECKING:
    from planner.planner import PlannerConfig

SPACING = 1.0  # m between reference-path points
ALIGNED = 0.7  # cos of the largest heading difference for a lane to count as "same direction"
PARALLEL = 0.9  # cos of the largest heading difference for a neighbour lane or a road-bound lane
ABEAM = 0.75  # m; a lane point this close longitudinally counts as beside a query point
JOIN_DISTANCE = 8.0  # m; a lane starting this close to another's end can follow it
YIELD_DECELERATION = 3.0  # m/s^2; the ego yields to crossing traffic only if it can stop at this rate


def parse_lane_id(lane_id: str) -> tuple[str, str, int] | None:
    """``"from:to:i"`` -> ``(from, to, i)``, or None for ids of another form (real-data lanes)."""
    parts = lane_id.split(":")
    if len(parts) != 3 or not parts[2].lstrip("-").isdigit():
        return None
    return parts[0], parts[1], int(parts[2])


@dataclass(frozen=True)
class RouteEdge:
    """One edge of the ego's route through the road network.

    :param start: node the edge leaves
    :param end: node it reaches
    :param lanes: lane indices on this edge from which the rest of the route is reachable with
        the fewest lane changes (None: any)
    """

    start: str
    end: str
    lanes: frozenset[int] | None = None


def admissible_lanes(
    edges: Sequence[tuple[str, str]], ends: dict[tuple[str, str], list[tuple[np.ndarray, np.ndarray]]]
) -> list[RouteEdge]:
    """Which lanes of each route edge lead on along the route, working back from the destination.

    Lane i of edge k is admissible when its end is (within 1 m of) the closest to the start of an
    admissible lane of edge k + 1; every lane of the last edge is admissible. So a lane that
    appears beside the road (an exit lane with no predecessor) makes the lane next to it
    admissible on the edge before.

    :param edges: route edges (from, to) in driving order
    :param ends: {(from, to): [(start point, end point) of lane 0, lane 1, ...]}
    :return: the route with its admissible lane sets
    """
    result: list[RouteEdge] = []
    following: list[np.ndarray] | None = None  # start points of the next edge's admissible lanes
    for start, end in reversed(list(edges)):
        lanes = ends.get((start, end), [])
        if not lanes:
            result.append(RouteEdge(start, end, None))
            following = None
            continue
        if following is None:
            chosen = set(range(len(lanes)))
        else:
            gaps = np.array([min(np.linalg.norm(lane_end - s) for s in following) for _, lane_end in lanes])
            chosen = set(np.flatnonzero(gaps <= gaps.min() + 1.0).tolist())
        result.append(RouteEdge(start, end, frozenset(chosen)))
        following = [lanes[i][0] for i in sorted(chosen)]
    return result[::-1]


class ReferencePath:
    """A polyline along one or more lanes, resampled ``SPACING`` apart, with per-point lane data.

    :param points: (P, 2) points in driving order, P >= 2
    :param speed_limit: (P,) speed limit [m/s] at each point (inf where none)
    :param width: (P,) lane width [m] at each point
    :param lane_ids: the lanes it follows, in order
    :param lane_of_point: (P,) index into ``lane_ids`` of the lane each point belongs to
    """

    def __init__(
        self,
        points: np.ndarray,
        speed_limit: np.ndarray,
        width: np.ndarray,
        lane_ids: tuple[str, ...],
        lane_of_point: np.ndarray | None = None,
    ):
        self.points = np.asarray(points, dtype=float)
        self.lane_of_point = np.zeros(len(self.points), dtype=np.int64) if lane_of_point is None else np.asarray(lane_of_point)
        delta = np.diff(self.points, axis=0)
        length = np.linalg.norm(delta, axis=1)
        self.arc = np.concatenate([[0.0], np.cumsum(length)])
        self.segment_tangents = delta / np.maximum(length, 1e-9)[:, None]
        # A point's tangent: that of the segment leaving it (the last point takes the last segment's).
        self.tangents = np.vstack([self.segment_tangents, self.segment_tangents[-1:]])
        self.headings = np.unwrap(np.arctan2(self.tangents[:, 1], self.tangents[:, 0]))
        self.speed_limit = np.asarray(speed_limit, dtype=float)
        self.width = np.asarray(width, dtype=float)
        self.lane_ids = lane_ids
        self._squared_norms = np.sum(self.points**2, axis=1)
        self._segment_lengths = np.diff(self.arc)

    @property
    def length(self) -> float:
        return float(self.arc[-1])

    def lane_at(self, s: float) -> str:
        """Id of the lane the path follows at arc length ``s``."""
        return self.lane_ids[int(self.value_at(self.lane_of_point, np.array([s]))[0])]

    def project(self, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Arc length and signed lateral offset (along the left normal (-t_y, t_x)) of each query.

        :param queries: (Q, 2) points
        :return: s (Q,), lateral (Q,)
        """
        queries = np.asarray(queries, dtype=float).reshape(-1, 2)
        # Nearest vertex by |q|^2 - 2 q.p + |p|^2 (a matrix product, no (Q, P, 2) temporary),
        # then the exact foot point on the two segments around it.
        squared = self._squared_norms - 2.0 * queries @ self.points.T
        vertex = np.argmin(squared, axis=1)
        last = len(self.points) - 2
        segments = np.stack([np.maximum(np.minimum(vertex - 1, last), 0), np.minimum(vertex, last)], axis=1)  # (Q, 2)
        start = self.points[segments]  # (Q, 2, 2)
        tangent = self.segment_tangents[segments]
        rel = queries[:, None] - start
        along = np.minimum(np.maximum(np.einsum("qki,qki->qk", rel, tangent), 0.0), self._segment_lengths[segments])
        offset = rel - along[..., None] * tangent
        best = np.argmin(np.einsum("qki,qki->qk", offset, offset), axis=1)
        rows = np.arange(len(queries))
        segment, along, tangent, offset = segments[rows, best], along[rows, best], tangent[rows, best], offset[rows, best]
        lateral = tangent[:, 0] * offset[:, 1] - tangent[:, 1] * offset[:, 0]
        return self.arc[segment] + along, lateral

    def sample(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Points, unit tangents and headings at arc lengths ``s`` (clamped to the path)."""
        s = np.minimum(np.maximum(np.asarray(s, dtype=float), 0.0), self.arc[-1])
        index = np.minimum(np.maximum(np.searchsorted(self.arc, s, side="right") - 1, 0), len(self.arc) - 2)
        tangent = self.segment_tangents[index]
        points = self.points[index] + (s - self.arc[index])[:, None] * tangent
        return points, tangent, self.headings[np.minimum(index, len(self.headings) - 1)]

    def value_at(self, values: np.ndarray, s: np.ndarray) -> np.ndarray:
        """A per-point array (speed limit, width, ...) at arc lengths ``s`` (nearest point before)."""
        index = np.searchsorted(self.arc, np.asarray(s, dtype=float), side="right") - 1
        index = np.minimum(np.maximum(index, 0), len(self.arc) - 1)
        return values[index]

    @functools.cached_property
    def curvature(self) -> np.ndarray:
        """(P,) signed curvature [1/m] (positive to the left), smoothed over +-2 m: chords between
        joined lanes make single-point kinks."""
        curvature = np.gradient(self.headings, self.arc, edge_order=1)
        return np.convolve(curvature, np.ones(5) / 5, mode="same")

    def curve_speed(self, lateral_acceleration: float, lookahead: float) -> np.ndarray:
        """(P,) speed at which the curvature within ``lookahead`` metres ahead stays under the limit."""
        speed = np.sqrt(lateral_acceleration / np.maximum(np.abs(self.curvature), 1e-6))
        window = max(1, int(round(lookahead / SPACING)))
        padded = np.concatenate([speed, np.full(window - 1, speed[-1])])
        return np.lib.stride_tricks.sliding_window_view(padded, window).min(axis=1)


class LaneGraph:
    """The lanes of one scene, stacked for vectorised queries.

    :param lanes: the scene's lanes (at least one, each with two or more points)
    """

    def __init__(self, lanes: Sequence[Lane]):
        lanes = [lane for lane in lanes if len(lane.centerline) >= 2]
        if not lanes:
            raise ValueError("the scene has no lane with two or more centerline points: the planner needs a lane to follow")
        self.lanes = lanes
        self.parsed = [parse_lane_id(lane.id) for lane in lanes]
        self.lane_of_point = np.concatenate([np.full(len(lane.centerline), k) for k, lane in enumerate(lanes)])
        self.points = np.concatenate([lane.centerline for lane in lanes])
        tangents = []
        for lane in lanes:
            delta = np.diff(lane.centerline, axis=0)
            delta = np.vstack([delta, delta[-1:]])
            tangents.append(delta / np.maximum(np.linalg.norm(delta, axis=1), 1e-9)[:, None])
        self.tangents = np.concatenate(tangents)
        self.width = np.array([lane.width for lane in lanes])
        self.starts = np.array([lane.centerline[0] for lane in lanes])
        self.ends = np.array([lane.centerline[-1] for lane in lanes])
        self.start_tangents = np.array([t[0] for t in tangents])
        self.end_tangents = np.array([t[-1] for t in tangents])

    def index(self, lane_id: str) -> int | None:
        for k, lane in enumerate(self.lanes):
            if lane.id == lane_id:
                return k
        return None

    def _beside(self, position: np.ndarray, heading_vector: np.ndarray, cos_limit: float) -> tuple[np.ndarray, np.ndarray]:
        """Lane points abeam ``position`` and roughly parallel to ``heading_vector``: (point indices, lateral offsets)."""
        rel = self.points - position
        along = rel @ heading_vector
        lateral = heading_vector[0] * rel[:, 1] - heading_vector[1] * rel[:, 0]
        ok = (np.abs(along) <= ABEAM) & (self.tangents @ heading_vector >= cos_limit)
        return np.flatnonzero(ok), lateral[ok]

    def locate(self, position: np.ndarray, heading: float, prefer: set[int] | None = None) -> int | None:
        """The lane the point is in: the aligned lane closest laterally; lanes off ``prefer`` (the route) get 2 m added."""
        direction = np.array([np.cos(heading), np.sin(heading)])
        points, lateral = self._beside(np.asarray(position, dtype=float), direction, ALIGNED)
        if len(points) == 0:  # a swerving ego: accept any lane within 90 degrees
            points, lateral = self._beside(np.asarray(position, dtype=float), direction, 0.0)
        if len(points) == 0:
            # Beyond every lane end (or between joined lanes): the nearest aligned point.
            aligned = np.flatnonzero(self.tangents @ direction >= ALIGNED)
            if len(aligned) == 0:
                aligned = np.flatnonzero(self.tangents @ direction >= 0.0)
            if len(aligned) == 0:
                return None
            distance = np.linalg.norm(self.points[aligned] - position, axis=1)
            if prefer:
                distance = distance + 2.0 * ~np.isin(self.lane_of_point[aligned], list(prefer))
            return int(self.lane_of_point[aligned[np.argmin(distance)]])
        lanes = self.lane_of_point[points]
        # A lane off the route only wins when it is clearly closer (a junction's lanes overlap).
        score = np.abs(lateral) + (2.0 * ~np.isin(lanes, list(prefer)) if prefer else 0.0)
        return int(lanes[np.argmin(score)])

    def neighbours(self, lane: int, position: np.ndarray) -> dict[int, int]:
        """Lanes next to ``lane`` at ``position``: {-1: lane on the right-normal side, +1: left-normal side}.

        Sides follow the sign of the lateral offset (left normal of the lane's direction). In
        highway-env's frame (y down on screen) +1 is the driver's right, i.e. higher lane index.
        """
        position = np.asarray(position, dtype=float)
        own = np.flatnonzero(self.lane_of_point == lane)
        nearest = own[np.argmin(np.linalg.norm(self.points[own] - position, axis=1))]
        direction, centre = self.tangents[nearest], self.points[nearest]
        points, lateral = self._beside(centre, direction, PARALLEL)
        width = self.width[lane]
        result = {}
        for side in (-1, 1):
            ok = (side * lateral > 0.5 * width) & (side * lateral < 1.5 * width) & (self.lane_of_point[points] != lane)
            if ok.any():
                pick = np.flatnonzero(ok)[np.argmin(np.abs(np.abs(lateral[ok]) - width))]
                result[side] = int(self.lane_of_point[points[pick]])
        return result

    def successor(self, lane: int, route: Sequence[RouteEdge] | None) -> int | None:
        """The lane that continues ``lane``: along the route when it has the lane's edge, else straight on."""
        gaps = np.linalg.norm(self.starts - self.ends[lane], axis=1)
        turn = 1.0 - self.start_tangents @ self.end_tangents[lane]
        ok = (gaps <= JOIN_DISTANCE) & (turn < 1.0) & (np.arange(len(self.lanes)) != lane)
        parsed = self.parsed[lane]
        if parsed is not None and route:
            edge = next((k for k, e in enumerate(route) if (e.start, e.end) == parsed[:2]), None)
            if edge is not None and edge + 1 < len(route):
                nxt = route[edge + 1]
                on_route = np.array([p is not None and p[:2] == (nxt.start, nxt.end) for p in self.parsed])
                ok &= on_route
                if nxt.lanes is not None:
                    admissible = np.array([p is not None and p[2] in nxt.lanes for p in self.parsed])
                    if (ok & admissible).any():
                        ok &= admissible
        if not ok.any():
            return None
        # A lane that continues without a gap beats a jump to another lane (that is a lane change,
        # the lane choice's business); jumps are for lanes that end in a gap (roundabout entries).
        if (ok & (gaps < 1.0)).any():
            ok &= gaps < 1.0
        same_index = np.array([p is not None and parsed is not None and p[2] == parsed[2] for p in self.parsed])
        score = gaps + 5.0 * turn - 0.5 * same_index
        candidates = np.flatnonzero(ok)
        return int(candidates[np.argmin(score[candidates])])

    def path(
        self, lane: int, position: np.ndarray, ahead: float, behind: float, route: Sequence[RouteEdge] | None
    ) -> ReferencePath:
        """The reference path along ``lane`` and its successors, from ``behind`` m before ``position`` to ``ahead`` m after it."""
        centerline = self.lanes[lane].centerline
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(centerline, axis=0), axis=1))])
        here = int(np.argmin(np.sum((centerline - position) ** 2, axis=1)))  # points are ~1 m apart
        start_index = int(np.searchsorted(arc, arc[here] - behind))
        pieces = [centerline[start_index:]]
        chain = [lane]
        length = arc[-1] - arc[start_index]
        while length < ahead + behind and len(chain) < 12:
            nxt = self.successor(chain[-1], route)
            if nxt is None or nxt in chain:
                break
            chain.append(nxt)
            pieces.append(self.lanes[nxt].centerline)
            gap = np.linalg.norm(pieces[-1][0] - pieces[-2][-1])
            length += gap + float(np.sum(np.linalg.norm(np.diff(pieces[-1], axis=0), axis=1)))
        points = np.concatenate(pieces)
        piece = np.concatenate([np.full(len(p), k) for k, p in enumerate(pieces)])
        keep = np.concatenate([[True], np.linalg.norm(np.diff(points, axis=0), axis=1) > 1e-6])
        points, piece = points[keep], piece[keep]
        if len(points) < 2:  # a one-point remainder: extend along the lane's last direction
            points = np.vstack([points, points[-1] + self.end_tangents[chain[-1]]])
            piece = np.append(piece, piece[-1])
        # Straight extensions before the start and after the end, so projections never clamp.
        head = points[0] - (points[1] - points[0]) / max(np.linalg.norm(points[1] - points[0]), 1e-9) * behind
        tail_dir = (points[-1] - points[-2]) / max(np.linalg.norm(points[-1] - points[-2]), 1e-9)
        raw = np.vstack([head, points, points[-1] + tail_dir * (ahead + behind)])
        raw_piece = np.concatenate([piece[:1], piece, piece[-1:]])
        raw_arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(raw, axis=0), axis=1))])
        resampled = resample_polyline(raw, SPACING)
        new_arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(resampled, axis=0), axis=1))])
        # Each resampled point belongs to the lane of the next raw point: a chord joining two
        # lanes (a roundabout entry or exit) belongs to the lane it leads to.
        index = np.clip(np.searchsorted(raw_arc, new_arc - 1e-9, side="left"), 0, len(raw) - 1)
        limits = np.array([self.lanes[k].speed_limit or np.inf for k in chain])[raw_piece[index]]
        widths = np.array([self.lanes[k].width for k in chain])[raw_piece[index]]
        lane_ids = tuple(self.lanes[k].id for k in chain)
        return ReferencePath(resampled, limits, widths, lane_ids, lane_of_point=raw_piece[index])

    def road_bounds(self, centres: np.ndarray, tangents: np.ndarray, own_width: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Lateral road bounds at reference points: the outer edges of the parallel lanes touching the reference lane.

        :param centres: (Q, 2) reference points
        :param tangents: (Q, 2) unit tangents there
        :param own_width: (Q,) width of the reference lane there
        :return: lower (Q,), upper (Q,) lateral offsets along the left normal
        """
        # Only lane points near the queries can be beside them.
        low_corner, high_corner = centres.min(axis=0) - 15.0, centres.max(axis=0) + 15.0
        near = np.flatnonzero(np.all((self.points >= low_corner) & (self.points <= high_corner), axis=1))
        points, lane_tangents = self.points[near], self.tangents[near]
        rel = points[None] - centres[:, None]  # (Q, G, 2)
        along = np.einsum("qgi,qi->qg", rel, tangents)
        lateral = tangents[:, None, 0] * rel[..., 1] - tangents[:, None, 1] * rel[..., 0]
        beside = (np.abs(along) <= ABEAM) & (lane_tangents @ tangents.T >= PARALLEL).T
        half = 0.5 * self.width[self.lane_of_point[near]][None]
        low = np.where(beside, lateral - half, np.inf)
        high = np.where(beside, lateral + half, -np.inf)
        lower, upper = -0.5 * own_width, 0.5 * own_width
        # Grow the drivable strip lane by lane while the next lane touches it (0.5 m tolerance).
        for _ in range(8):
            grown_upper = np.maximum(upper, np.max(np.where(low <= upper[:, None] + 0.5, high, -np.inf), axis=1, initial=-np.inf))
            grown_lower = np.minimum(lower, np.min(np.where(high >= lower[:, None] - 0.5, low, np.inf), axis=1, initial=np.inf))
            if np.array_equal(grown_upper, upper) and np.array_equal(grown_lower, lower):
                break
            lower, upper = grown_lower, grown_upper
        return lower, upper


@dataclass
class LaneChoice:
    """The lane the planner follows this step, and why.

    :param path: reference path along the chosen lane and its successors
    :param lane_id: id of the chosen lane at the ego's position
    :param costs: {candidate lane id: cost in m/s-equivalent; inf where changing there is unsafe}
    :param speed: the speed the chosen lane allows now (desired speed capped by the traffic ahead) [m/s]
    :param changed: whether the choice moved to another lane this step
    """

    path: ReferencePath
    lane_id: str
    costs: dict[str, float]
    speed: float
    changed: bool


class LaneSelector:
    """Choose among the current lane and its neighbours by a cost, with hysteresis.

    The lane kept from the last step (the "target") competes with the lanes beside it. A lane's
    cost, in m/s, is the speed the traffic ahead in it takes away from its own desired speed
    (``min(desired_speed, speed_limit)``; read from the forecasts, see ``_speed_allowed``), plus
    ``route_cost`` per lane change still needed to stay on the route, plus ``dead_end_cost`` if it
    ends within ``dead_end_distance`` with nowhere to go,
    plus ``change_cost`` for a lane other than the target. A change must also be safe: no kept
    mode with probability >= ``check_probability`` may be within the required gap beside the ego
    during the forecast, and at least ``dwell_time`` must have passed since the last change.
    If the ego is between lanes and its target turns unsafe, it returns to the lane it is in.
    When the route needs a change that traffic blocks, the speed wanted drops to what the blocked
    lane's traffic allows (at least half the lane's speed), so that a gap opens beside the ego.

    :param config: the planner's config (desired speed, dt, horizon, and the lane-choice costs,
        times and gaps above; see ``PlannerConfig``)
    :param vehicle_length: ego length [m]
    """

    def __init__(self, config: PlannerConfig, vehicle_length: float):
        self.config = config
        self.horizon_time = config.horizon * config.dt
        self.vehicle_length = vehicle_length
        self.reset()

    def reset(self) -> None:
        self.previous: ReferencePath | None = None
        self.previous_time = -np.inf
        self.last_change = -np.inf

    def choose(self, graph: LaneGraph, ego: np.ndarray, modes, route: Sequence[RouteEdge] | None, time: float) -> LaneChoice:
        """Pick the lane to follow.

        :param graph: the scene's lanes
        :param ego: ego state [x, y, heading, speed]
        :param modes: ``constraints.ForecastModes`` of the other agents
        :param route: the ego's route, or None to keep driving
        :param time: scene time [s], for the dwell time and to tell consecutive steps apart
        :return: the choice
        """
        position, heading, speed = ego[:2], float(ego[2]), max(float(ego[3]), 0.0)
        on_route = self._route_lanes(graph, route)
        physical = graph.locate(position, heading, on_route)
        if physical is None:
            raise ValueError("no lane in the scene runs in the ego's direction")
        target = start = physical
        if self.previous is not None and 0.0 < time - self.previous_time <= 0.5:
            # Keep the lane chosen last step: the lane its path follows where the ego is now.
            s_prev, _ = self.previous.project(position[None])
            kept = graph.index(self.previous.lane_at(float(s_prev[0])))
            if kept is None:  # that lane left the scene: the lane under the old path
                point, _, prev_heading = self.previous.sample(s_prev)
                kept = graph.locate(point[0], float(prev_heading[0]), on_route)
            target = physical if kept is None else kept
            # Start the new path where the old one was 10 m back, so a chord that joins the
            # previous lane to the target (a roundabout entry or exit) stays in it.
            start = graph.index(self.previous.lane_at(float(s_prev[0]) - 10.0))
        ahead = max(speed * self.horizon_time + 30.0, 50.0)
        if start is None or start == target or graph.successor(start, route) != target:
            start = target
        paths = {target: graph.path(start, position, ahead, 10.0, route)}
        s_ego, _ = paths[target].project(position[None])
        candidates = {target: 0.0}
        for lane in graph.neighbours(target, position).values():
            if route and on_route and lane not in on_route and target in on_route:
                continue  # with a route, never leave it for a lane off it (a wrong exit)
            candidates[lane] = float(paths[target].project(self._nearest_point(graph, lane, position)[None])[1][0])
        if physical not in candidates:
            candidates[physical] = float(paths[target].project(self._nearest_point(graph, physical, position)[None])[1][0])

        s_items, e_items, times, crossing = self._frenet_items(paths[target], modes)
        costs, allowed, changes, blocked = {}, {}, {}, {}
        for lane, offset in candidates.items():
            limit = graph.lanes[lane].speed_limit or np.inf
            lane_desired = min(self.config.desired_speed, limit)
            lateral = np.abs(e_items - offset)
            # A lane change needs the gap free of anything that overlaps the lane (by over 0.5 m);
            # the speed only yields to what is in it (centre inside), else a car alongside whose
            # modes drift a metre towards the line would hold the ego beside it.
            in_lane = lateral < 0.5 * graph.width[lane] + 0.5 * modes.size[:, 1, None] - 0.5
            occupied = lateral < 0.5 * graph.width[lane]
            allowed[lane] = self._speed_allowed(s_items, occupied, crossing, times, s_ego[0], speed, lane_desired, modes)
            changes[lane] = self._route_changes(graph, lane, route)
            cost = lane_desired - allowed[lane]  # speed lost to traffic (a lower limit is a rule, not a cost)
            cost += self.config.route_cost * changes[lane]
            if self._lane_left(graph, lane, position, route) < self.config.dead_end_distance:
                cost += self.config.dead_end_cost
            needs_gap = lane != target or lane != physical
            blocked[lane] = needs_gap and not self._gap_is_safe(s_items, in_lane, times, s_ego[0], speed, modes)
            if blocked[lane]:
                cost = np.inf
            if lane != target:
                cost += self.config.change_cost
                if time - self.last_change < self.config.dwell_time and np.isfinite(costs.get(target, 0.0)):
                    cost = np.inf
            costs[lane] = cost
        # The target only loses its place to a finite alternative; if everything is unsafe stay put.
        finite = {lane: c for lane, c in costs.items() if np.isfinite(c)}
        chosen = min(finite, key=finite.get) if finite else (physical if target != physical else target)
        changed = chosen != target
        if changed:
            self.last_change = time
        speed_wanted = allowed[chosen]
        if chosen != physical:  # until it has left its lane, the ego keeps behind that lane's traffic too
            speed_wanted = min(speed_wanted, allowed[physical])
        # The route needs a lane change that traffic blocks: adapt to that lane's traffic so a gap
        # opens beside the ego (but do not crawl for it: at least half the lane's speed).
        for lane in candidates:
            if changes[lane] < changes[chosen] and blocked[lane]:
                floor = 0.5 * min(self.config.desired_speed, graph.lanes[chosen].speed_limit or np.inf)
                speed_wanted = min(speed_wanted, max(allowed[lane], floor))
        if chosen not in paths:
            paths[chosen] = graph.path(chosen, position, ahead, 10.0, route)
        self.previous, self.previous_time = paths[chosen], time
        return LaneChoice(
            path=paths[chosen],
            lane_id=graph.lanes[chosen].id,
            costs={graph.lanes[lane].id: float(c) for lane, c in costs.items()},
            speed=float(speed_wanted),
            changed=changed,
        )

    @staticmethod
    def _nearest_point(graph: LaneGraph, lane: int, position: np.ndarray) -> np.ndarray:
        own = np.flatnonzero(graph.lane_of_point == lane)
        return graph.points[own[np.argmin(np.linalg.norm(graph.points[own] - position, axis=1))]]

    @staticmethod
    def _route_lanes(graph: LaneGraph, route: Sequence[RouteEdge] | None) -> set[int]:
        if not route:
            return set()
        edges = {(e.start, e.end): e.lanes for e in route}
        return {
            k
            for k, p in enumerate(graph.parsed)
            if p is not None and p[:2] in edges and (edges[p[:2]] is None or p[2] in edges[p[:2]])
        }

    @staticmethod
    def _route_changes(graph: LaneGraph, lane: int, route: Sequence[RouteEdge] | None) -> float:
        """Lane changes still needed from ``lane`` to stay on the route (2 when off it)."""
        parsed = graph.parsed[lane]
        if not route or parsed is None:
            return 0.0
        edge = next((e for e in route if (e.start, e.end) == parsed[:2]), None)
        if edge is None:
            return 2.0
        if edge.lanes is None:
            return 0.0
        return float(min(abs(parsed[2] - j) for j in edge.lanes))

    def _lane_left(self, graph: LaneGraph, lane: int, position: np.ndarray, route: Sequence[RouteEdge] | None) -> float:
        """Distance from ``position`` to where ``lane`` and its successors end, up to ``dead_end_distance``."""
        centerline = graph.lanes[lane].centerline
        nearest = int(np.argmin(np.linalg.norm(centerline - position, axis=1)))
        left = float(np.sum(np.linalg.norm(np.diff(centerline[nearest:], axis=0), axis=1)))
        seen = {lane}
        while left < self.config.dead_end_distance:
            nxt = graph.successor(lane, route)
            if nxt is None or nxt in seen:
                return left
            seen.add(nxt)
            lane = nxt
            left += float(np.sum(np.linalg.norm(np.diff(graph.lanes[lane].centerline, axis=0), axis=1)))
        return left

    def _frenet_items(self, path: ReferencePath, modes) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Arc length, lateral offset and whether it crosses the path, for every mode now and every
        0.2 s of the forecast: (M, S) each, and the times (S,).

        0.2 s, not coarser: a car crossing the path at 8 m/s spends about half a second on it."""
        every = max(1, int(round(0.2 / self.config.dt)))
        steps = np.arange(0, int(round(self.horizon_time / self.config.dt)) + 1, every)
        horizon = modes.positions.shape[1]
        steps = steps[steps <= horizon]
        times = steps * self.config.dt
        if modes.count == 0:
            return np.zeros((0, len(steps))), np.zeros((0, len(steps))), times, np.zeros((0, len(steps)), bool)
        points = np.concatenate([modes.start[:, None], modes.positions[:, steps[1:] - 1]], axis=1)
        s, lateral = path.project(points.reshape(-1, 2))
        s, lateral = s.reshape(points.shape[:2]), lateral.reshape(points.shape[:2])
        if len(steps) < 2:  # a horizon shorter than one sample: nothing to tell a crossing by
            return s, lateral, times, np.zeros(s.shape, bool)
        # Crossing: moving (over 1 m/s) more than 45 degrees off the path's direction.
        travel = np.linalg.norm(np.gradient(points, axis=1), axis=2)
        crossing = (travel > 1.0 * every * self.config.dt) & (np.gradient(s, axis=1) < np.cos(np.pi / 4) * travel)
        return s, lateral, times, crossing

    def _speed_allowed(self, s_items, in_lane, crossing, times, s_ego, speed, lane_desired, modes) -> float:
        """The speed the traffic in a lane allows, probability-weighted per agent.

        A mode of an agent ahead of the ego now that is in the lane ahead of the ego's current
        position at forecast time t (0.2 s, 0.4 s, ...) allows the
        constant speed that brings the ego to ``min_gap + headway * v`` behind it at t:
        ``v = (s_item(t) - s_ego - L - min_gap) / (t + headway)``. A leader at speed v_l settles at
        a gap ``min_gap + headway * v_l``; a car crossing the path only limits the ego at the
        times it is on it. The agent's allowance is the expectation over its kept modes (modes
        never in the lane allow the lane's desired speed); the lane's is the smallest over agents.
        """
        if modes.count == 0 or len(times) < 2:
            return lane_desired
        later = slice(1, None)  # t = 0 is the collision constraints' business
        # Only agents ahead now lead: a follower's future positions pass the ego's current one too.
        ahead = in_lane[:, later] & (s_items[:, later] > s_ego) & (s_items[:, :1] > s_ego)
        room = s_items[:, later] - s_ego - self.vehicle_length - self.config.min_gap
        # Yield to a crossing car only while the ego can still stop before it at a firm 3 m/s^2;
        # past that point, stopping would leave it in the crossing car's way: it commits.
        ahead &= ~crossing[:, later] | (room >= speed**2 / (2.0 * YIELD_DECELERATION))
        reach = room / (times[later] + self.config.headway)
        allowed = np.clip(np.where(ahead, reach, lane_desired).min(axis=1), 0.0, lane_desired)
        _, agent = np.unique(modes.agent_id, return_inverse=True)
        mass = np.bincount(agent, weights=modes.probability)
        expected = np.bincount(agent, weights=modes.probability * allowed) / np.maximum(mass, 1e-12)
        return float(min(lane_desired, expected.min()))

    def _gap_is_safe(self, s_items, in_lane, times, s_ego, speed, modes) -> bool:
        """Whether no likely mode in the lane comes within the required gap of the ego.

        A mode that starts ahead of the ego need only stay ahead of the ego braking at
        ``YIELD_DECELERATION`` (the lane's speed allowance then slows the ego behind it); one
        beside or behind must keep its gap from the ego at constant speed, ``headway`` times the
        speed it closes at, as a follower must not be made to brake hard.
        """
        if modes.count == 0:
            return True
        bumpers = self.vehicle_length + self.config.min_gap
        gap = s_items - (s_ego + speed * times)  # centre to centre, the ego at constant speed
        braking_time = np.minimum(times, speed / YIELD_DECELERATION)
        braked = s_items - (s_ego + speed * braking_time - 0.5 * YIELD_DECELERATION * braking_time**2)
        item_speed = (s_items[:, -1] - s_items[:, 0]) / max(times[-1], self.config.dt)
        rear = bumpers + self.config.headway * np.maximum(item_speed - speed, 0.0)
        leads = gap[:, :1] >= bumpers  # ahead now, bumper to bumper
        close = np.where(leads, braked < bumpers, (gap < bumpers) & (gap > -rear[:, None]))
        likely = modes.probability >= self.config.check_probability
        return not np.any(close & in_lane & likely[:, None])
