"""QP assembly and real solves on every backend (osqp, casadi, qpsolvers:NAME)."""

from dataclasses import replace

import numpy as np
import osqp
import pytest
import scipy.sparse as sp

from planner import LaneChoiceSettings, Planner, PlannerConfig
from planner.model import STATE_SIZE as STATE, BicycleModel
from planner.config import CostWeights, SolverSettings
from planner.qp import CollisionRows, MpcQP, StepData
from planner.solvers import _QpsolversSolver

N, R, DT = 30, 4, 0.1


def step_data(model, speed=20.0, lateral=0.0, speed_ref=20.0, controls=None, state=None):
    """A straight road along +x with the ego `lateral` metres to its left, linearised along a rollout."""
    controls = np.zeros((N, 2)) if controls is None else controls
    state = np.array([0.0, lateral, 0.0, speed]) if state is None else state
    nominal = model.rollout(state, controls)
    jac_state, jac_control, next_states = model.linearise(nominal, controls)
    return nominal, StepData(
        jac_state=jac_state,
        jac_control=jac_control,
        defect=next_states - nominal[1:],
        controls=controls,
        previous_control=np.zeros(2),
        normal=np.tile([0.0, 1.0], (N, 1)),
        lateral=nominal[1:, 1],
        heading_error=nominal[1:, 2],
        speed_error=nominal[1:, 3] - speed_ref,
        speed=nominal[1:, 3],
        control_bounds=np.array([[-5.0, -np.pi / 4], [5.0, np.pi / 4]]),
        speed_bounds=np.stack([np.zeros(N), np.full(N, 40.0)]),
        heading_bound=np.full(N, 0.6),
        road_bounds=np.stack([np.full(N, -5.0), np.full(N, 5.0)]),
        steering_gain=nominal[:-1, 3] ** 2 / 5.0,
        steering_reference=np.zeros(N),
    )


def no_rows():
    return CollisionRows(np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros(0), np.zeros(0), np.zeros(0, np.int64))


def wall_ahead(nominal, x_limit, weight, steps=range(1, N + 1)):
    """Rows x_t <= x_limit (n = (-1, 0)) in deviation form, one per step, slot 0 of each step."""
    steps = np.array(list(steps))
    normal = np.tile([-1.0, 0.0], (len(steps), 1))
    rhs = -x_limit - np.einsum("ci,ci->c", normal, nominal[steps, :2])
    return CollisionRows((steps - 1) * R, normal, rhs, np.full(len(steps), weight), np.arange(len(steps)))


def rows_at(slots, keys):
    """Placeholder rows in the given slots with the given (agent, mode) keys."""
    count = len(slots)
    return CollisionRows(np.array(slots), np.tile([-1.0, 0.0], (count, 1)), np.zeros(count), np.ones(count), np.array(keys))


def solution(qp, nominal, data, dz):
    states = nominal + dz[qp.state_index]
    controls = data.controls + dz[qp.control_index]
    return states, controls


def test_patterns_are_built_once_and_updates_match_a_fresh_solve():
    model = BicycleModel(horizon=N)
    qp = MpcQP(horizon=N, rows_per_step=R, weights=CostWeights(), solver=SolverSettings())
    nominal_a, data_a = step_data(model, lateral=1.0)
    nominal_b, data_b = step_data(model, speed=15.0, lateral=-0.5, speed_ref=25.0)
    problem_a = qp.assemble(data_a, no_rows())
    first = qp.solve(problem_a)
    solver = qp._solver
    problem_b = qp.assemble(data_b, wall_ahead(nominal_b, 30.0, 1.0e4))
    assert len(problem_a.P) == len(problem_b.P) and len(problem_a.A) == len(problem_b.A)
    second = qp.solve(problem_b)
    assert qp._solver is solver  # updated in place, not set up again
    assert first.ok and second.ok
    fresh = osqp.OSQP()
    fresh.setup(qp.hessian.csc(problem_b.P), problem_b.q, qp.constraints.csc(problem_b.A), problem_b.l, problem_b.u,
                verbose=False, eps_abs=1e-6, eps_rel=1e-6, max_iter=20000)  # fmt: skip
    reference = fresh.solve(raise_error=False)
    np.testing.assert_allclose(second.dz[qp.control_index], reference.x[qp.control_index], atol=2e-2)


