"""Lane centerlines from a highway-env road network: the project's one lane sampler.

Any highway-env lane (StraightLane, SineLane, CircularLane, PolyLane) is sampled through
``lane.position(s, 0)``. Long lanes (a highway's 10 km) are sampled lazily in fixed chunks and
cached, so an episode only ever samples the stretch its vehicles drive past.

**Open ends.** A straight lane that ends at the map's edge (no lane leaves its end node: the
roundabout's four exits, the merge's and the exit's main roads) does not end for the simulator:
highway-env keeps a vehicle on its last lane, and a ``StraightLane``'s ``position`` goes on past
its length. Such a lane is sampled on without end, so the map shows where those vehicles drive.
(Without it, 7 % of the roundabout's 3 s endpoints lay beyond the last lane point, and TNT
forecast those agents braking to the map's edge.) A curved lane that ends there is kept as it is.
"""

from __future__ import annotations

import numpy as np
from highway_env.road.lane import AbstractLane, StraightLane
from highway_env.road.road import RoadNetwork

from tnt_plan.scene import Lane

CHUNK_LENGTH = 100.0  # m; lanes longer than this are sampled chunk by chunk


def lane_id(index: tuple) -> str:
    """A highway-env lane index ``(from, to, i)`` as text: ``"from:to:i"``."""
    return ":".join(str(part) for part in index)


def sample_lane(lane: AbstractLane, spacing: float = 1.0, start: float = 0.0, end: float | None = None, length: float | None = None) -> np.ndarray:
    """Centerline points of ``lane`` every ``spacing`` metres of s in [start, end], both ends kept.

    :param length: where the lane ends (default ``lane.length``; longer for an open end)
    """
    if spacing <= 0:
        raise ValueError(f"spacing must be positive, got {spacing}")
    length = lane.length if length is None else length
    end = length if end is None else min(end, length)
    start = max(0.0, start)
    if end <= start:
        return np.zeros((0, 2))
    s = np.arange(start, end, spacing)
    if end - s[-1] > 1e-6:
        s = np.append(s, end)
    return np.array([lane.position(float(si), 0.0) for si in s], dtype=float)


class LaneMap:
    """Cached centerline samples of every lane in a road network, queried by distance."""

    def __init__(self, network: RoadNetwork, spacing: float = 1.0):
        if spacing <= 0:
            raise ValueError(f"spacing must be positive, got {spacing}")
        self.network = network
        self.spacing = spacing
        edges = [((a, b, i), lane) for a, targets in network.graph.items() for b, lanes in targets.items() for i, lane in enumerate(lanes)]
        self._lanes: list[tuple[str, AbstractLane]] = [(lane_id(index), lane) for index, lane in edges]
        # The s where sampling stops: the lane's length, or no end for a straight lane at the map's edge.
        self._lengths = [np.inf if isinstance(lane, StraightLane) and not network.graph.get(index[1]) else lane.length for index, lane in edges]
        self._chunks: dict[tuple[int, int], np.ndarray] = {}
        self._runs: dict[tuple[int, int, int], Lane] = {}

    def _chunk(self, lane_number: int, k: int) -> np.ndarray:
        key = (lane_number, k)
        if key not in self._chunks:
            lane, length = self._lanes[lane_number][1], self._lengths[lane_number]
            # Each chunk ends one spacing short of the next chunk's start, so chunks join seamlessly.
            start = k * CHUNK_LENGTH
            end = min((k + 1) * CHUNK_LENGTH, length)
            points = sample_lane(lane, self.spacing, start, end, length)
            if end < length:
                points = points[:-1]
            self._chunks[key] = points
        return self._chunks[key]

    def _run_between(self, lane_number: int, s_start: float, s_end: float) -> Lane | None:
        """The run of chunks covering s in [s_start, s_end] (None: none)."""
        length = self._lengths[lane_number]
        first = max(0, int(np.floor(s_start / CHUNK_LENGTH)))
        last = int(np.floor(s_end / CHUNK_LENGTH))
        if np.isfinite(length):
            last = min(last, int(np.ceil(length / CHUNK_LENGTH)) - 1)
        return None if last < first else self._run(lane_number, first, last)

    def _run(self, lane_number: int, first: int, last: int) -> Lane:
        """Chunks ``first..last`` of a lane as one Lane, kept: a scene asks for the same run step after step,
        and handing out the same object lets the planner's and TNT's lane caches see that at once."""
        key = (lane_number, first, last)
        if key not in self._runs:
            identifier, lane = self._lanes[lane_number]
            points = np.concatenate([self._chunk(lane_number, k) for k in range(first, last + 1)])
            points.flags.writeable = False  # shared by every scene that holds this run
            self._runs[key] = self._lane(identifier, lane, points, first * CHUNK_LENGTH)
        return self._runs[key]

    @staticmethod
    def _lane(identifier: str, lane: AbstractLane, points: np.ndarray, start: float) -> Lane:
        limit = getattr(lane, "speed_limit", None)
        return Lane(identifier, points, float(lane.width_at(0.0)), float(limit) if limit else None, start)

    def lanes_near(self, center: np.ndarray, radius: float, crop: bool = True) -> list[Lane]:
        """Every lane's longest run of centerline points within ``radius`` of ``center``.

        :param crop: False keeps the whole sampled stretches (short lanes whole, long ones in whole
            chunks) that reach within ``radius``: a superset, the same from one step to the next until
            a chunk enters or leaves, so whatever caches work on the lanes (TNT's road) keeps it
        """
        center = np.asarray(center, dtype=float)
        result = []
        for number, (identifier, lane) in enumerate(self._lanes):
            if self._lengths[number] <= 2 * CHUNK_LENGTH:
                whole = self._run_between(number, 0.0, lane.length)
            else:
                s, r = lane.local_coordinates(center)
                if abs(r) > radius + lane.width_at(s):
                    continue
                whole = self._run_between(number, s - radius, s + radius)
            if whole is None or len(whole.centerline) == 0:
                continue
            points = whole.centerline
            if not crop:
                if len(points) >= 2 and np.min(np.sum((points - center) ** 2, axis=1)) <= radius**2:
                    result.append(whole)
                continue
            cropped = whole.crop(center, radius)
            if cropped is not None and len(cropped.centerline) >= 2:
                result.append(cropped)
        return result

    def sampled_lanes(self) -> list[Lane]:
        """Every stretch sampled so far, one Lane per run of consecutive chunks, in driving order."""
        result = []
        for number, (identifier, lane) in enumerate(self._lanes):
            chunks = sorted(k for (n, k) in self._chunks if n == number)
            runs: list[list[int]] = []
            for k in chunks:
                if runs and k == runs[-1][-1] + 1:
                    runs[-1].append(k)
                else:
                    runs.append([k])
            for run in runs:
                points = np.concatenate([self._chunks[(number, k)] for k in run])
                if len(points) >= 2:
                    result.append(self._lane(identifier, lane, points, run[0] * CHUNK_LENGTH))
        return result
