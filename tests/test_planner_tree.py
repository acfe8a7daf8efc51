"""The scenario-tree MPC (planner.tree, MpcQP with branches): hand-built scenes, real OSQP solves."""

import numpy as np
import pytest

from planner import Planner, PlannerConfig, TreeSettings
from planner.config import CostWeights, SolverSettings
from planner.constraints import collision_constraints, followers
from planner.modes import stack_modes
from planner.qp import CollisionRows, MpcQP, StepData
from planner.tree import build_tree, eligible_modes, risk_weights, row_shares
from tnt_plan.forecast import AgentForecast
from tnt_plan.scene import Lane, Scene

from conftest import two_lane_scene

N, DT = 30, 0.1
SIZE = np.array([5.0, 2.0])
TIMES = np.arange(1, N + 1) * DT


def cut_in(start_x=10.0, speed=20.0, duration=1.0, lane_y=4.0):
    """From (start_x, lane_y) at ``speed``, into lane 0 over ``duration`` seconds."""
    progress = np.clip(TIMES / duration, 0.0, 1.0)
    return np.stack([start_x + speed * TIMES, lane_y - lane_y * (3 * progress**2 - 2 * progress**3)], axis=1)


def stay(start_x=10.0, speed=20.0, lane_y=4.0):
    return np.stack([start_x + speed * TIMES, np.full(N, lane_y)], axis=1)


def forecast(agent_id, paths, probabilities):
    return AgentForecast(agent_id, np.stack(paths), np.array(probabilities), DT)


class Fixed:
    def __init__(self, forecasts):
        self.forecasts = forecasts

    def predict(self, scene, agent_ids=None):
        return self.forecasts


CUT_IN_SCENE = two_lane_scene({1: (10.0, 4.0, 20.0, 0.0, 0.0)})
CUT_IN = {1: forecast(1, [stay(), cut_in()], [0.7, 0.3])}


def tree_planner(max_branches=2, **tree):
    return Planner(Fixed(CUT_IN), PlannerConfig(max_branches=max_branches, tree=TreeSettings(**tree)), strict=True)


def test_a_cut_in_with_p_0_3_shapes_its_branch_and_not_the_p_0_7_branch():
    plan = tree_planner().plan(CUT_IN_SCENE, CUT_IN)
    tree = plan.tree
    assert tree is not None and tree.count == 2 and tree.agents == (1,)
    np.testing.assert_allclose(tree.probability, [0.7, 0.3])
    assert tree.groups == ({1: (0,)}, {1: (1,)})  # the p = 0.7 branch answers "stay", the other the cut-in
    # The cut-in's rows belong to its branch alone.
    rows = plan.constraints
    cut_in_rows = (rows.agent_id == 1) & (rows.mode == 1)
    assert cut_in_rows.any() and np.all(rows.branch[cut_in_rows] == 1)
    # The p = 0.7 branch plans as if only "stay" could happen; the cut-in branch brakes for the cut-in.
    alone = Planner(Fixed({}), PlannerConfig(), strict=True).plan(CUT_IN_SCENE, {1: forecast(1, [stay()], [1.0])})
    stay_branch, cut_in_branch = tree.trajectories
    assert cut_in_branch[-1, 3] < stay_branch[-1, 3] - 3.0
    assert abs(stay_branch[-1, 3] - alone.trajectory[-1, 3]) < 1.0
    assert tree.likeliest == 0 and np.array_equal(plan.trajectory, stay_branch)  # the plan reported is the likeliest branch
    lane_0 = cut_in()[:, 1] < 2.0  # the cut-in car is in the ego's lane
    gap = {name: (cut_in()[:, 0] - branch[1:, 0])[lane_0].min() for name, branch in (("cut-in", cut_in_branch), ("stay", stay_branch))}
    assert gap["cut-in"] > SIZE[0] - 1.0 and gap["cut-in"] > gap["stay"] + 2.0  # one QP: the soft rows (p = 0.3) give a little
    # One plan against both modes at once gives up more speed than the tree's likely branch.
    single = Planner(Fixed(CUT_IN), PlannerConfig(), strict=True).plan(CUT_IN_SCENE, CUT_IN)
    assert single.trajectory[-1, 3] < stay_branch[-1, 3] - 1.0


def test_the_shared_prefix_is_shared_exactly():
    planner = tree_planner()
    plan = planner.plan(CUT_IN_SCENE, CUT_IN)
    tree = plan.tree
    shared = tree.shared_steps
    assert 1 <= shared < N
    assert tree.prefix_gap < 1e-4  # the QP's own solution shares it, to the solver's tolerance ...
    assert np.array_equal(tree.controls[0, :shared], tree.controls[1, :shared])  # ... and the plan to the bit
    assert np.array_equal(tree.trajectories[0, : shared + 1], tree.trajectories[1, : shared + 1])
    assert np.array_equal(plan.controls[0], tree.controls[1, 0])  # the control applied is every branch's
    # After the prefix the branches part (else the tree would be pointless here).
    assert np.abs(tree.controls[0, shared:] - tree.controls[1, shared:]).max() > 0.1


