"""The MPC's quadratic program: fixed sparsity built once, values filled per step, solved by OSQP.

The QP is written in deviations ``dz = z - z_bar`` from the linearisation point ``z_bar`` (the
previous solution shifted by one step and rolled out from the measured state), so every number
in it is small whatever the ego's world position (highway-env's x reaches kilometres), and the
primal warm start is simply ``dz = 0``.

Variables, in this order (N = horizon, R = collision rows per step):

    dX (N+1, 4)   state deviations [x, y, psi, v], dX_0 = 0
    dU (N, 2)     control deviations [a, delta]
    s_col (N, R)  slack of the collision rows at steps 1..N

Constraint rows (``l <= A dz <= u``), in this order:

    dX_0 = 0                                                    4
    dX_{t+1} - A_t dX_t - B_t dU_t = defect_t                   4 N
    u_min - u_bar_t <= dU_t <= u_max - u_bar_t                  2 N
    v_min_t - v_bar_t <= dv_t <= v_max_t - v_bar_t              N
    -h_t - (psi_bar_t - psi_ref_t) <= dpsi_t <= h_t - (...)     N   (heading error bound)
    lower_t - e_bar_t <= n_t . dp_t <= upper_t - e_bar_t        N   (lateral road bounds, n_t = path normal)
    normal . dp_t + s_col >= rhs                                N R (collision half-planes)
    tau_t . dp_t <= stop_t - s_bar_t                            N   (a yielding ego's stop line, tau_t = path tangent)

All bounds are hard. The planner widens the road, heading and stop-line bounds to include the linearisation
point (the stop line's is free, +inf, unless the ego yields at a junction), and the control and speed bounds can always be met (braking towards standstill is
admissible, and v_min_t <= min(0, v_0 + a_max t)), so only collision rows can conflict, and those
are soft. Their slacks are free and penalised quadratically (``weight * s^2``): a negative slack
only tightens its row, so the optimum keeps it >= 0 without a bound row. (An L1 penalty with
``s >= 0`` would be exact, but every inactive row then carries a multiplier equal to its weight on
the bound row, and OSQP needs thousands of iterations to build those up; see docs/planner.md.)

The solvers behind it are in ``planner.solvers``; ``tnt-plan bench qp`` replays recorded
closed-loop QPs on all of them (docs/planner.md section 6).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from planner.config import CostWeights, SolverSettings
from planner.model import CONTROL_SIZE, STATE_SIZE
from planner.solvers import INFINITY, Pattern, QPProblem, QPSolution, check_backend, make_solver


@dataclass
class StepData:
    """Everything that changes from one step to the next, in the deviation form.

    Arrays indexed by step 1..N have N rows; ``t`` below is that step.

    :param jac_state: (N, 4, 4) A_t = dF/dx at (x_bar_t, u_bar_t), t = 0..N-1
    :param jac_control: (N, 4, 2) B_t = dF/du there
    :param defect: (N, 4) F(x_bar_t, u_bar_t) - x_bar_{t+1} (zero for a rolled-out z_bar)
    :param controls: (N, 2) u_bar
    :param previous_control: (2,) the control applied last step, for the first rate term
    :param normal: (N, 2) left normal of the reference path at step t's projection
    :param lateral: (N,) e_bar_t: lateral offset of x_bar_t from the lane centre
    :param heading_error: (N,) psi_bar_t - psi_ref_t
    :param speed_error: (N,) v_bar_t - v_ref_t, or (B, N): each tree branch's own reference
    :param speed: (N,) v_bar_t
    :param control_bounds: (2, 2) [[a_min, delta_min], [a_max, delta_max]], or (2, N, 2) per step
    :param speed_bounds: (2, N) [v_min_t, v_max_t]
    :param heading_bound: (N,) largest heading error h_t against the lane direction [rad]
    :param road_bounds: (2, N) lateral [lower_t, upper_t] for the ego centre
    :param progress_bounds: (N,) how much farther along the path's tangent than the linearisation point the ego
        centre may be at step t: a yielding ego's stop line, INFINITY where there is none; (B, N) one per branch
    :param steering_gain: (N,) lateral acceleration per unit steering at step t, v_bar_t^2 / L
        [m/s^2/rad]; zeros leave out the lateral-acceleration term
    :param steering_reference: (N,) steering that follows the path's curvature at step t [rad]
    """

    jac_state: np.ndarray
    jac_control: np.ndarray
    defect: np.ndarray
    controls: np.ndarray
    previous_control: np.ndarray
    normal: np.ndarray
    lateral: np.ndarray
    heading_error: np.ndarray
    speed_error: np.ndarray
    speed: np.ndarray
    control_bounds: np.ndarray
    speed_bounds: np.ndarray
    heading_bound: np.ndarray
    road_bounds: np.ndarray
    steering_gain: np.ndarray
    steering_reference: np.ndarray
    progress_bounds: np.ndarray | None = None


@dataclass
class CollisionRows:
    """The collision half-planes of one step, placed in the QP's rows.

    :param slot: (C,) row among the N R collision rows: (step - 1) * R + rank within the step
    :param normal: (C, 2) unit normal n
    :param rhs: (C,) right-hand side in deviations: ``n . dp_t >= rhs - slack``
    :param weight: (C,) slack penalty [1/m^2]
    :param key: (C,) identity of the (agent, mode) behind the row, to carry its multiplier over
        to the next step's row one step earlier
    """

    slot: np.ndarray
    normal: np.ndarray
    rhs: np.ndarray
    weight: np.ndarray
    key: np.ndarray


class MpcQP:
    """The planner's QP for a horizon N with R collision rows per step, for one plan or a scenario tree.

    With ``branches`` B > 1 every block above repeats per branch (branch b's plan dX_b, dU_b, its
    own collision rows and slacks), and the rows

        dU_{b,t} - dU_{0,t} = 0     for t < N_s, free after                 2 N (B - 1)

    follow the collision rows: the branches share their first N_s controls and, from one initial
    state through the same linearised dynamics, their first N_s + 1 states. N_s changes from step
    to step through these rows' bounds alone, so the sparsity stays fixed and OSQP stays warm.
    Each branch's cost terms are multiplied by its weight (its probability, or a CVaR weight; the
    planner folds the weight into its collision rows' weights). Variables and rows are laid out
    kind by kind and, within a kind, branch by branch: with B = 1 the layout is the single plan's.

    :param horizon: N
    :param rows_per_step: R, collision rows available at each step (the closest rows are kept)
    :param weights: cost weights
    :param solver: the backend and its tolerances
    :param branches: B, plans in the tree (1: one plan)
    """

    def __init__(self, *, horizon: int, rows_per_step: int, weights: CostWeights, solver: SolverSettings, branches: int = 1):
        check_backend(solver.backend)
        if horizon < 1 or rows_per_step < 0 or branches < 1:
            raise ValueError(
                f"horizon and branches must be >= 1 and rows_per_step >= 0, got {horizon}, {branches} and {rows_per_step}"
            )
        self.horizon = n = horizon
        self.rows_per_step = r = rows_per_step
        self.branches = b = branches
        self.weights = weights
        self.backend = solver.backend
        self.settings = dict(eps_abs=solver.eps_abs, eps_rel=solver.eps_rel, max_iter=solver.max_iter)

        # Variable offsets.
        self.x0 = 0
        self.u0 = STATE_SIZE * (n + 1) * b
        self.sc0 = self.u0 + CONTROL_SIZE * n * b
        self.num_variables = self.sc0 + n * r * b
        steps = np.arange(1, n + 1)
        #: (B, N+1, 4), (B, N, 2), (B, N, R): each branch's variables
        self.branch_state_index = np.arange(self.u0).reshape(b, n + 1, STATE_SIZE)
        self.branch_control_index = (self.u0 + np.arange(CONTROL_SIZE * n * b)).reshape(b, n, CONTROL_SIZE)
        self.branch_slack_index = (self.sc0 + np.arange(n * r * b)).reshape(b, n, r)
        # Branch 0's: the single plan's (B = 1) and the shared prefix's.
        self.state_index = self.branch_state_index[0]
        self.control_index = self.branch_control_index[0]
        self.collision_slack_index = self.branch_slack_index[0]

        # Constraint row offsets.
        self.row_dynamics = STATE_SIZE * b
        self.row_controls = self.row_dynamics + STATE_SIZE * n * b
        self.row_speed = self.row_controls + CONTROL_SIZE * n * b
        self.row_heading = self.row_speed + n * b
        self.row_road = self.row_heading + n * b
        self.row_collision = self.row_road + n * b
        self.row_stop = self.row_collision + n * r * b
        self.row_shared = self.row_stop + n * b
        self.num_rows = self.row_shared + CONTROL_SIZE * n * (b - 1)

        self._build_patterns(steps)
        self._solver = None
        self._warm: tuple[np.ndarray, tuple[np.ndarray, np.ndarray]] | None = None
        self._keys = (np.zeros(0, np.int64), np.zeros(0, np.int64))

    # -- structure ------------------------------------------------------------------------------

    def _build_patterns(self, steps: np.ndarray) -> None:
        n, r, b = self.horizon, self.rows_per_step, self.branches
        xi, ui = self.branch_state_index, self.branch_control_index
        x, y, psi, v = xi[:, steps, 0], xi[:, steps, 1], xi[:, steps, 2], xi[:, steps, 3]  # (B, N) each

        hessian = Pattern((self.num_variables, self.num_variables))
        self.p_xx = hessian.add(x, x)
        self.p_xy = hessian.add(x, y)
        self.p_yy = hessian.add(y, y)
        self.p_psi = hessian.add(psi, psi)
        self.p_v = hessian.add(v, v)
        self.p_uu = hessian.add(ui.ravel(), ui.ravel())
        self.p_rate = hessian.add(ui[:, :-1].ravel(), ui[:, 1:].ravel())  # (u_{t-1}, u_t), upper triangle
        self.p_col = hessian.add(self.branch_slack_index.ravel(), self.branch_slack_index.ravel())
        hessian.finish()
        self.hessian = hessian

        rows = Pattern((self.num_rows, self.num_variables))
        self.a_init = rows.add(np.arange(STATE_SIZE * b), xi[:, 0].ravel())
        dyn_rows = self.row_dynamics + np.arange(STATE_SIZE * n * b).reshape(b, n, STATE_SIZE)
        self.a_next = rows.add(dyn_rows, xi[:, 1:])
        self.a_jac_x = rows.add(dyn_rows[..., None], xi[:, :-1, None, :])
        self.a_jac_u = rows.add(dyn_rows[..., None], ui[:, :, None, :])
        self.a_controls = rows.add(self.row_controls + np.arange(CONTROL_SIZE * n * b), ui.ravel())
        self.a_speed = rows.add(self.row_speed + np.arange(n * b).reshape(b, n), v)
        self.a_heading = rows.add(self.row_heading + np.arange(n * b).reshape(b, n), psi)
        road_rows = self.row_road + np.arange(n * b).reshape(b, n)
        self.a_road = rows.add(np.stack([road_rows, road_rows], -1), np.stack([x, y], -1))
        col_rows = self.row_collision + np.arange(n * r * b).reshape(b, n, r)
        self.a_col = rows.add(
            np.stack([col_rows, col_rows, col_rows], -1),
            np.stack([np.repeat(x[..., None], r, -1), np.repeat(y[..., None], r, -1), self.branch_slack_index], -1),
        )
        stop_rows = self.row_stop + np.arange(n * b).reshape(b, n)
        self.a_stop = rows.add(np.stack([stop_rows, stop_rows], -1), np.stack([x, y], -1))
        shared_rows = self.row_shared + np.arange(CONTROL_SIZE * n * (b - 1)).reshape(b - 1, n, CONTROL_SIZE)
        self.a_shared = rows.add(
            np.stack([shared_rows, shared_rows], -1), np.stack([ui[1:], np.broadcast_to(ui[:1], ui[1:].shape)], -1)
        )
        rows.finish()
        self.constraints = rows

        # Values that never change.
        self._a_values = np.zeros(rows.size)
        self._a_values[self.a_init] = 1.0
        self._a_values[self.a_next] = 1.0
        self._a_values[self.a_controls] = 1.0
        self._a_values[self.a_speed] = 1.0
        self._a_values[self.a_heading] = 1.0
        self._a_values[self.a_shared] = np.tile([1.0, -1.0], CONTROL_SIZE * n * (b - 1))

    # -- values ---------------------------------------------------------------------------------

    def assemble(self, data: StepData, rows: CollisionRows, *, branch_weights=None, shared_steps: int | None = None) -> QPProblem:
        """Fill the QP's values for one step.

        :param data: the step's linearisation, references and bounds (the same for every branch)
        :param rows: the collision rows (slots over all branches: branch b's start at b N R; their
            weights already include the branch's weight)
        :param branch_weights: (B,) each branch's cost weight (default: 1 for a single plan)
        :param shared_steps: N_s, the controls the branches share (needed when B > 1)
        :return: the problem in the fixed layout
        """
        n, r, b = self.horizon, self.rows_per_step, self.branches
        if branch_weights is None:
            if b > 1:
                raise ValueError(f"a QP of {b} branches needs branch_weights and shared_steps")
            branch_weights = np.ones(1)
        branch_weights = np.asarray(branch_weights, dtype=float)
        if branch_weights.shape != (b,) or not np.all(np.isfinite(branch_weights)) or np.any(branch_weights <= 0):
            raise ValueError(f"branch_weights must be {b} positive numbers, got {branch_weights}")
        if b > 1 and (shared_steps is None or not 1 <= shared_steps <= n):
            raise ValueError(f"shared_steps must be in 1..{n} for a tree, got {shared_steps}")
        bw = branch_weights[:, None]  # each branch's factor on its per-step terms
        self._keys = (rows.slot, rows.key)
        # Slacks enter in units of 1/sqrt(weight) (s = s_scaled / sqrt(w), cost s_scaled^2).
        slack_weight = np.ones(n * r * b)  # unused rows: unit penalty keeps their free slack at zero
        slack_weight[rows.slot] = rows.weight
        slack_scale = 1.0 / np.sqrt(slack_weight)
        p_values, q = self._cost(data, bw)
        a_values = self._constraint_values(data, rows, slack_scale)
        lower, upper = self._bounds(data, rows, shared_steps)
        return QPProblem(
            P=p_values[self.hessian.order], q=q, A=a_values[self.constraints.order], l=lower, u=upper, slack_scale=slack_scale
        )

    def _cost(self, data: StepData, bw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The Hessian's values (OSQP's 1/2 z'Pz) and the gradient, each branch's per-step terms times its weight ``bw`` (B, 1)."""
        n, w = self.horizon, self.weights
        terminal = np.ones(n)
        terminal[-1] = w.terminal
        normal = data.normal
        p_values = np.empty(self.hessian.size)
        lateral = 2.0 * w.lateral * terminal
        p_values[self.p_xx] = (bw * (lateral * normal[:, 0] ** 2)).ravel()
        p_values[self.p_xy] = (bw * (lateral * normal[:, 0] * normal[:, 1])).ravel()
        p_values[self.p_yy] = (bw * (lateral * normal[:, 1] ** 2)).ravel()
        p_values[self.p_psi] = (bw * (2.0 * w.heading * terminal)).ravel()
        p_values[self.p_v] = (bw * (2.0 * w.speed * terminal)).ravel()
        effort = np.tile([w.acceleration, w.steering], (n, 1))
        curve = w.lateral_acceleration * data.steering_gain**2  # on (delta - delta_path)^2
        effort[:, 1] += curve
        rate = np.array([w.acceleration_rate, w.steering_rate])
        # Each u_t appears in the rate terms with u_{t-1} and u_{t+1} (u_{-1}: last applied control).
        rate_count = np.full((n, 1), 2.0)
        rate_count[-1] = 1.0
        p_values[self.p_uu] = (bw * (2.0 * effort + 2.0 * rate * rate_count).ravel()).ravel()
        p_values[self.p_rate] = (bw * np.tile(-2.0 * rate, n - 1)).ravel()
        p_values[self.p_col] = 2.0

        q = np.zeros(self.num_variables)
        xi, ui = self.branch_state_index[:, 1:], self.branch_control_index
        q[xi[..., 0]] = bw * (lateral * data.lateral * normal[:, 0])
        q[xi[..., 1]] = bw * (lateral * data.lateral * normal[:, 1])
        q[xi[..., 2]] = bw * (2.0 * w.heading * terminal * data.heading_error)
        q[xi[..., 3]] = bw * (2.0 * w.speed * terminal * data.speed_error)
        previous = np.vstack([data.previous_control[None], data.controls[:-1]])
        change = data.controls - previous  # u_bar_t - u_bar_{t-1}
        grad_u = 2.0 * effort * data.controls + 2.0 * rate * change
        grad_u[:, 1] -= 2.0 * curve * data.steering_reference
        grad_u[:-1] -= 2.0 * rate * change[1:]
        q[ui] = bw[..., None] * grad_u
        return p_values, q

    def _constraint_values(self, data: StepData, rows: CollisionRows, slack_scale: np.ndarray) -> np.ndarray:
        """The constraint matrix's values: the dynamics' Jacobians, the road rows' normals, the collision rows."""
        n, r, b = self.horizon, self.rows_per_step, self.branches
        a_values = self._a_values.copy()
        a_values[self.a_jac_x] = -np.tile(data.jac_state.ravel(), b)
        a_values[self.a_jac_u] = -np.tile(data.jac_control.ravel(), b)
        a_values[self.a_road] = np.tile(data.normal.ravel(), b)
        a_values[self.a_stop] = np.tile(np.stack([data.normal[:, 1], -data.normal[:, 0]], axis=1).ravel(), b)  # the tangent
        col = np.zeros((n * r * b, 3))
        col[:, 2] = slack_scale
        col[rows.slot, :2] = rows.normal
        a_values[self.a_col] = col.ravel()
        return a_values

    def _bounds(self, data: StepData, rows: CollisionRows, shared_steps: int | None) -> tuple[np.ndarray, np.ndarray]:
        """The rows' lower and upper bounds, in the deviations from the linearisation point."""
        n, r, b = self.horizon, self.rows_per_step, self.branches

        def per_branch(values) -> np.ndarray:
            return np.tile(np.ravel(values), b)

        lower = np.empty(self.num_rows)
        upper = np.empty(self.num_rows)
        lower[: self.row_dynamics] = upper[: self.row_dynamics] = 0.0
        lower[self.row_dynamics : self.row_controls] = upper[self.row_dynamics : self.row_controls] = per_branch(data.defect)
        lower[self.row_controls : self.row_speed] = per_branch(data.control_bounds[0] - data.controls)
        upper[self.row_controls : self.row_speed] = per_branch(data.control_bounds[1] - data.controls)
        lower[self.row_speed : self.row_heading] = per_branch(data.speed_bounds[0] - data.speed)
        upper[self.row_speed : self.row_heading] = per_branch(data.speed_bounds[1] - data.speed)
        lower[self.row_heading : self.row_road] = per_branch(-data.heading_bound - data.heading_error)
        upper[self.row_heading : self.row_road] = per_branch(data.heading_bound - data.heading_error)
        lower[self.row_road : self.row_collision] = per_branch(data.road_bounds[0] - data.lateral)
        upper[self.row_road : self.row_collision] = per_branch(data.road_bounds[1] - data.lateral)
        col_lower = np.full(n * r * b, -INFINITY)
        col_lower[rows.slot] = rows.rhs
        lower[self.row_collision : self.row_stop] = col_lower
        upper[self.row_collision : self.row_stop] = INFINITY
        lower[self.row_stop : self.row_shared] = -INFINITY
        upper[self.row_stop : self.row_shared] = INFINITY if data.progress_bounds is None else np.broadcast_to(data.progress_bounds, (b, n)).ravel()
        if b > 1:
            shared = np.zeros((b - 1, n, CONTROL_SIZE))
            free = np.arange(n) >= shared_steps
            lower[self.row_shared :] = np.where(free[None, :, None], -INFINITY, shared).ravel()
            upper[self.row_shared :] = np.where(free[None, :, None], INFINITY, shared).ravel()
        return lower, upper

    def collision_slack(self, dz: np.ndarray, problem: QPProblem) -> np.ndarray:
        """Physical slack [m] of every collision row (B N R,) in a solution ``dz`` of ``problem``."""
        return dz[self.branch_slack_index.ravel()] * problem.slack_scale

    # -- solving --------------------------------------------------------------------------------

    def reset(self) -> None:
        """Forget the warm start (a new episode)."""
        self._warm = None

    def solve(self, problem: QPProblem) -> QPSolution:
        """Solve, warm-started from the last solution: primal dz = 0 (the shifted plan), duals shifted one step.

        A solver's failure gives ``ok=False``; a problem that does not fit the layout raises ValueError.
        """
        sizes = dict(P=self.hessian.size, q=self.num_variables, A=self.constraints.size, l=self.num_rows, u=self.num_rows)
        wrong = [f"{name} has shape {np.shape(getattr(problem, name))}, not ({size},)"
                 for name, size in sizes.items() if np.shape(getattr(problem, name)) != (size,)]  # fmt: skip
        if wrong:  # a programming error; some solvers (piqp) crash the process on mis-sized data
            raise ValueError(f"QPProblem does not fit this MpcQP's layout: {'; '.join(wrong)}")
        if self._solver is None:
            self._solver = make_solver(self, problem)
        warm = None if self._warm is None else (np.zeros(self.num_variables), self._shift_duals(*self._warm))
        start = time.perf_counter()
        dz, y, status, ok, iterations = self._solver.solve(problem, warm)
        elapsed = time.perf_counter() - start
        ok = ok and bool(np.all(np.isfinite(dz)))
        self._warm = (y, self._keys) if ok else None
        return QPSolution(ok=ok, status=status, dz=dz, y=y, iterations=iterations, solve_time=elapsed)

    def _shift_duals(self, y: np.ndarray, keys: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        """The last solution's multipliers moved one step earlier, to warm-start this step's QP.

        Per-step blocks shift by one step within each branch (the last step repeats); a collision
        row takes the multiplier of the row of its branch that had the same key one step later.
        """
        n, r, b = self.horizon, self.rows_per_step, self.branches
        shifted = np.zeros(self.num_rows)

        def shift(start: int, width: int, count: int = b) -> None:
            block = y[start : start + count * n * width].reshape(count, n, width)
            shifted[start : start + count * n * width] = np.concatenate([block[:, 1:], block[:, -1:]], axis=1).ravel()

        shifted[: self.row_dynamics] = y[self.row_dynamics : self.row_controls].reshape(b, n, STATE_SIZE)[:, 0].ravel()
        shift(self.row_dynamics, STATE_SIZE)
        shift(self.row_controls, CONTROL_SIZE)
        shift(self.row_speed, 1)
        shift(self.row_heading, 1)
        shift(self.row_road, 1)
        shift(self.row_stop, 1)
        shift(self.row_shared, CONTROL_SIZE, b - 1)
        old_slot, old_key = keys
        new_slot, new_key = self._keys
        if len(old_slot) and len(new_slot):
            # Identify rows by (key, branch, step); the old row at step t + 1 becomes the new one at step t.
            def identity(key, slot, step_shift):
                branch, within = np.divmod(slot, n * r)
                return (key * b + branch) * (n + 2) + within // r + step_shift

            old_id = identity(old_key, old_slot, -1)
            new_id = identity(new_key, new_slot, 0)
            order = np.argsort(old_id)
            position = np.clip(np.searchsorted(old_id[order], new_id), 0, len(order) - 1)
            match = old_id[order][position] == new_id
            values = y[self.row_collision + old_slot[order][position]]
            shifted[self.row_collision + new_slot[match]] = values[match]
        return shifted