def test_tracking_returns_to_the_lane_centre_within_bounds():
    model = BicycleModel(horizon=N)
    qp = MpcQP(horizon=N, rows_per_step=R, weights=CostWeights(), solver=SolverSettings())
    nominal, data = step_data(model, lateral=1.5)
    result = qp.solve(qp.assemble(data, no_rows()))
    assert result.ok, result.status
    states, controls = solution(qp, nominal, data, result.dz)
    assert np.all(np.abs(controls[:, 1]) <= np.pi / 4 + 1e-3) and np.all(np.abs(controls[:, 0]) <= 5.0 + 1e-3)
    assert abs(states[-1, 1]) < 0.5 < abs(states[0, 1])  # steers back towards y = 0
    # The QP's states follow its linearised dynamics, close to the true model for this manoeuvre.
    np.testing.assert_allclose(states, model.rollout(states[0], controls), atol=0.1)


def test_lateral_acceleration_term_smooths_a_fast_lane_change():
    """At 30 m/s a 4 m lane change is far gentler with the v^2-scaled steering cost than without."""
    model = BicycleModel(horizon=N)
    peaks = {}
    for weight in (0.0, CostWeights().lateral_acceleration):
        qp = MpcQP(horizon=N, rows_per_step=R, weights=CostWeights(lateral_acceleration=weight), solver=SolverSettings())
        nominal, data = step_data(model, speed=30.0, lateral=4.0, speed_ref=30.0)
        result = qp.solve(qp.assemble(data, no_rows()))
        assert result.ok, result.status
        states, controls = solution(qp, nominal, data, result.dz)
        peaks[weight] = np.max(np.abs(states[:-1, 3] ** 2 * controls[:, 1] / model.length))
    assert weight > 0 and peaks[weight] < 0.5 * peaks[0.0], peaks


def test_collision_rows_are_enforced():
    model = BicycleModel(horizon=N)
    qp = MpcQP(horizon=N, rows_per_step=R, weights=CostWeights(), solver=SolverSettings())
    nominal, data = step_data(model, speed=20.0)
    assert nominal[-1, 0] > 50.0
    problem = qp.assemble(data, wall_ahead(nominal, 40.0, 1.0e4))
    result = qp.solve(problem)
    assert result.ok
    states, controls = solution(qp, nominal, data, result.dz)
    assert states[:, 0].max() <= 40.0 + 0.05
    assert controls[0, 0] < -1.0  # brakes now
    assert qp.collision_slack(result.dz, problem).max() < 0.05


def test_the_stop_line_bounds_the_progress_however_fast_the_speed_reference():
    """A yielding ego (planner.junction) at 10 m/s, 20 m from its stop, with the speed reference left at 10 m/s and a
    linearisation point that drives through: the stop line alone holds it, on the osqp and a qpsolvers QP."""
    model = BicycleModel(horizon=N)
    for backend in ("osqp", "qpsolvers:piqp"):
        qp = MpcQP(horizon=N, rows_per_step=R, weights=CostWeights(), solver=SolverSettings(backend=backend))
        nominal, data = step_data(model, speed=10.0, speed_ref=10.0)
        free = qp.solve(qp.assemble(data, no_rows()))
        assert solution(qp, nominal, data, free.dz)[0][:, 0].max() > 25.0
        qp.reset()
        data = replace(data, progress_bounds=20.0 - nominal[1:, 0])
        result = qp.solve(qp.assemble(data, no_rows()))
        assert result.ok, (backend, result.status)
        states, controls = solution(qp, nominal, data, result.dz)
        assert states[:, 0].max() <= 20.0 + 1e-3 and controls[0, 0] < -1.0, backend


