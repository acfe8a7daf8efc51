"""Points in runs of consecutive ones, each run in a circle: the broad phase of the featurizer's range tests.

A lane segment is in an agent's context when a point of it is within ``lane_range``; a lane candidate is kept when it
is within the agent's reach. Testing every point against every agent is most of the featurizer's time on a big
road, so the tests first skip whole runs by the circle round each, then test each point of the runs left as before.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

# m: widens the circles by far more than any rounding, so a run skipped holds no point the test would keep
SLACK = 1.0


class SeenPoints(NamedTuple):
    """The points of some runs seen from some frames, (sample, run) pair after pair (``PointRuns.seen``)."""

    dx: np.ndarray  # (N,) offset from the sample's origin
    dy: np.ndarray  # (N,)
    along: np.ndarray  # (N,) the points' x in their samples' frames, as an agent frame gives it (r00 dx + r01 dy)
    sample: np.ndarray  # (N,) each point's sample
    point: np.ndarray  # (N,) its index in the runs
    first: np.ndarray  # (Q,) where each pair's points start
    pair_sample: np.ndarray  # (Q,)
    pair_run: np.ndarray  # (Q,)


@dataclass
class PointRuns:
    """World points in runs of consecutive ones (a lane segment's, a stretch of lane candidates), each run in a circle."""

    x: np.ndarray  # (P,)
    y: np.ndarray  # (P,)
    starts: np.ndarray  # (R,) each run's first point
    sizes: np.ndarray  # (R,) its points, at least one
    centres: np.ndarray  # (R, 2)
    radii: np.ndarray  # (R,)

    @staticmethod
    def of(points: np.ndarray, sizes: np.ndarray) -> PointRuns:
        """Runs of ``points`` (P, 2), ``sizes`` of them one after another."""
        sizes = np.asarray(sizes, dtype=np.intp)
        starts = np.cumsum(sizes) - sizes
        x, y = np.ascontiguousarray(points[:, 0]), np.ascontiguousarray(points[:, 1])
        if not len(sizes):
            return PointRuns(x, y, starts, sizes, np.zeros((0, 2)), np.zeros(0))
        centres = np.stack([np.add.reduceat(x, starts), np.add.reduceat(y, starts)], axis=1) / sizes[:, None]
        own = np.repeat(np.arange(len(sizes)), sizes)
        radii = np.sqrt(np.maximum.reduceat((x - centres[own, 0]) ** 2 + (y - centres[own, 1]) ** 2, starts))
        return PointRuns(x, y, starts, sizes, centres, radii)

    def seen(self, origins: np.ndarray, rot: np.ndarray, reach: np.ndarray, behind: float) -> SeenPoints:
        """The points of every run that may hold one within ``reach`` (S,) of a frame (origins (S, 2), rot (S, 2, 2))
        and at most ``behind`` behind it, from that frame."""
        wide = self.radii + SLACK
        dx = self.centres[None, :, 0] - origins[:, 0, None]
        dy = self.centres[None, :, 1] - origins[:, 1, None]
        near = dx * dx + dy * dy <= (reach[:, None] + wide) ** 2
        near &= rot[:, 0, 0, None] * dx + rot[:, 0, 1, None] * dy >= -behind - wide
        sample, run = np.nonzero(near)
        sizes = self.sizes[run]
        first = np.cumsum(sizes) - sizes
        point = np.arange(sizes.sum()) + np.repeat(self.starts[run] - first, sizes)
        # Per pair, then repeated over its points: gathering rows per point is several times slower.
        turn = np.repeat(np.take(rot.reshape(-1, 4)[:, :2], sample, axis=0).T, sizes, axis=1)  # r00, r01: along only
        dx = self.x[point] - np.repeat(origins[sample, 0], sizes)
        dy = self.y[point] - np.repeat(origins[sample, 1], sizes)
        return SeenPoints(dx, dy, turn[0] * dx + turn[1] * dy, np.repeat(sample, sizes), point, first, sample, run)
