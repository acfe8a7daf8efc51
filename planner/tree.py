"""The scenario tree of the contingency MPC: which agents branch the plan, on which of their modes.

One plan must keep clear of every kept mode at once. A tree instead shares its first N_s controls
(only the first is applied) and then gives each likely future its own plan, constrained by that
future alone (branch MPC, Chen et al. 2022; SMPC with multimodal predictions, Nair et al. 2022).
The rules, with their reasons (docs/planner.md, "The scenario tree"):

- **In the way.** A mode is in the ego's way when it comes within ``conflict_distance`` of the
  linearisation point (the last plan shifted by one step) at the same step. An agent's modes split
  into the group in the way and the group clear of it; modes within a group change the ego's plan
  alike, so each group is one future. A mode is also in the way when it takes speed off the lane
  the ego follows (``LaneChoice.limiting_modes``).
- **Who may branch.** Traffic heading the ego's way (within 45 degrees in every mode and step) and
  not following it. A branch's contingency is to brake, and braking keeps clear of a car that
  cuts in, merges or slows ahead; it does not keep clear of a crossing or oncoming car, whose
  path the ego may be standing in when it stops (in the first closed-loop runs, branching on
  crossing traffic at the intersection tripled the collisions: BENCHMARKS.md). Nor does crossing
  traffic at a junction: every branch holds the plan's go / yield decision and its stop line
  (``branch_references``). Branching there on who goes first, with a yield and a go branch, changed
  nothing the ego did (docs/planner.md, section 9). Followers are left out because the ego does not
  answer them (their rows stay weak).
- **Branching agents.** Those whose modes disagree most about the ego's way: the variance
  P(in) (1 - P(in)) of "in the way" under the agent's kept modes, largest first. An agent whose
  two groups stay within ``split_distance`` of each other until less than ``min_branch_steps``
  are left cannot be told apart in time and does not branch.
- **Branches.** The product of the branching agents' groups, with probability the product of the
  groups' masses (TNT forecasts each agent's marginal). Agents are added while the product fits
  ``max_branches``; one more is added and the least likely branch merged into its closest one
  (fewest agents in other groups) until it fits. A merged branch is constrained by the union of
  its members' modes: more cautious, never less.
- **Shared prefix.** Two groups are told apart at the first step where every mode of one is at
  least ``split_distance`` from every mode of the other. The branches share their controls up to
  the latest such step over the branching agents, and at least ``min_shared_steps``.

Pure numpy on ``ForecastModes``; the planner builds each branch's collision rows from
``ScenarioTree.branch_modes`` and solves all branches in one QP (``planner.qp.MpcQP``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.config import TreeSettings
from planner.constraints import CollisionConstraints, followers
from planner.modes import ForecastModes

MIN_WEIGHT_SHARE = 0.01  # of a branch's probability that its CVaR weight keeps: a plan of its own, not a free ride


@dataclass
class ScenarioTree:
    """The branches of one step's plan.

    :param probability: (B,) each branch's probability, summing to 1
    :param weight: (B,) each branch's cost weight: its probability, or a CVaR weight (``risk_weights``)
    :param shared_steps: N_s, the controls every branch shares (states 0..N_s are shared too)
    :param agents: the branching agents
    :param groups: per branch, {branching agent: the indices of its forecast modes in that branch}
    :param keep: (B, M) which of the step's kept modes each branch answers: every other agent's
        and the branch's modes of the branching agents
    :param branch_modes: per branch, those modes, with their forecast probabilities
    :param trajectories: (B, N+1, 4) each branch's plan (filled by the planner)
    :param controls: (B, N, 2) each branch's controls (filled by the planner)
    :param prefix_gap: the largest difference between two branches' shared controls in the QP's
        solution, before the planner made them one (the solver's tolerance; filled by the planner)
    """

    probability: np.ndarray
    weight: np.ndarray
    shared_steps: int
    agents: tuple[int, ...]
    groups: tuple[dict[int, tuple[int, ...]], ...]
    keep: np.ndarray
    branch_modes: tuple[ForecastModes, ...]
    trajectories: np.ndarray | None = None
    controls: np.ndarray | None = None
    prefix_gap: float = 0.0

    @property
    def count(self) -> int:
        return len(self.probability)

    @property
    def likeliest(self) -> int:
        """The branch whose plan the planner reports."""
        return int(np.argmax(self.probability))

    @property
    def cautious(self) -> int:
        """The branch that travels least (the planner linearises the next step at it)."""
        return int(np.argmin(self.trajectories[:, :, 3].sum(axis=1)))


@dataclass(frozen=True)
class _Candidate:
    agent: int
    in_way: tuple[int, ...]  # forecast mode indices in the ego's way
    clear: tuple[int, ...]
    p_in: float  # P(in the way) under the agent's kept modes
    split_step: int  # first step at which the two groups are told apart


def _split_step(a: np.ndarray, b: np.ndarray, split_distance: float) -> int | None:
    """First step (1..N) at which every position of modes ``a`` (Ma, N, 2) is ``split_distance`` from every one of ``b``."""
    distance = np.linalg.norm(a[:, None] - b[None], axis=-1).min(axis=(0, 1))  # (N,)
    apart = np.flatnonzero(distance >= split_distance)
    return int(apart[0]) + 1 if len(apart) else None


def eligible_modes(modes: ForecastModes, follower: np.ndarray, ego_headings: np.ndarray, same_way: float) -> np.ndarray:
    """(M,) the modes of agents the tree may branch on: not following the ego, and every mode of the
    agent heading within ``same_way`` (``TreeSettings.same_way``) of the ego (the linearisation point) at each step.

    :param modes: the kept modes
    :param follower: (M,) whether the mode's agent follows the ego (``planner.constraints.followers``)
    :param ego_headings: (N,) the ego's headings at steps 1..N
    """
    if modes.count == 0:
        return np.zeros(0, dtype=bool)
    off = np.abs(np.angle(np.exp(1j * (modes.headings - ego_headings[None]))))  # (M, N)
    heading_along = (off <= same_way).all(axis=1) & ~follower
    agent = modes.agent_index
    return (np.bincount(agent, weights=~heading_along) == 0)[agent]  # every mode of the agent


def candidates(modes: ForecastModes, mode_clearance: np.ndarray, eligible: np.ndarray, settings: TreeSettings,
               limiting: np.ndarray | None = None) -> list[_Candidate]:
    """The agents whose kept modes disagree about the ego's way and part in time, most disagreeing first.

    :param modes: the kept modes
    :param mode_clearance: (M,) each mode's least clearance to the linearisation point [m]
    :param eligible: (M,) the modes of agents the tree may branch on (``eligible_modes``)
    :param settings: the tree's distances
    :param limiting: (M,) the modes that take speed off the ego's lane (``LaneChoice.limiting_modes``)
    """
    horizon = modes.positions.shape[1]
    found = []
    for agent in np.unique(modes.agent_id[eligible]):
        rows = np.flatnonzero(modes.agent_id == agent)
        in_way = mode_clearance[rows] < settings.conflict_distance
        if limiting is not None:
            in_way |= limiting[rows]
        if in_way.all() or not in_way.any():
            continue
        p = modes.probability[rows]
        split = _split_step(modes.positions[rows[in_way]], modes.positions[rows[~in_way]], settings.split_distance)
        if split is None or split > horizon - settings.min_branch_steps:
            continue
        found.append(_Candidate(int(agent), tuple(modes.mode[rows[in_way]].tolist()), tuple(modes.mode[rows[~in_way]].tolist()),
                                float(p[in_way].sum() / p.sum()), split))  # fmt: skip
    return sorted(found, key=lambda c: (-c.p_in * (1.0 - c.p_in), c.agent))


def build_tree(
    modes: ForecastModes, mode_clearance: np.ndarray, eligible: np.ndarray, *, max_branches: int, settings: TreeSettings,
    limiting: np.ndarray | None = None,
) -> ScenarioTree | None:
    """The scenario tree for this step, or None when no agent branches (one plan, as without a tree).

    :param modes: the kept modes of every forecast agent
    :param mode_clearance: (M,) each mode's least clearance to the linearisation point (``CollisionConstraints.mode_clearance``)
    :param eligible: (M,) the modes of agents the tree may branch on (``eligible_modes``)
    :param limiting: (M,) the modes that take speed off the ego's lane (``LaneChoice.limiting_modes``)
    :param max_branches: the most branches
    :param settings: the tree's distances, prefix and risk level
    """
    horizon = modes.positions.shape[1]
    if max_branches < 2 or modes.count == 0:
        return None
    chosen: list[_Candidate] = []
    for candidate in candidates(modes, mode_clearance, eligible, settings, limiting):
        chosen.append(candidate)
        if 2 ** len(chosen) >= max_branches:
            break
    if not chosen:
        return None
    # Every combination of the agents' groups: (probability, {agent: modes}).
    branches = [(1.0, {})]
    for c in chosen:
        branches = [(p * q, {**groups, c.agent: side}) for p, groups in branches for q, side in ((c.p_in, c.in_way), (1.0 - c.p_in, c.clear))]
    while len(branches) > max_branches:
        branches.sort(key=lambda branch: -branch[0])
        p, groups = branches.pop()
        differing = [sum(set(groups[a]) != set(other[a]) for a in groups) for _, other in branches]
        closest = int(np.argmin(differing))  # the likeliest among the closest: branches are sorted
        q, other = branches[closest]
        branches[closest] = (p + q, {a: tuple(sorted(set(groups[a]) | set(other[a]))) for a in groups})
    branches.sort(key=lambda branch: -branch[0])
    probability = np.array([p for p, _ in branches])
    probability = probability / probability.sum()
    shared = int(np.clip(max(c.split_step for c in chosen), settings.min_shared_steps, horizon))
    groups = tuple(groups for _, groups in branches)
    keep = np.stack([branch_keep(modes, g) for g in groups])
    return ScenarioTree(
        probability=probability,
        weight=probability.copy(),
        shared_steps=shared,
        agents=tuple(c.agent for c in chosen),
        groups=groups,
        keep=keep,
        branch_modes=tuple(modes.subset(k) for k in keep),
    )


def branch_keep(modes: ForecastModes, groups: dict[int, tuple[int, ...]]) -> np.ndarray:
    """(M,) the modes one branch answers: every agent's but the branching agents' other modes."""
    keep = np.ones(modes.count, dtype=bool)
    for agent, members in groups.items():
        mine = modes.agent_id == agent
        keep &= ~mine | np.isin(modes.mode, members)
    return keep


def risk_weights(probability: np.ndarray, cost: np.ndarray, risk: float) -> np.ndarray:
    """Branch weights of the CVaR at level ``risk`` of the branch costs: the worst-case distribution
    of CVaR's dual (Rockafellar and Uryasev), which puts up to p_b / (1 - risk) on the costliest
    branches first. ``risk = 0`` gives the probabilities themselves (the expected cost).

    Each weight keeps at least ``MIN_WEIGHT_SHARE`` of its probability, so that every branch still has a plan of its own.

    :param probability: (B,) branch probabilities summing to 1
    :param cost: (B,) each branch's cost at the linearisation point
    :param risk: alpha in [0, 1)
    """
    probability = np.asarray(probability, dtype=float)
    if risk <= 0:
        return probability.copy()
    cap = probability / (1.0 - risk)
    weight = np.zeros_like(probability)
    left = 1.0
    for branch in np.argsort(-np.asarray(cost), kind="stable"):
        weight[branch] = min(cap[branch], left)
        left -= weight[branch]
    weight = np.maximum(weight, MIN_WEIGHT_SHARE * probability)
    return weight / weight.sum()


def violation_cost(rows: CollisionConstraints, margin: float) -> float:
    """A branch's cost at the linearisation point for ``risk_weights``: its rows' slack penalty there,
    sum of weight * (margin - clearance)^2 over the rows the linearisation point violates."""
    return float(np.sum(rows.weight * np.maximum(margin - rows.clearance, 0.0) ** 2))


def row_shares(tree: ScenarioTree, rows: CollisionConstraints) -> np.ndarray:
    """(C,) the factor on each branch row's weight in the QP: its branch's weight over the summed
    weight of the branches that hold its mode.

    A mode's rows then weigh in total what they weigh in one plan, shared among the branches that
    answer it: another agent's mode (in every branch) by the branches' weights, a branching agent's
    mode only in its own branches, at its full weight.
    """
    factor = tree.weight[rows.branch].copy()
    for agent in tree.agents:
        holding: dict[int, float] = {}
        for groups, weight in zip(tree.groups, tree.weight):
            for mode in groups[agent]:
                holding[mode] = holding.get(mode, 0.0) + float(weight)
        mine = np.flatnonzero(rows.agent_id == agent)
        factor[mine] /= np.array([holding[int(m)] for m in rows.mode[mine]])
    return factor


def grow_tree(modes: ForecastModes, choice, nominal: np.ndarray, ego_size, mode_clearance: np.ndarray, *, max_branches: int,
              settings: TreeSettings, follower_angle: float) -> ScenarioTree | None:  # fmt: skip
    """The step's scenario tree (None: one plan, with ``max_branches`` 1 or nothing to branch on).

    The tree may branch on the agents heading the ego's way that do not follow it (``choice``, the step's ``LaneChoice``,
    tells which modes take speed off the ego's lane).

    :param nominal: (N+1, 4) the linearisation point; :param mode_clearance: (M,) each mode's least clearance to it
    :param follower_angle: the collision rows' (``CollisionSettings.follower_angle``): a follower never branches the plan
    """
    if max_branches <= 1:
        return None
    follower = followers(modes, nominal[0, :2], float(nominal[0, 2]), float(ego_size[0]), follower_angle)
    eligible = eligible_modes(modes, follower, nominal[1:, 2], settings.same_way)
    return build_tree(modes, mode_clearance, eligible, max_branches=max_branches, settings=settings, limiting=choice.limiting_modes())


def branch_references(tree: ScenarioTree, choice) -> tuple[np.ndarray, np.ndarray]:
    """Each branch's speed allowance and stop (B,): the speed its own futures allow, and the plan's stop before the
    junction, which every branch holds (approached from the speed the lane allows)."""
    speed = np.array([choice.speed_given(keep) for keep in tree.keep])
    stop = np.full(tree.count, choice.stop)
    return np.where(np.isfinite(stop), np.minimum(speed, choice.speed), speed), stop