def test_soft_rows_give_way_by_their_weight():
    model = BicycleModel(horizon=N)
    nominal, data = step_data(model, speed=20.0)
    violation = {}
    for weight in (1.0, 100.0, 1.0e4):
        qp = MpcQP(horizon=N, rows_per_step=R, weights=CostWeights(), solver=SolverSettings())
        result = qp.solve(qp.assemble(data, wall_ahead(nominal, 45.0, weight)))
        states, _ = solution(qp, nominal, data, result.dz)
        violation[weight] = max(states[:, 0].max() - 45.0, 0.0)
    assert violation[1.0] > violation[100.0] > violation[1.0e4]
    assert violation[1.0] > 5.0 and violation[1.0e4] < 0.1


def test_slack_is_reported_in_metres():
    model = BicycleModel(horizon=N)
    qp = MpcQP(horizon=N, rows_per_step=R, weights=CostWeights(), solver=SolverSettings())
    nominal, data = step_data(model, speed=20.0)
    # x_1 is 2 m ahead whatever the controls: asking for x_1 <= 1 m is 1 m infeasible.
    rows = wall_ahead(nominal, 1.0, 1.0e4, steps=[1])
    problem = qp.assemble(data, rows)
    result = qp.solve(problem)
    assert result.ok
    assert qp.collision_slack(result.dz, problem)[rows.slot[0]] == pytest.approx(1.0, abs=0.02)


def test_warm_start_saves_iterations_along_a_receding_horizon(monkeypatch):
    """In a closed-loop highway episode, shifted duals save OSQP iterations over cold starts."""
    from tnt_plan.evaluate.loop.closed_loop import EpisodeTask, run_episode

    solve, iterations = MpcQP.solve, {}
    for warm in (True, False):
        counts = []

        def counted(self, problem, warm=warm, counts=counts):
            if not warm:
                self.reset()
            result = solve(self, problem)
            counts.append(result.iterations)
            return result

        monkeypatch.setattr(MpcQP, "solve", counted)
        run_episode(EpisodeTask("highway", 1, "mpc", "cv", config={"duration": 5.0}))
        iterations[warm] = sum(counts)
    assert iterations[True] < 0.85 * iterations[False], iterations


def test_casadi_backend_solves_the_same_problem():
    model = BicycleModel(horizon=N)
    nominal, data = step_data(model, speed=20.0, lateral=1.0)
    rows = wall_ahead(nominal, 40.0, 1.0e4)
    answers = {}
    for backend in ("osqp", "casadi"):
        qp = MpcQP(horizon=N, rows_per_step=R, weights=CostWeights(), solver=SolverSettings(backend=backend, eps_abs=1e-5, eps_rel=1e-5))
        result = qp.solve(qp.assemble(data, rows))
        assert result.ok, (backend, result.status)
        answers[backend] = result.dz
    np.testing.assert_allclose(answers["osqp"][: qp.sc0], answers["casadi"][: qp.sc0], atol=5e-3)


def objective(qp, problem, dz):
    """1/2 dz'P dz + q'dz with the full P (the problem stores its upper triangle)."""
    upper = qp.hessian.csc(problem.P)
    return 0.5 * dz @ ((upper + sp.triu(upper, 1).T) @ dz) + problem.q @ dz


def installed(name):
    qpsolvers = pytest.importorskip("qpsolvers")
    if name not in qpsolvers.available_solvers:
        pytest.skip(f"qpsolvers has no {name} here (installed: {qpsolvers.available_solvers})")