def test_the_prefix_rule_is_when_the_modes_can_be_told_apart():
    modes = stack_modes(CUT_IN_SCENE, CUT_IN, N, epsilon=0.0)
    lateral = np.abs(stay()[:, 1] - cut_in()[:, 1])
    told_apart = int(np.flatnonzero(lateral >= 1.0)[0]) + 1  # same x, so the distance is the lateral one
    for minimum, expected in ((1, told_apart), (told_apart + 4, told_apart + 4)):
        tree = build_tree(modes, np.zeros(modes.count) + np.array([5.0, 0.0]), np.ones(modes.count, bool), max_branches=2,
                          settings=TreeSettings(split_distance=1.0, min_shared_steps=minimum))  # fmt: skip
        assert tree.shared_steps == expected


def test_a_branch_is_not_constrained_by_another_branchs_mode():
    agents = {1: (10.0, 4.0, 20.0, 0.0, 0.0), 2: (8.0, -4.0, 18.0, 0.0, 0.0)}
    scene = two_lane_scene(agents)
    scene = Scene(scene.time, DT, scene.agent_ids, 0, scene.history, scene.valid, scene.size,
                  scene.lanes + [Lane("a:b:2", np.stack([np.arange(-50.0, 300.0), np.full(350, -4.0)], 1), 4.0, 30.0)])  # fmt: skip
    forecasts = {
        1: forecast(1, [stay(), cut_in()], [0.6, 0.4]),
        2: forecast(2, [stay(8.0, 18.0, lane_y=-4.0), cut_in(8.0, 18.0, duration=1.2, lane_y=-4.0)], [0.55, 0.45]),
    }
    plan = Planner(Fixed(forecasts), PlannerConfig(max_branches=4), strict=True).plan(scene, forecasts)
    tree = plan.tree
    assert tree.count == 4 and set(tree.agents) == {1, 2}
    np.testing.assert_allclose(tree.probability.sum(), 1.0)
    np.testing.assert_allclose(sorted(tree.probability), sorted([0.6 * 0.55, 0.6 * 0.45, 0.4 * 0.55, 0.4 * 0.45]))
    rows = plan.constraints
    for branch, groups in enumerate(tree.groups):
        for agent, members in groups.items():
            mine = (rows.branch == branch) & (rows.agent_id == agent)
            assert set(rows.mode[mine].tolist()) <= set(members)
            # ... and the branch's modes do constrain it where they come near.
            near = collision_constraints(tree.trajectories[branch][:, :2], tree.trajectories[branch][:, 2], SIZE,
                                         tree.branch_modes[branch], settings=PlannerConfig().collision)  # fmt: skip
            assert set(near.mode[near.agent_id == agent].tolist()) <= set(members)


def test_the_tree_keeps_to_max_branches_and_covers_every_mode():
    agents = {a: (2.0 + 8.0 * a, 4.0, 15.0, 0.0, 0.0) for a in (1, 2, 3)}
    forecasts = {a: forecast(a, [stay(x, 15.0), cut_in(x, 15.0, duration=0.6 + 0.4 * a)], [0.5 + 0.05 * a, 0.5 - 0.05 * a])
                 for a, (x, *_) in agents.items()}  # fmt: skip
    scene = two_lane_scene(agents)
    for budget in (2, 3, 5):
        plan = Planner(Fixed(forecasts), PlannerConfig(max_branches=budget), strict=True).plan(scene, forecasts)
        tree = plan.tree
        assert tree is not None and 2 <= tree.count <= budget
        np.testing.assert_allclose(tree.probability.sum(), 1.0)
        assert np.all(np.diff(tree.probability) <= 1e-12)  # likeliest first
        for agent in tree.agents:  # every mode of a branching agent is answered by some branch
            assert set().union(*(g[agent] for g in tree.groups)) == {0, 1}


