"""predictor.point_runs: the circle test never skips a run that holds a point in range."""

from __future__ import annotations

import numpy as np

from predictor.geometry import rotations
from predictor.point_runs import PointRuns


def test_every_point_in_range_is_seen_and_from_its_own_frame():
    rng = np.random.default_rng(0)
    points = np.cumsum(rng.normal(0.0, 1.0, (400, 2)), axis=0)  # a wandering line of points, as a lane is
    runs = PointRuns.of(points, np.full(25, 16))
    origins, headings = rng.uniform(-20, 20, (3, 2)), rng.uniform(-np.pi, np.pi, 3)
    rot = rotations(headings)
    reach = np.array([5.0, 15.0, 30.0])
    seen = runs.seen(origins, rot, reach, behind=np.inf)
    for sample in range(3):
        within = set(np.nonzero(np.linalg.norm(points - origins[sample], axis=1) <= reach[sample])[0])
        mine = seen.sample == sample
        assert within <= set(seen.point[mine])  # a superset: the points are then tested one by one
        local_x = (rot[sample] @ (points[seen.point[mine]] - origins[sample]).T)[0]
        np.testing.assert_allclose(seen.along[mine], local_x)
    assert len(seen.point) < 3 * len(points)  # and runs far from every frame are skipped


def test_no_runs_give_nothing():
    runs = PointRuns.of(np.zeros((0, 2)), np.zeros(0, int))
    assert len(runs.seen(np.zeros((1, 2)), np.eye(2)[None], np.array([10.0]), 0.0).point) == 0
