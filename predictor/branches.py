"""Branches of the lane graph: which way along the road network each target candidate lies.

Numpy only. A **road** is the set of parallel lanes between two nodes of the road network: highway-env's
lane index ``(from, to, i)``, which ``Lane.id`` spells ``"from:to:i"`` (``tnt_plan.highway.lanes.lane_id``).
Road ``(a, b)`` leads to every road ``(b, c)`` but the one straight back to ``a``. From the road an agent drives
on, the roads that hold its target candidates form a tree (breadth first, each road once). A candidate's
**path** is the set of tree roads from the agent's road to its own, as a bit mask (bit j: the j-th road
reached), so that whoever holds stage 1's probabilities can weigh the tree without the graph.

A **branch** is where the agent can be at the horizon with at least a given probability: a leaf of the tree
pruned to the roads whose subtree holds that much stage-1 mass (``branches``). A roundabout agent thus gets the
ring ahead and each exit it may take, and not the far exits it cannot reach in 3 s. Parallel lanes of one road
are one branch: a lane change stays on the road, and NMS already keeps modes 3 m apart across lanes. Lanes
whose ids do not name their nodes (Argoverse 2's) give no graph, and then no candidate has a path.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

NO_BRANCH = -1
NO_PATH = 0
ALIGNED = 0.5  # cos 60 deg: the agent's road is the nearest lane point whose direction is within 60 deg of its heading
ON_ROAD = 5.0  # m: an agent further than this from every aligned lane point is on no road, and its candidates get no path
MAX_ROADS = 63  # roads of one agent's tree that a path can name (the bits of an int64)


@dataclass(frozen=True)
class RoadGraph:
    """The roads of a scene's lanes and how they connect."""

    lane_roads: np.ndarray  # (L,) the road of each scene lane
    starts: tuple[str, ...]  # per road, its from-node
    ends: tuple[str, ...]  # per road, its to-node
    successors: tuple[tuple[int, ...], ...]  # per road, the roads leaving its to-node

    @staticmethod
    def from_lane_ids(ids: Sequence[str]) -> RoadGraph | None:
        """The graph of lanes named ``"from:to:i"``; None when any id does not name its nodes."""
        nodes = []
        for identifier in ids:
            parts = str(identifier).split(":")
            if len(parts) != 3 or not parts[2].isdigit():
                return None
            nodes.append((parts[0], parts[1]))
        roads = sorted(set(nodes))
        number = {road: i for i, road in enumerate(roads)}
        leaving: dict[str, list[int]] = {}
        for i, (a, _) in enumerate(roads):
            leaving.setdefault(a, []).append(i)
        successors = tuple(tuple(j for j in leaving.get(b, []) if roads[j][1] != a) for a, b in roads)
        return RoadGraph(
            lane_roads=np.array([number[n] for n in nodes], dtype=np.int64),
            starts=tuple(a for a, _ in roads),
            ends=tuple(b for _, b in roads),
            successors=successors,
        )

    def paths(self, start: int, candidate_roads: np.ndarray) -> np.ndarray:
        """Each candidate's path from road ``start`` (int64 bit mask; 0 for a road not reached, or past the 63rd).

        :param candidate_roads: (C,) the road of each of the agent's candidates
        """
        holding = np.unique(candidate_roads)
        if len(holding) == 1 and holding[0] == start:  # one road (a highway): every candidate's path is that road
            return np.ones(len(candidate_roads), dtype=np.int64)
        holding = set(holding.tolist())
        parent = {start: -1}
        order = [start]
        for road in order:  # breadth first over the roads that hold candidates
            for child in self.successors[road]:
                if child not in parent and child in holding:
                    parent[child] = road
                    order.append(child)
        mask = np.zeros(len(self.starts), dtype=np.int64)
        for bit, road in enumerate(order[:MAX_ROADS]):  # parents come before their children
            mask[road] = (int(mask[parent[road]]) if parent[road] >= 0 else 0) | (1 << bit)
        return mask[candidate_roads]


def candidate_paths(graph: RoadGraph | None, candidate_lanes: np.ndarray, local_points: np.ndarray, local_directions: np.ndarray) -> np.ndarray:
    """Paths of one agent's lane candidates (``NO_PATH`` for all without a graph or a road under the agent).

    :param candidate_lanes: (C,) each candidate's scene lane
    :param local_points: (C, 2) the candidates in the agent's frame
    :param local_directions: (C, 2) their lanes' unit directions in the agent's frame
    """
    if graph is None or not len(candidate_lanes):
        return np.full(len(candidate_lanes), NO_PATH, dtype=np.int64)
    squared = np.einsum("ij,ij->i", local_points, local_points)
    squared = np.where(local_directions[:, 0] >= ALIGNED, squared, np.inf)
    nearest = int(np.argmin(squared))
    if not squared[nearest] <= ON_ROAD**2:
        return np.full(len(candidate_lanes), NO_PATH, dtype=np.int64)
    roads = graph.lane_roads[candidate_lanes]
    return graph.paths(int(roads[nearest]), roads)


_BITS = np.arange(MAX_ROADS, dtype=np.int64)


def branches(paths: np.ndarray, probabilities: np.ndarray, mass: float) -> tuple[np.ndarray, np.ndarray]:
    """One sample's branches: the leaves of its road tree pruned to the roads whose subtree holds at least ``mass``.

    :param paths: (C,) the candidates' paths (``NO_PATH`` for none)
    :param probabilities: (C,) their stage-1 probabilities
    :return: each candidate's branch (the bit of its leaf; ``NO_BRANCH`` on a road that several branches share, or
        on a light side road off a heavy one), and the branches' masses (63,; all the mass past where the branch
        splits off), zero where no branch
    """
    has = ((paths[:, None] >> _BITS[None]) & 1).astype(bool)  # (C, 63): candidate's path holds road j
    subtree = probabilities @ has  # (63,) mass of each road and all below it
    own = np.where(has.any(axis=1), MAX_ROADS - 1 - has[:, ::-1].argmax(axis=1), -1)  # the candidate's own road: its last bit
    heavy = subtree >= mass
    # A road's path: that of any candidate on it (all candidates on one road share it).
    road_path = np.zeros(MAX_ROADS, dtype=np.int64)
    road_path[own[own >= 0]] = paths[own >= 0]
    below = ((road_path[:, None] >> _BITS[None]) & 1).astype(bool)  # below[i, j]: road i is j or under j
    np.fill_diagonal(below, False)
    leaf = heavy & ~(below & heavy[:, None]).any(axis=0)  # heavy, with no heavy road under it
    # Each candidate's branch: the one leaf at or under its own road, or above it (a road past the leaf, lighter
    # than the mass, is where that branch goes on); none where several leaves lie under its road.
    leaves = np.flatnonzero(leaf)
    under = ((road_path[leaves][None, :] >> np.maximum(own, 0)[:, None]) & 1).astype(bool) & (own >= 0)[:, None]  # (C, B)
    related = under | has[:, leaves]
    branch = np.where(related.sum(axis=1) == 1, leaves[related.argmax(axis=1)] if len(leaves) else NO_BRANCH, NO_BRANCH)
    # A branch's mass: that of the subtree where the way splits off, the topmost road with no other leaf under it.
    on_way = ((road_path[leaves][:, None] >> _BITS[None]) & 1).astype(bool)  # (B, 63): road j is on leaf b's way
    alone = on_way & (on_way.sum(axis=0) == 1)[None]
    masses = np.zeros(MAX_ROADS)
    masses[leaves] = np.where(alone, subtree[None], 0.0).max(axis=1) if len(leaves) else 0.0
    return branch.astype(np.int64), masses

