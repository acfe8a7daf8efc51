"""The ego's route through the road network, as the planner takes it: edges and their admissible lanes.

A simulator adapter builds it (``tnt_plan.highway.Driver`` reads highway-env's road network);
nothing here touches the simulator.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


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