def test_with_one_mode_the_tree_is_todays_planner():
    scene = two_lane_scene({1: (30.0, 0.0, 20.0, 0.0, 0.0), 2: (5.0, 4.0, 24.0, 0.0, 0.0)})
    forecasts = {1: forecast(1, [stay(30.0, lane_y=0.0)], [1.0]), 2: forecast(2, [cut_in(5.0, 24.0, 2.0)], [1.0])}
    one = Planner(Fixed(forecasts), PlannerConfig(), strict=True)
    tree = Planner(Fixed(forecasts), PlannerConfig(max_branches=4), strict=True)
    for step in range(3):  # warm starts included
        a, b = one.plan(scene, forecasts), tree.plan(scene, forecasts)
        assert b.tree is None
        np.testing.assert_array_equal(a.controls, b.controls)
        np.testing.assert_array_equal(a.trajectory, b.trajectory)
        scene = Scene(scene.time + DT, DT, scene.agent_ids, 0, scene.history, scene.valid, scene.size, scene.lanes)


def _step_data(n=N):
    """A straight lane at 20 m/s, linearised at constant speed, speed reference 25 m/s."""
    jac_state = np.tile(np.eye(4), (n, 1, 1))
    jac_state[:, 0, 3] = DT
    jac_control = np.zeros((n, 4, 2))
    jac_control[:, 3, 0] = DT
    jac_control[:, 2, 1] = 20.0 / 2.7 * DT
    jac_control[:, 1, 1] = 0.0
    jac_state[:, 1, 2] = 20.0 * DT
    return StepData(
        jac_state=jac_state, jac_control=jac_control, defect=np.zeros((n, 4)), controls=np.zeros((n, 2)), previous_control=np.zeros(2),
        normal=np.tile([0.0, 1.0], (n, 1)), lateral=np.zeros(n), heading_error=np.zeros(n), speed_error=np.full(n, -5.0),
        speed=np.full(n, 20.0), control_bounds=np.array([[-6.0, -0.7], [5.0, 0.7]]), speed_bounds=np.stack([np.zeros(n), np.full(n, 40.0)]),
        heading_bound=np.full(n, 0.6), road_bounds=np.stack([np.full(n, -1.0), np.full(n, 5.0)]), steering_gain=np.zeros(n),
        steering_reference=np.zeros(n),
    )  # fmt: skip


def _rows(branches=1, steps=(12, 13, 14), rhs=-0.8, r=12):
    """A car ahead: n . dp_t >= rhs with n = (-1, 0), so dx_t <= -rhs, at ``steps``, in each branch given."""
    slots, keys = [], []
    for b in branches if isinstance(branches, (list, tuple)) else range(branches):
        slots += [b * N * r + (t - 1) * r for t in steps]
        keys += [7] * len(steps)
    c = len(slots)
    return CollisionRows(np.array(slots), np.tile([-1.0, 0.0], (c, 1)), np.full(c, rhs), np.full(c, 1e3), np.array(keys))


def _qp(branches):
    return MpcQP(horizon=N, rows_per_step=12, weights=CostWeights(), solver=SolverSettings(), branches=branches)


def test_identical_branches_solve_to_the_single_plan():
    single = _qp(1).solve(_qp(1).assemble(_step_data(), _rows()))
    tree_qp = _qp(3)
    weights = np.array([0.5, 0.3, 0.2])
    problem = tree_qp.assemble(_step_data(), _rows(3), branch_weights=weights, shared_steps=4)
    problem_rows = _rows(3)
    problem_rows.weight[:] = 1e3 * np.repeat(weights, 3)  # a row's weight carries its branch's, as the planner gives it
    solution = tree_qp.solve(tree_qp.assemble(_step_data(), problem_rows, branch_weights=weights, shared_steps=4))
    assert single.ok and solution.ok and problem.l.shape == (tree_qp.num_rows,)
    for b in range(3):
        np.testing.assert_allclose(solution.dz[tree_qp.branch_control_index[b]], single.dz[_qp(1).control_index], atol=5e-3)


def test_the_shared_rows_tie_the_prefix_and_free_the_rest():
    tree_qp = _qp(2)
    rows = _rows([1], rhs=1.0)  # only branch 1 sees the car ahead: it must be 1 m behind the nominal at steps 12-14
    solution = tree_qp.solve(tree_qp.assemble(_step_data(), rows, branch_weights=np.array([0.7, 0.3]), shared_steps=5))
    assert solution.ok
    u = solution.dz[tree_qp.branch_control_index]
    np.testing.assert_allclose(u[0, :5], u[1, :5], atol=1e-4)  # to the solver's tolerance
    x = solution.dz[tree_qp.branch_state_index]
    np.testing.assert_allclose(x[0, :6], x[1, :6], atol=1e-4)
    assert x[1, 13, 0] < x[0, 13, 0] - 2.0  # branch 1 stays behind the car after the prefix; branch 0 need not
    # Bad calls are errors.
    with pytest.raises(ValueError, match="branch_weights"):
        tree_qp.assemble(_step_data(), rows)
    with pytest.raises(ValueError, match="shared_steps"):
        tree_qp.assemble(_step_data(), rows, branch_weights=np.array([0.5, 0.5]), shared_steps=0)
    with pytest.raises(ValueError, match="branch_weights"):
        tree_qp.assemble(_step_data(), rows, branch_weights=np.array([1.0, np.nan]), shared_steps=3)