@pytest.mark.parametrize("name", ["osqp", "piqp", "proxqp", "clarabel", "daqp"])
def test_qpsolvers_backends_solve_the_same_problems(name):
    """The same two steps (no rows, then a wall: some collision rows used, some not) as direct osqp, duals included."""
    installed(name)
    model = BicycleModel(horizon=N)
    nominal_a, data_a = step_data(model, speed=20.0, lateral=1.0)
    nominal_b, data_b = step_data(model, speed=18.0, lateral=0.5)
    steps = [(data_a, no_rows()), (data_b, wall_ahead(nominal_b, 38.0, 1.0e4, steps=range(10, N + 1)))]
    reference = MpcQP(horizon=N, rows_per_step=R, weights=CostWeights(), solver=SolverSettings(eps_abs=1e-6, eps_rel=1e-6))
    qp = MpcQP(horizon=N, rows_per_step=R, weights=CostWeights(), solver=SolverSettings(backend=f"qpsolvers:{name}", eps_abs=1e-6, eps_rel=1e-6))
    for data, rows in steps:
        expected = reference.solve(reference.assemble(data, rows))
        problem = qp.assemble(data, rows)
        result = qp.solve(problem)
        assert expected.ok and result.ok, (result.status, expected.status)
        assert result.status == "solved"
        np.testing.assert_allclose(result.dz[: qp.sc0], expected.dz[: qp.sc0], atol=5e-3)
        f, f_expected = objective(qp, problem, result.dz), objective(reference, problem, expected.dz)
        assert f == pytest.approx(f_expected, rel=1e-4, abs=1e-4)
        # Multipliers in OSQP's convention: same values, negative at the active lower (collision) bounds.
        scale = np.abs(expected.y).max()
        np.testing.assert_allclose(result.y, expected.y, atol=1e-4 * scale)
    active = qp.row_collision + rows.slot[expected.y[qp.row_collision + rows.slot] < -1e-3 * scale]
    assert len(active) and np.all(result.y[active] < 0)
    if name in ("osqp", "piqp", "proxqp"):  # the solvers whose iteration count qpsolvers passes on
        assert result.iterations > 0


@pytest.mark.parametrize("name", ["osqp", "piqp", "proxqp", "clarabel", "daqp"])
def test_qpsolvers_rows_that_change_kind_are_handled(name):
    """Rows that are two-sided in the layout can arrive as equalities or free rows: the cached split is rebuilt."""
    installed(name)
    model = BicycleModel(horizon=N)
    nominal, data = step_data(model, speed=20.0, lateral=1.0)
    qp = MpcQP(horizon=N, rows_per_step=R, weights=CostWeights(), solver=SolverSettings(backend=f"qpsolvers:{name}", eps_abs=1e-7, eps_rel=1e-7))
    reference = MpcQP(horizon=N, rows_per_step=R, weights=CostWeights(), solver=SolverSettings(eps_abs=1e-7, eps_rel=1e-7))
    problem = qp.assemble(data, wall_ahead(nominal, 40.0, 1.0e4))
    assert qp.solve(problem).ok
    changed = replace(problem, l=problem.l.copy(), u=problem.u.copy())
    changed.l[qp.row_heading : qp.row_road] = -np.inf  # heading rows free
    changed.u[qp.row_heading : qp.row_road] = np.inf
    changed.l[qp.row_speed + 5] = changed.u[qp.row_speed + 5] = 0.5  # dv_6 = 0.5 exactly
    result, expected = qp.solve(changed), reference.solve(changed)
    assert result.ok and expected.ok
    np.testing.assert_allclose(result.dz[: qp.sc0], expected.dz[: qp.sc0], atol=1e-3)
    assert result.dz[qp.state_index[6, 3]] == pytest.approx(0.5, abs=1e-5)
    np.testing.assert_allclose(result.y, expected.y, atol=1e-3 * np.abs(expected.y).max())


def test_qpsolvers_failures_give_ok_false_and_bad_problems_raise():
    installed("piqp")
    model = BicycleModel(horizon=N)
    nominal, data = step_data(model, speed=20.0, lateral=1.0)
    rows = wall_ahead(nominal, 40.0, 1.0e4)
    qp = MpcQP(horizon=N, rows_per_step=R, weights=CostWeights(), solver=SolverSettings(backend="qpsolvers:piqp", max_iter=1))
    problem = qp.assemble(data, rows)
    result = qp.solve(problem)
    assert not result.ok and result.status.startswith("not solved") and "MAX_ITER" in result.status
    qp = MpcQP(horizon=N, rows_per_step=R, weights=CostWeights(), solver=SolverSettings(backend="qpsolvers:piqp"))
    broken = replace(problem, q=problem.q.copy())
    broken.q[qp.control_index[0, 0]] = np.nan  # never reaches the solver (proxqp would loop forever)
    result = qp.solve(broken)
    assert not result.ok and "non-finite" in result.status
    with pytest.raises(ValueError, match="does not fit"):
        qp.solve(replace(problem, q=problem.q[:-1]))  # a programming error raises (piqp would crash)


