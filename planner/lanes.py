"""A scene's lanes for the planner: reference paths along them and the lane graph (locate, neighbours,
successors, road bounds).

Everything here works on a Scene's lanes (id "from:to:i", centerline in driving order ~1 m apart,
width, speed_limit); nothing touches the simulator.
"""

from __future__ import annotations

import bisect
import functools
import re
from collections.abc import Sequence

import numpy as np
from scipy.ndimage import minimum_filter1d
from scipy.spatial import cKDTree

from planner.config import LaneGraphSettings
from planner.route import RouteEdge
from tnt_plan.scene import Lane, arc_length, resample_polyline

SPACING = 1.0  # m between reference-path points (the lane choice samples and projects on them)


def parse_lane_id(lane_id: str) -> tuple[str, str, int] | None:
    """``"from:to:i"`` -> ``(from, to, i)``, or None for ids of another form (real-data lanes)."""
    parts = lane_id.split(":")
    if len(parts) != 3 or not re.fullmatch(r"-?[0-9]+", parts[2]):
        return None
    return parts[0], parts[1], int(parts[2])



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
        length = np.sqrt(delta[:, 0] * delta[:, 0] + delta[:, 1] * delta[:, 1])
        self.arc = np.concatenate([[0.0], np.cumsum(length)])
        self.segment_tangents = delta / np.maximum(length, 1e-9)[:, None]
        # A point's tangent: that of the segment leaving it (the last point takes the last segment's).
        self.tangents = np.vstack([self.segment_tangents, self.segment_tangents[-1:]])
        self.headings = np.unwrap(np.arctan2(self.tangents[:, 1], self.tangents[:, 0]))
        self.speed_limit = np.asarray(speed_limit, dtype=float)
        self.width = np.asarray(width, dtype=float)
        self.lane_ids = lane_ids
        self._segment_lengths = np.diff(self.arc)

    @functools.cached_property
    def _tree(self) -> cKDTree:
        return cKDTree(self.points)

    @property
    def length(self) -> float:
        return float(self.arc[-1])

    def lane_at(self, s: float) -> str:
        """Id of the lane the path follows at arc length ``s``."""
        return self.lane_ids[int(self.value_at(self.lane_of_point, np.array([s]))[0])]

    def lane_end(self, s: float) -> float:
        """Arc length where the lane the path follows at ``s`` hands over to the next (inf if it never does)."""
        index = int(np.clip(np.searchsorted(self.arc, s, side="right") - 1, 0, len(self.arc) - 1))
        later = np.flatnonzero(self.lane_of_point[index:] != self.lane_of_point[index])
        return float(self.arc[index + later[0]]) if len(later) else np.inf

    def project(self, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Arc length and signed lateral offset (along the left normal (-t_y, t_x)) of each query.

        :param queries: (Q, 2) points
        :return: s (Q,), lateral (Q,)
        """
        queries = np.asarray(queries, dtype=float).reshape(-1, 2)
        # Nearest vertex (a k-d tree: the lane choice projects ~1,000 mode points on a path of
        # ~250), then the exact foot point on the two segments around it (x and y apart: faster in numpy).
        vertex = self._tree.query(queries)[1]
        last = len(self.points) - 2
        qx, qy = queries[:, 0], queries[:, 1]
        feet = []
        for segment in (np.maximum(np.minimum(vertex - 1, last), 0), np.minimum(vertex, last)):
            tx, ty = self.segment_tangents[segment, 0], self.segment_tangents[segment, 1]
            rx, ry = qx - self.points[segment, 0], qy - self.points[segment, 1]
            along = np.minimum(np.maximum(rx * tx + ry * ty, 0.0), self._segment_lengths[segment])
            ox, oy = rx - along * tx, ry - along * ty
            feet.append((ox * ox + oy * oy, self.arc[segment] + along, tx * oy - ty * ox))
        (before, s_before, lateral_before), (after, s_after, lateral_after) = feet
        second = after < before  # the segment before the vertex on a tie, as argmin
        return np.where(second, s_after, s_before), np.where(second, lateral_after, lateral_before)

    @functools.cached_property
    def _lists(self) -> tuple[list, list, list, list]:
        """points, arc, segment tangents and lengths as Python lists, for the one-point queries of a rollout."""
        return self.points.tolist(), self.arc.tolist(), self.segment_tangents.tolist(), self._segment_lengths.tolist()

    def project_point(self, x: float, y: float, near: int | None = None) -> tuple[float, float, int]:
        """``project`` of one point, incrementally along a rollout: (s, lateral, nearest vertex).

        The nearest vertex is found by walking from ``near`` (the last call's answer) to the closest
        vertex along the path, which is the k-d tree's answer wherever the path does not come back
        within the point's distance of it (the ego moves a few metres per step along its lane);
        without ``near`` the k-d tree is asked.
        """
        points, arc, tangents, lengths = self._lists
        last = len(points) - 1
        if near is None:
            vertex = int(self._tree.query((x, y))[1])
        else:
            vertex = min(max(int(near), 0), last)

            def distance(i: int) -> float:
                return (points[i][0] - x) ** 2 + (points[i][1] - y) ** 2

            here = distance(vertex)
            while vertex < last and (ahead := distance(vertex + 1)) < here:
                vertex, here = vertex + 1, ahead
            while vertex > 0 and (behind := distance(vertex - 1)) < here:
                vertex, here = vertex - 1, behind
        # The foot point on the two segments around the vertex, as in ``project``.
        best = None
        for segment in (max(min(vertex - 1, last - 1), 0), min(vertex, last - 1)):
            (px, py), (tx, ty) = points[segment], tangents[segment]
            rx, ry = x - px, y - py
            along = min(max(rx * tx + ry * ty, 0.0), lengths[segment])
            ox, oy = rx - along * tx, ry - along * ty
            offset = ox * ox + oy * oy
            if best is None or offset < best[0]:
                best = (offset, arc[segment] + along, tx * oy - ty * ox)
        return best[1], best[2], vertex

    def point_at(self, s: float) -> tuple[float, float]:
        """``sample``'s point at one arc length."""
        points, arc, tangents, _ = self._lists
        s = min(max(s, 0.0), arc[-1])
        index = min(max(bisect.bisect_right(arc, s) - 1, 0), len(arc) - 2)
        (px, py), (tx, ty) = points[index], tangents[index]
        return px + (s - arc[index]) * tx, py + (s - arc[index]) * ty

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
        # The minimum over points i .. i + window - 1 (the last point's speed beyond the end).
        return minimum_filter1d(speed, size=window, mode="nearest", origin=-(window // 2))


class LaneGraph:
    """The lanes of one scene, stacked for vectorised queries.

    :param lanes: the scene's lanes (at least one, each with two or more points)
    :param settings: the thresholds it reads the lanes with
    """

    def __init__(self, lanes: Sequence[Lane], settings: LaneGraphSettings | None = None):
        self.settings = settings or LaneGraphSettings()
        lanes = [lane for lane in lanes if len(lane.centerline) >= 2]
        if not lanes:
            raise ValueError("the scene has no lane with two or more centerline points: the planner needs a lane to follow")
        self.lanes = lanes
        self.parsed = [parse_lane_id(lane.id) for lane in lanes]
        self.lane_of_point = np.concatenate([np.full(len(lane.centerline), k) for k, lane in enumerate(lanes)])
        # Each lane's points are one run of ``points``: lane k is points[first_point[k]:first_point[k + 1]].
        self.first_point = np.concatenate([[0], np.cumsum([len(lane.centerline) for lane in lanes])])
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
        self.arcs = [arc_length(lane.centerline) for lane in lanes]  # cumulative length along each lane
        self._successors: dict[tuple, int | None] = {}
        # The points sorted by x: a box around some points is a slice of them, then a test of y.
        self._by_x = np.argsort(self.points[:, 0], kind="stable")
        self._sorted_x = self.points[self._by_x, 0]

    def same_lanes(self, lanes: Sequence[Lane]) -> bool:
        """Whether ``lanes`` are this graph's (a recorder hands out the same lanes step after step)."""
        lanes = [lane for lane in lanes if len(lane.centerline) >= 2]
        return len(lanes) == len(self.lanes) and all(
            a is b or (a.id == b.id and a.width == b.width and a.speed_limit == b.speed_limit and np.array_equal(a.centerline, b.centerline))
            for a, b in zip(lanes, self.lanes)
        )

    def nearest_point(self, lane: int, position: np.ndarray) -> int:
        """Index into ``points`` of ``lane``'s centerline point nearest to ``position``."""
        first = int(self.first_point[lane])
        offset = self.points[first : self.first_point[lane + 1]] - position
        return first + int(np.argmin(offset[:, 0] ** 2 + offset[:, 1] ** 2))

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
        ok = (np.abs(along) <= self.settings.abeam) & (self.tangents @ heading_vector >= cos_limit)
        return np.flatnonzero(ok), lateral[ok]

    def locate(self, position: np.ndarray, heading: float, prefer: set[int] | None = None) -> int | None:
        """The lane the point is in: the aligned lane closest laterally; lanes off ``prefer`` (the route) get 2 m added."""
        direction = np.array([np.cos(heading), np.sin(heading)])
        points, lateral = self._beside(np.asarray(position, dtype=float), direction, self.settings.aligned)
        if len(points) == 0:  # a swerving ego: accept any lane within 90 degrees
            points, lateral = self._beside(np.asarray(position, dtype=float), direction, 0.0)
        if len(points) == 0:
            # Beyond every lane end (or between joined lanes): the nearest aligned point.
            aligned = np.flatnonzero(self.tangents @ direction >= self.settings.aligned)
            if len(aligned) == 0:
                aligned = np.flatnonzero(self.tangents @ direction >= 0.0)
            if len(aligned) == 0:
                return None
            distance = np.linalg.norm(self.points[aligned] - position, axis=1)
            if prefer:
                distance = distance + self.settings.off_route * ~np.isin(self.lane_of_point[aligned], list(prefer))
            return int(self.lane_of_point[aligned[np.argmin(distance)]])
        lanes = self.lane_of_point[points]
        # A lane off the route only wins when it is clearly closer (a junction's lanes overlap).
        score = np.abs(lateral) + (self.settings.off_route * ~np.isin(lanes, list(prefer)) if prefer else 0.0)
        return int(lanes[np.argmin(score)])

    def neighbours(self, lane: int, position: np.ndarray) -> dict[int, int]:
        """Lanes next to ``lane`` at ``position``: {-1: lane on the right-normal side, +1: left-normal side}.

        Sides follow the sign of the lateral offset (left normal of the lane's direction). In
        highway-env's frame (y down on screen) +1 is the driver's right, i.e. higher lane index.
        """
        nearest = self.nearest_point(lane, np.asarray(position, dtype=float))
        direction, centre = self.tangents[nearest], self.points[nearest]
        points, lateral = self._beside(centre, direction, self.settings.parallel)
        width = self.width[lane]
        result = {}
        for side in (-1, 1):
            ok = (side * lateral > 0.5 * width) & (side * lateral < 1.5 * width) & (self.lane_of_point[points] != lane)
            if ok.any():
                pick = np.flatnonzero(ok)[np.argmin(np.abs(np.abs(lateral[ok]) - width))]
                result[side] = int(self.lane_of_point[points[pick]])
        return result

    def successor(self, lane: int, route: Sequence[RouteEdge] | None) -> int | None:
        """The lane that continues ``lane``: along the route when it has the lane's edge, else straight on.

        Kept per (lane, route): a graph outlives many steps, and the path and the dead-end check ask again each step.
        """
        key = (lane, tuple(route) if route else ())
        if key not in self._successors:
            self._successors[key] = self._find_successor(lane, route)
        return self._successors[key]

    def _find_successor(self, lane: int, route: Sequence[RouteEdge] | None) -> int | None:
        gaps = np.linalg.norm(self.starts - self.ends[lane], axis=1)
        turn = 1.0 - self.start_tangents @ self.end_tangents[lane]
        ok = (gaps <= self.settings.join_distance) & (turn < 1.0) & (np.arange(len(self.lanes)) != lane)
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
        if (ok & (gaps < self.settings.gapless)).any():
            ok &= gaps < self.settings.gapless
        same_index = np.array([p is not None and parsed is not None and p[2] == parsed[2] for p in self.parsed])
        score = gaps + 5.0 * turn - 0.5 * same_index
        candidates = np.flatnonzero(ok)
        return int(candidates[np.argmin(score[candidates])])

    def path(
        self, lane: int, position: np.ndarray, ahead: float, behind: float, route: Sequence[RouteEdge] | None, beyond: float = 0.0
    ) -> ReferencePath:
        """The reference path along ``lane`` and its successors, from ``behind`` m before ``position`` to ``ahead`` m after it.

        The lanes it takes are cut ``beyond`` m past that (a lane's whole remainder can be a kilometre of highway, and
        every projection and curvature along the path pays for its points); a straight extension follows.
        """
        centerline, arc = self.lanes[lane].centerline, self.arcs[lane]
        here = int(np.argmin(np.sum((centerline - position) ** 2, axis=1)))  # points are ~1 m apart
        start_index = int(np.searchsorted(arc, arc[here] - behind))
        end_index = int(np.searchsorted(arc, arc[here] + ahead + beyond, side="right")) + 1  # the first point past the cut kept
        pieces = [centerline[start_index:end_index]]
        chain = [lane]
        length = arc[-1] - arc[start_index]
        while length < ahead + behind and len(chain) < self.settings.max_chain:
            nxt = self.successor(chain[-1], route)
            if nxt is None or nxt in chain:
                break
            chain.append(nxt)
            gap = np.linalg.norm(self.lanes[nxt].centerline[0] - pieces[-1][-1])
            left = ahead + behind + beyond - length - gap  # of the cut, on this lane
            pieces.append(self.lanes[nxt].centerline[: int(np.searchsorted(self.arcs[nxt], left, side="right")) + 1])
            length += gap + float(self.arcs[nxt][-1])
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
        raw_arc = arc_length(raw)
        resampled = resample_polyline(raw, SPACING, raw_arc)
        new_arc = arc_length(resampled)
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
        low_corner, high_corner = centres.min(axis=0) - self.settings.road_search, centres.max(axis=0) + self.settings.road_search
        in_x = self._by_x[np.searchsorted(self._sorted_x, low_corner[0], side="left") : np.searchsorted(self._sorted_x, high_corner[0], side="right")]
        near = np.sort(in_x[(self.points[in_x, 1] >= low_corner[1]) & (self.points[in_x, 1] <= high_corner[1])])
        points, lane_tangents = self.points[near], self.tangents[near]
        rx, ry = points[None, :, 0] - centres[:, 0, None], points[None, :, 1] - centres[:, 1, None]  # (Q, G)
        along = rx * tangents[:, 0, None] + ry * tangents[:, 1, None]
        lateral = tangents[:, None, 0] * ry - tangents[:, None, 1] * rx
        beside = (np.abs(along) <= self.settings.abeam) & (lane_tangents @ tangents.T >= self.settings.parallel).T
        half = 0.5 * self.width[self.lane_of_point[near]][None]
        low = np.where(beside, lateral - half, np.inf)
        high = np.where(beside, lateral + half, -np.inf)
        lower, upper = -0.5 * own_width, 0.5 * own_width
        # Grow the drivable strip lane by lane while the next lane touches it.
        touch = self.settings.touch
        for _ in range(self.settings.max_lanes_beside):
            grown_upper = np.maximum(upper, np.max(np.where(low <= upper[:, None] + touch, high, -np.inf), axis=1, initial=-np.inf))
            grown_lower = np.minimum(lower, np.min(np.where(high >= lower[:, None] - touch, low, np.inf), axis=1, initial=np.inf))
            if np.array_equal(grown_upper, upper) and np.array_equal(grown_lower, lower):
                break
            lower, upper = grown_lower, grown_upper
        return lower, upper