def test_the_tree_stays_warm_started_while_its_size_holds():
    planner = tree_planner()
    planner.plan(CUT_IN_SCENE, CUT_IN)
    qp = planner.qps[2]
    assert qp._warm is not None
    later = Scene(0.1, DT, CUT_IN_SCENE.agent_ids, 0, CUT_IN_SCENE.history, CUT_IN_SCENE.valid, CUT_IN_SCENE.size, CUT_IN_SCENE.lanes)
    second = planner.plan(later, CUT_IN)
    assert second.tree.count == 2 and planner.qps[2] is qp and not second.fallback


def test_risk_weights_move_mass_to_the_costliest_branches():
    p = np.array([0.6, 0.3, 0.1])
    cost = np.array([0.0, 1.0, 5.0])
    np.testing.assert_array_equal(risk_weights(p, cost, 0.0), p)
    for alpha in (0.3, 0.6, 0.9):
        w = risk_weights(p, cost, alpha)
        np.testing.assert_allclose(w.sum(), 1.0)
        assert w[2] >= p[2] and w[0] <= p[0] and np.all(w >= 0.01 * p * 0.99)
    np.testing.assert_allclose(risk_weights(p, cost, 0.9)[2], 1.0, atol=0.02)  # the worst branch alone, nearly
    planner = tree_planner(risk=0.5)
    tree = planner.plan(CUT_IN_SCENE, CUT_IN).tree
    assert tree.weight[1] > tree.probability[1]  # the cut-in branch is the costly one


def test_a_modes_rows_weigh_in_total_what_they_weigh_in_one_plan():
    plan = tree_planner().plan(CUT_IN_SCENE, CUT_IN)
    shares = row_shares(plan.tree, plan.constraints)
    branching = plan.constraints.agent_id == 1
    np.testing.assert_allclose(shares[branching], 1.0)  # a branching agent's mode: all its weight in its branch


def test_followers_and_agreeing_agents_do_not_branch():
    behind = two_lane_scene({1: (-15.0, 4.0, 30.0, 0.0, 0.0)})
    forecasts = {1: forecast(1, [stay(-15.0, 30.0), cut_in(-15.0, 30.0)], [0.6, 0.4])}
    modes = stack_modes(behind, forecasts, N, epsilon=0.0)
    follower = followers(modes, np.zeros(2), 0.0, SIZE[0], np.pi / 4)
    assert follower.all() and not eligible_modes(modes, follower, np.zeros(N), TreeSettings().same_way).any()
    assert build_tree(modes, np.zeros(modes.count), eligible_modes(modes, follower, np.zeros(N), TreeSettings().same_way), max_branches=4, settings=TreeSettings()) is None
    agreeing = {1: forecast(1, [stay(), stay(10.0, 21.0)], [0.6, 0.4])}  # both stay in their lane
    plan = Planner(Fixed(agreeing), PlannerConfig(max_branches=4), strict=True).plan(CUT_IN_SCENE, agreeing)
    assert plan.tree is None


@pytest.mark.parametrize(
    "make, match",
    [(lambda: PlannerConfig(max_branches=0), "max_branches"), (lambda: PlannerConfig(max_branches=2.5), "max_branches"),
     (lambda: TreeSettings(risk=1.0), "risk"), (lambda: TreeSettings(split_distance=0.0), "split_distance"),
     (lambda: TreeSettings(min_shared_steps=0), "min_shared_steps"), (lambda: PlannerConfig(tree="deep"), "tree")],
)  # fmt: skip
def test_bad_tree_settings_raise(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_crossing_traffic_does_not_branch_the_plan():
    # A car that may cross the ego's lane ahead (modes: cross now, or wait) heads 90 degrees off the ego's way.
    scene = two_lane_scene({1: (20.0, 12.0, 0.0, -8.0, -np.pi / 2)})
    cross = np.stack([np.full(N, 20.0), 12.0 - 8.0 * TIMES], axis=1)
    wait = np.stack([np.full(N, 20.0), 12.0 - 8.0 * np.minimum(TIMES, 0.5)], axis=1)
    forecasts = {1: forecast(1, [cross, wait], [0.6, 0.4])}
    modes = stack_modes(scene, forecasts, N, epsilon=0.0)
    assert not eligible_modes(modes, np.zeros(modes.count, bool), np.zeros(N), TreeSettings().same_way).any()
    plan = Planner(Fixed(forecasts), PlannerConfig(max_branches=4), strict=True).plan(scene, forecasts)
    assert plan.tree is None
