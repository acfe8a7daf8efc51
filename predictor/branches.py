"""Branches of the lane graph: which way along the road network each target candidate lies.

Numpy only. A **road** is the set of parallel lanes between two nodes of the road network: highway-env's
lane index ``(from, to, i)``, which ``Lane.id`` spells ``"from:to:i"`` (``tnt_plan.highway.lanes.lane_id``).
Road ``(a, b)`` leads to every road ``(b, c)`` but the one straight back to ``a``. From the road an agent drives
on, the roads form a tree (breadth first, each road once). A candidate's **path** is the set of tree roads from
the agent's road to its own, as a bit mask (bit j: the j-th road reached), so that whoever holds stage 1's
probabilities can weigh the tree without the graph.

A **branch** is where the agent can be at the horizon with at least a given probability: a leaf of the tree
pruned to the roads whose subtree holds that much stage-1 mass (``branches``). A roundabout agent thus gets the
ring ahead and each exit it may take, and not the far exits it cannot reach in 3 s. Parallel lanes of one road
are one branch: a lane change stays on the road, and NMS already keeps modes 3 m apart across lanes. Lanes
whose ids do not name their nodes (Argoverse 2's) give no graph, and then no candidate has a path.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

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
    _trees: dict = field(default_factory=dict, compare=False, repr=False)  # tree() per start road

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
        return self.tree(start)[candidate_roads]

    def tree(self, start: int) -> np.ndarray:
        """(roads,) each road's path from road ``start``: breadth first over the whole graph, cached per start.

        Roads without candidates take part (they hold no mass, so they never make a branch), which lets every agent
        on one road share the tree.
        """
        cached = self._trees.get(start)
        if cached is not None:
            return cached
        parent = {start: -1}
        order = [start]
        for road in order:
            for child in self.successors[road]:
                if child not in parent:
                    parent[child] = road
                    order.append(child)
        mask = np.zeros(len(self.starts), dtype=np.int64)
        for bit, road in enumerate(order[:MAX_ROADS]):  # parents come before their children
            mask[road] = (int(mask[parent[road]]) if parent[road] >= 0 else 0) | (1 << bit)
        self._trees[start] = mask
        return mask


def past_a_fork(paths: np.ndarray) -> np.ndarray:
    """Which paths run past a fork of the road tree. Breadth first, a chain of roads takes bits 0, 1, 2, ... in turn, so
    its paths are 1, 11, 111, ... (2^n - 1); a path with any other bits left the chain at a fork."""
    return (paths & (paths + 1)) != 0


def candidate_paths(graph: RoadGraph | None, candidate_lanes: np.ndarray, local_points: np.ndarray, local_directions: np.ndarray) -> np.ndarray:
    """Paths of one agent's lane candidates (``NO_PATH`` for all without a graph or a road under the agent).

    :param candidate_lanes: (C,) each candidate's scene lane
    :param local_points: (C, 2) the candidates in the agent's frame
    :param local_directions: (C, 2) their lanes' unit directions in the agent's frame
    """
    if graph is None or not len(candidate_lanes):
        return np.full(len(candidate_lanes), NO_PATH, dtype=np.int64)
    if len(graph.starts) == 1:  # one road (highway-env's highway): every candidate is on it
        return np.ones(len(candidate_lanes), dtype=np.int64)
    roads = graph.lane_roads[candidate_lanes]
    squared = np.einsum("ij,ij->i", local_points, local_points)
    squared = np.where(local_directions[:, 0] >= ALIGNED, squared, np.inf)
    nearest = int(np.argmin(squared))
    if not squared[nearest] <= ON_ROAD**2:
        return np.full(len(candidate_lanes), NO_PATH, dtype=np.int64)
    return graph.paths(int(roads[nearest]), roads)


def branches(paths: np.ndarray, probabilities: np.ndarray, mass: float) -> tuple[np.ndarray, np.ndarray]:
    """One sample's branches: the leaves of its road tree pruned to the roads whose subtree holds at least ``mass``.

    Worked per run of candidates with one path, then per road, so a sample costs a pass over its candidates.

    :param paths: (C,) the candidates' paths (``NO_PATH`` for none)
    :param probabilities: (C,) their stage-1 probabilities
    :return: each candidate's branch (a number; ``NO_BRANCH`` on a road that several branches share, or on a light
        side road off a heavy one), and each branch number's mass (all the mass past where the branch splits off;
        zero for a number that is no branch)
    """
    # Candidates come lane by lane, so their paths come in runs: work on the runs, then on the roads.
    starts = np.flatnonzero(np.concatenate([[True], paths[1:] != paths[:-1]]))
    ways, inverse = np.unique(paths[starts], return_inverse=True)
    runs = np.diff(np.append(starts, len(paths)))
    if not past_a_fork(ways).any():  # paths 0, 1, 11, 111, ...: one road after another, no fork
        return np.full(len(paths), NO_BRANCH, dtype=np.int64), np.zeros(len(ways))
    road_mass = np.bincount(inverse, weights=np.add.reduceat(probabilities, starts), minlength=len(ways))
    valid = ways != NO_PATH
    under = ((ways[None, :] & ways[:, None]) == ways[:, None]) & valid[:, None] & valid[None, :]  # [i, j]: j at or under i
    subtree = under.astype(float) @ road_mass
    heavy = valid & (subtree >= mass)
    below = under & ~np.eye(len(ways), dtype=bool)
    leaf = heavy & ~(below & heavy[None, :]).any(axis=1)
    leaves = np.flatnonzero(leaf)
    # A road's branch: the one leaf at or under it, or above it (a road past the leaf, lighter than the mass, is where
    # that branch goes on); none where several leaves lie under it.
    related = (under | under.T)[:, leaves]
    road_branch = np.where(valid & (related.sum(axis=1) == 1), leaves[related.argmax(axis=1)] if len(leaves) else NO_BRANCH, NO_BRANCH)
    # A branch's mass: that of the subtree where its way splits off, the topmost road with no other leaf under it.
    alone = under[:, leaves] & (under[:, leaves].sum(axis=1) == 1)[:, None]  # (roads, B)
    masses = np.zeros(len(ways))
    masses[leaves] = np.where(alone, subtree[:, None], 0.0).max(axis=0) if len(leaves) else 0.0
    return np.repeat(road_branch[inverse], runs).astype(np.int64), masses


ROAD_CONTEXTS = ("open road", "roads meet", "fork")  # road_context's values, in order


def road_context(paths: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """(S,) what lies within each sample's candidates' reach, by their paths (``ROAD_CONTEXTS``): 0, every candidate on
    the agent's own road (paths 1, or none); 1, roads that follow it but no fork (paths 11, 111: where lanes join or
    end, as at a merge); 2, a fork (a junction, a roundabout's exit, a ramp off the road).

    :param paths: (S, C) the candidates' paths; :param mask: (S, C) False on padding
    """
    mask = np.asarray(mask, dtype=bool)
    fork = (mask & past_a_fork(paths)).any(axis=1)
    meets = (mask & (paths > 1)).any(axis=1)
    return np.where(fork, 2, np.where(meets, 1, 0))