def test_planner_plans_with_a_qpsolvers_backend():
    """A likely cut-in with piqp: solved, no fallback, and the same plan as with osqp."""
    installed("piqp")
    from test_planner_integration import Fixed, clear_of, cut_in, cut_in_forecast, two_lane_scene

    scene = two_lane_scene({1: (10.0, 4.0, 20.0, 0.0, 0.0)})
    planners = {
        backend: Planner(Fixed(cut_in_forecast(0.9)), PlannerConfig(lanes=LaneChoiceSettings(change_cost=1e3), solver=SolverSettings(backend=backend)))
        for backend in ("osqp", "qpsolvers:piqp")
    }
    plans = {backend: planner.plan(scene) for backend, planner in planners.items()}
    assert isinstance(planners["qpsolvers:piqp"].qp._solver, _QpsolversSolver)
    plan = plans["qpsolvers:piqp"]
    assert not plan.fallback and plan.status == "solved" and plan.iterations > 0
    assert clear_of(plan, cut_in()) and plan.constraints.active.any()
    # Both stop at eps 1e-3, so their controls agree to about 0.1 (m/s^2, rad), not to rounding.
    np.testing.assert_allclose(plan.controls, plans["osqp"].controls, atol=0.1)


def test_highway_closed_loop_with_a_qpsolvers_backend():
    installed("piqp")
    from tnt_plan.forecast import ConstantVelocity

    from tnt_plan.highway import Driver, make_env

    env = make_env("highway", seed=0)
    planner = Planner(ConstantVelocity(), PlannerConfig(solver=SolverSettings(backend="qpsolvers:piqp")))
    driver = Driver(planner)
    for _ in range(10):
        env.step(driver.act(env))
        assert not planner.last_plan.fallback, planner.last_plan.status
    assert not env.unwrapped.vehicle.crashed
    assert isinstance(planner.qp._solver, _QpsolversSolver) and planner.qp._solver.name == "piqp"


def test_bad_arguments():
    with pytest.raises(ValueError, match="SolverSettings.backend: unknown QP backend 'gurobi'; available: osqp, casadi"):
        SolverSettings(backend="gurobi")
    with pytest.raises(ValueError, match="SolverSettings.backend: .*'qpsolvers:nonexistent'.*not an installed qpsolvers solver; available: osqp, casadi"):
        SolverSettings(backend="qpsolvers:nonexistent")
    with pytest.raises(ValueError, match="horizon"):
        MpcQP(horizon=0, rows_per_step=R, weights=CostWeights(), solver=SolverSettings())
    with pytest.raises(TypeError):
        MpcQP(N, R, CostWeights(), SolverSettings())  # keyword-only: same-typed numbers cannot be swapped unnoticed


def test_duals_move_one_step_earlier_with_their_rows():
    qp = MpcQP(horizon=N, rows_per_step=R, weights=CostWeights(), solver=SolverSettings())
    model = BicycleModel(horizon=N)
    nominal, data = step_data(model)
    # Last step: agent-mode 7 had rows at steps 5 and 6; this step the same key sits at step 4 and 5.
    qp.assemble(data, rows_at([4 * R + 1, 5 * R], [7, 7]))
    old_keys = qp._keys
    y = np.zeros(qp.num_rows)
    y[qp.row_collision + 4 * R + 1] = 11.0  # key 7 at step 5
    y[qp.row_collision + 5 * R] = 22.0  # key 7 at step 6
    dynamics = np.arange(STATE * N, dtype=float)
    y[qp.row_dynamics : qp.row_controls] = dynamics
    qp.assemble(data, rows_at([3 * R + 2, 4 * R + 3, 6 * R], [7, 7, 8]))
    shifted = qp._shift_duals(y, old_keys)
    assert shifted[qp.row_collision + 3 * R + 2] == 11.0  # step 4 <- old step 5
    assert shifted[qp.row_collision + 4 * R + 3] == 22.0  # step 5 <- old step 6
    assert shifted[qp.row_collision + 6 * R] == 0.0  # a new key starts from zero
    np.testing.assert_array_equal(shifted[qp.row_dynamics : qp.row_dynamics + STATE * (N - 1)], dynamics[STATE:])
