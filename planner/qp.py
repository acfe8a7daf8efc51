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

All bounds are hard. The planner widens the road and heading bounds to include the linearisation
point, and the control and speed bounds can always be met (braking towards standstill is
admissible, and v_min_t <= min(0, v_0 + a_max t)), so only collision rows can conflict, and those
are soft. Their slacks are free and penalised quadratically (``weight * s^2``): a negative slack
only tightens its row, so the optimum keeps it >= 0 without a bound row. (An L1 penalty with
``s >= 0`` would be exact, but every inactive row then carries a multiplier equal to its weight on
the bound row, and OSQP needs thousands of iterations to build those up; see docs/planner.md.)

Backends (``MpcQP(backend=...)``, ``PlannerConfig.qp_backend``) solve the same data:

- ``"osqp"`` (default): the osqp package directly: setup once, then ``update(Px, Ax, q, l, u)``
  and a warm start (primal and shifted duals) per step;
- ``"casadi"``: ``casadi.conic`` with the ``osqp`` plugin, sparsity fixed at construction;
- ``"qpsolvers:NAME"``: any solver in ``qpsolvers.available_solvers`` (osqp, piqp, proxqp,
  clarabel, daqp, ...) through ``qpsolvers.solve_problem``, a fresh setup per call, on the problem
  rewritten as ``A z = b``, ``G z <= h`` (see ``_QpsolversSolver``; dense matrices for the
  dense-only daqp). Its multipliers are mapped back to OSQP's convention, so ``QPSolution.y``
  means the same on every backend, but only the primal warm start goes in (``initvals``, which
  the interior-point piqp and clarabel ignore): qpsolvers has no dual warm start. Tolerances:
  see ``_qpsolvers_settings``.

``tnt-plan bench qp`` (``tnt_plan/evaluate/qp_bench.py``) replays recorded closed-loop QPs on all
of them; docs/planner.md section 6 has the numbers.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass
from typing import NamedTuple

import casadi as ca
import numpy as np
import osqp
import scipy.sparse as sp

from planner.model import CONTROL_SIZE, STATE_SIZE

BACKENDS = ("osqp", "casadi")
QPSOLVERS_PREFIX = "qpsolvers:"
INFINITY = np.inf  # osqp clips to its own OSQP_INFTY; casadi passes inf through
# OSQP settings besides the tolerances, the same for every way OSQP is called.
OSQP_OPTIONS = {"polishing": True, "adaptive_rho": True, "adaptive_rho_tolerance": 2.0}


def available_backends() -> list[str]:
    """Every QP backend usable here: ``BACKENDS`` and ``"qpsolvers:NAME"`` per installed qpsolvers solver."""
    import qpsolvers  # imports every solver it finds: only when asked for

    return [*BACKENDS, *(QPSOLVERS_PREFIX + name for name in qpsolvers.available_solvers)]


def check_backend(backend: str) -> None:
    """Raise ValueError unless ``backend`` is usable here (see ``available_backends``).

    :param backend: "osqp", "casadi" or "qpsolvers:NAME"
    """
    if backend in BACKENDS:
        return
    if isinstance(backend, str) and backend.startswith(QPSOLVERS_PREFIX):
        available = available_backends()
        if backend in available:
            return
        raise ValueError(
            f"unknown QP backend {backend!r}: {backend[len(QPSOLVERS_PREFIX):]!r} is not an installed qpsolvers "
            f"solver; available: {', '.join(available)}"
        )
    raise ValueError(f"unknown QP backend {backend!r}; available: {', '.join(available_backends())}")


@dataclass(frozen=True)
class CostWeights:
    """Weights of the QP's cost (each term is weight * residual^2 per step).

    :param lateral: offset from the reference lane's centre [1/m^2]
    :param heading: heading error against the lane direction [1/rad^2]
    :param speed: speed error against the reference speed [s^2/m^2]
    :param acceleration: acceleration [s^4/m^2]
    :param steering: steering angle [1/rad^2]
    :param lateral_acceleration: lateral acceleration beyond the path's own, v^2 (delta -
        delta_path) / L at the nominal speed [s^4/m^2]; makes steering away from the path cost
        more with speed, so lane changes stay smooth at 30 m/s while curves are still followed
    :param acceleration_rate: change of acceleration between steps [s^4/m^2]
    :param steering_rate: change of steering between steps [1/rad^2]
    :param terminal: factor on the lateral, heading and speed terms at the last step
    """

    lateral: float = 0.5
    heading: float = 4.0
    speed: float = 0.5
    acceleration: float = 0.05
    steering: float = 5.0
    lateral_acceleration: float = 0.2
    acceleration_rate: float = 0.5
    steering_rate: float = 200.0
    terminal: float = 3.0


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
    :param speed_error: (N,) v_bar_t - v_ref_t
    :param speed: (N,) v_bar_t
    :param control_bounds: (2, 2) [[a_min, delta_min], [a_max, delta_max]], or (2, N, 2) per step
    :param speed_bounds: (2, N) [v_min_t, v_max_t]
    :param heading_bound: (N,) largest heading error h_t against the lane direction [rad]
    :param road_bounds: (2, N) lateral [lower_t, upper_t] for the ego centre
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


@dataclass
class QPProblem:
    """One step's numbers in the fixed layout: P (upper triangle) and A as CSC data arrays."""

    P: np.ndarray
    q: np.ndarray
    A: np.ndarray
    l: np.ndarray  # noqa: E741 - OSQP's name
    u: np.ndarray


@dataclass
class QPSolution:
    """A solver's answer.

    :param ok: whether the solution can be used (solved, or solved inaccurate but finite)
    :param status: the solver's status text
    :param dz: (n,) primal solution (deviation from z_bar)
    :param y: (m,) constraint multipliers
    :param iterations: solver iterations (-1 if unknown)
    :param solve_time: wall time of the solver call [s]
    """

    ok: bool
    status: str
    dz: np.ndarray
    y: np.ndarray
    iterations: int
    solve_time: float


class _Pattern:
    """A sparse pattern given block by block in COO order, with the map to CSC data order."""

    def __init__(self, shape: tuple[int, int]):
        self.shape = shape
        self.rows: list[np.ndarray] = []
        self.cols: list[np.ndarray] = []
        self.size = 0

    def add(self, rows, cols) -> slice:
        rows, cols = np.broadcast_arrays(np.asarray(rows, dtype=np.int64), np.asarray(cols, dtype=np.int64))
        self.rows.append(rows.ravel())
        self.cols.append(cols.ravel())
        start = self.size
        self.size += rows.size
        return slice(start, self.size)

    def finish(self) -> None:
        rows, cols = np.concatenate(self.rows), np.concatenate(self.cols)
        marker = sp.csc_matrix((np.arange(1, len(rows) + 1, dtype=float), (rows, cols)), shape=self.shape)
        marker.sort_indices()
        if marker.nnz != len(rows):
            raise AssertionError("QP pattern has duplicate entries")
        #: csc_data = coo_values[order]
        self.order = marker.data.astype(np.int64) - 1
        self.indptr, self.indices = marker.indptr.copy(), marker.indices.copy()
        self.coo_rows, self.coo_cols = rows, cols

    def csc(self, values: np.ndarray) -> sp.csc_matrix:
        return sp.csc_matrix((values, self.indices, self.indptr), shape=self.shape)

    def symmetric(self) -> tuple[sp.csc_matrix, np.ndarray]:
        """The full symmetric pattern of this upper triangle, for solvers that want both halves.

        :return: the full pattern (sorted CSC) and ``order``: its data = this pattern's CSC data[order]
        """
        upper = self.csc(np.arange(1, self.size + 1, dtype=float))
        full = (upper + sp.triu(upper, 1).T).tocsc()
        full.sort_indices()
        return full, full.data.astype(np.int64) - 1


class MpcQP:
    """The planner's QP for a horizon N with R collision rows per step.

    :param horizon: N
    :param rows_per_step: R, collision rows available at each step (the closest rows are kept)
    :param weights: cost weights
    :param backend: "osqp", "casadi" or "qpsolvers:NAME" (see ``available_backends``)
    :param eps_abs: absolute tolerance (OSQP's; mapped to other solvers in ``_qpsolvers_settings``)
    :param eps_rel: relative tolerance (likewise)
    :param max_iter: iteration limit
    """

    def __init__(
        self,
        horizon: int,
        rows_per_step: int,
        weights: CostWeights,
        backend: str = "osqp",
        eps_abs: float = 1e-3,
        eps_rel: float = 1e-3,
        max_iter: int = 4000,
    ):
        check_backend(backend)
        if horizon < 1 or rows_per_step < 0:
            raise ValueError(f"horizon must be >= 1 and rows_per_step >= 0, got {horizon} and {rows_per_step}")
        self.horizon = n = horizon
        self.rows_per_step = r = rows_per_step
        self.weights = weights
        self.backend = backend
        self.settings = dict(eps_abs=eps_abs, eps_rel=eps_rel, max_iter=max_iter)

        # Variable offsets.
        self.x0 = 0
        self.u0 = STATE_SIZE * (n + 1)
        self.sc0 = self.u0 + CONTROL_SIZE * n
        self.num_variables = self.sc0 + n * r
        steps = np.arange(1, n + 1)
        self.state_index = np.arange(self.u0).reshape(n + 1, STATE_SIZE)
        self.control_index = (self.u0 + np.arange(CONTROL_SIZE * n)).reshape(n, CONTROL_SIZE)
        self.collision_slack_index = (self.sc0 + np.arange(n * r)).reshape(n, r)

        # Constraint row offsets.
        self.row_dynamics = STATE_SIZE
        self.row_controls = self.row_dynamics + STATE_SIZE * n
        self.row_speed = self.row_controls + CONTROL_SIZE * n
        self.row_heading = self.row_speed + n
        self.row_road = self.row_heading + n
        self.row_collision = self.row_road + n
        self.num_rows = self.row_collision + n * r

        self._build_patterns(steps)
        self._solver = None
        self._warm: tuple[np.ndarray, tuple[np.ndarray, np.ndarray]] | None = None
        self._keys = (np.zeros(0, np.int64), np.zeros(0, np.int64))

    # -- structure ------------------------------------------------------------------------------

    def _build_patterns(self, steps: np.ndarray) -> None:
        n, r = self.horizon, self.rows_per_step
        xi, ui = self.state_index, self.control_index
        x, y, psi, v = xi[steps, 0], xi[steps, 1], xi[steps, 2], xi[steps, 3]

        hessian = _Pattern((self.num_variables, self.num_variables))
        self.p_xx = hessian.add(x, x)
        self.p_xy = hessian.add(x, y)
        self.p_yy = hessian.add(y, y)
        self.p_psi = hessian.add(psi, psi)
        self.p_v = hessian.add(v, v)
        self.p_uu = hessian.add(ui.ravel(), ui.ravel())
        self.p_rate = hessian.add(ui[:-1].ravel(), ui[1:].ravel())  # (u_{t-1}, u_t), upper triangle
        self.p_col = hessian.add(self.collision_slack_index.ravel(), self.collision_slack_index.ravel())
        hessian.finish()
        self.hessian = hessian

        rows = _Pattern((self.num_rows, self.num_variables))
        self.a_init = rows.add(np.arange(STATE_SIZE), xi[0])
        dyn_rows = self.row_dynamics + np.arange(STATE_SIZE * n).reshape(n, STATE_SIZE)
        self.a_next = rows.add(dyn_rows, xi[1:])
        self.a_jac_x = rows.add(dyn_rows[:, :, None], xi[:-1, None, :])
        self.a_jac_u = rows.add(dyn_rows[:, :, None], ui[:, None, :])
        self.a_controls = rows.add(self.row_controls + np.arange(CONTROL_SIZE * n), ui.ravel())
        self.a_speed = rows.add(self.row_speed + np.arange(n), v)
        self.a_heading = rows.add(self.row_heading + np.arange(n), psi)
        road_rows = self.row_road + np.arange(n)
        self.a_road = rows.add(np.stack([road_rows, road_rows], 1), np.stack([x, y], 1))
        col_rows = self.row_collision + np.arange(n * r).reshape(n, r)
        self.a_col = rows.add(
            np.stack([col_rows, col_rows, col_rows], 2),
            np.stack([np.repeat(x[:, None], r, 1), np.repeat(y[:, None], r, 1), self.collision_slack_index], 2),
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

    # -- values ---------------------------------------------------------------------------------

    def assemble(self, data: StepData, rows: CollisionRows) -> QPProblem:
        """Fill the QP's values for one step.

        :param data: the step's linearisation, references and bounds
        :param rows: the collision rows
        :return: the problem in the fixed layout
        """
        n, r, w = self.horizon, self.rows_per_step, self.weights
        terminal = np.ones(n)
        terminal[-1] = w.terminal
        normal = data.normal

        # Hessian (OSQP's 1/2 z'Pz) and gradient.
        p_values = np.empty(self.hessian.size)
        lateral = 2.0 * w.lateral * terminal
        p_values[self.p_xx] = lateral * normal[:, 0] ** 2
        p_values[self.p_xy] = lateral * normal[:, 0] * normal[:, 1]
        p_values[self.p_yy] = lateral * normal[:, 1] ** 2
        p_values[self.p_psi] = 2.0 * w.heading * terminal
        p_values[self.p_v] = 2.0 * w.speed * terminal
        effort = np.tile([w.acceleration, w.steering], (n, 1))
        curve = w.lateral_acceleration * data.steering_gain**2  # on (delta - delta_path)^2
        effort[:, 1] += curve
        rate = np.array([w.acceleration_rate, w.steering_rate])
        # Each u_t appears in the rate terms with u_{t-1} and u_{t+1} (u_{-1}: last applied control).
        rate_count = np.full((n, 1), 2.0)
        rate_count[-1] = 1.0
        p_values[self.p_uu] = (2.0 * effort + 2.0 * rate * rate_count).ravel()
        p_values[self.p_rate] = np.tile(-2.0 * rate, n - 1)
        # Slacks enter in units of 1/sqrt(weight) (s = s_scaled / sqrt(w), cost s_scaled^2).
        slot, col_normal, col_rhs, col_weight = rows.slot, rows.normal, rows.rhs, rows.weight
        self._keys = (rows.slot, rows.key)
        self.last_input = (data, rows)  # to replay the same QPs elsewhere (solver benchmarks)
        slack_weight = np.ones(n * r)  # unused rows: unit penalty keeps their free slack at zero
        slack_weight[slot] = col_weight
        self.collision_slack_scale = 1.0 / np.sqrt(slack_weight)
        p_values[self.p_col] = 2.0

        q = np.zeros(self.num_variables)
        xi, ui = self.state_index[1:], self.control_index
        q[xi[:, 0]] = lateral * data.lateral * normal[:, 0]
        q[xi[:, 1]] = lateral * data.lateral * normal[:, 1]
        q[xi[:, 2]] = 2.0 * w.heading * terminal * data.heading_error
        q[xi[:, 3]] = 2.0 * w.speed * terminal * data.speed_error
        previous = np.vstack([data.previous_control[None], data.controls[:-1]])
        change = data.controls - previous  # u_bar_t - u_bar_{t-1}
        grad_u = 2.0 * effort * data.controls + 2.0 * rate * change
        grad_u[:, 1] -= 2.0 * curve * data.steering_reference
        grad_u[:-1] -= 2.0 * rate * change[1:]
        q[ui.ravel()] = grad_u.ravel()

        # Constraint matrix.
        a_values = self._a_values.copy()
        a_values[self.a_jac_x] = -data.jac_state.ravel()
        a_values[self.a_jac_u] = -data.jac_control.ravel()
        a_values[self.a_road] = normal.ravel()
        col = np.zeros((n * r, 3))
        col[:, 2] = self.collision_slack_scale
        col[slot, :2] = col_normal
        a_values[self.a_col] = col.ravel()

        lower = np.empty(self.num_rows)
        upper = np.empty(self.num_rows)
        lower[: self.row_dynamics] = upper[: self.row_dynamics] = 0.0
        lower[self.row_dynamics : self.row_controls] = upper[self.row_dynamics : self.row_controls] = data.defect.ravel()
        lower[self.row_controls : self.row_speed] = (data.control_bounds[0] - data.controls).ravel()
        upper[self.row_controls : self.row_speed] = (data.control_bounds[1] - data.controls).ravel()
        lower[self.row_speed : self.row_heading] = data.speed_bounds[0] - data.speed
        upper[self.row_speed : self.row_heading] = data.speed_bounds[1] - data.speed
        lower[self.row_heading : self.row_road] = -data.heading_bound - data.heading_error
        upper[self.row_heading : self.row_road] = data.heading_bound - data.heading_error
        lower[self.row_road : self.row_collision] = data.road_bounds[0] - data.lateral
        upper[self.row_road : self.row_collision] = data.road_bounds[1] - data.lateral
        col_lower = np.full(n * r, -INFINITY)
        col_lower[slot] = col_rhs
        lower[self.row_collision :] = col_lower
        upper[self.row_collision :] = INFINITY

        return QPProblem(
            P=p_values[self.hessian.order], q=q, A=a_values[self.constraints.order], l=lower, u=upper
        )

    def collision_slack(self, dz: np.ndarray) -> np.ndarray:
        """Physical slack [m] of every collision row (N R,) in a solution of the last assembled problem."""
        return dz[self.collision_slack_index.ravel()] * self.collision_slack_scale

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
            solver = {"osqp": _OsqpSolver, "casadi": _CasadiSolver}.get(self.backend, _QpsolversSolver)
            self._solver = solver(self, problem)
        warm = None if self._warm is None else (np.zeros(self.num_variables), self._shift_duals(*self._warm))
        start = time.perf_counter()
        dz, y, status, ok, iterations = self._solver.solve(problem, warm)
        elapsed = time.perf_counter() - start
        ok = ok and bool(np.all(np.isfinite(dz)))
        self._warm = (y, self._keys) if ok else None
        return QPSolution(ok=ok, status=status, dz=dz, y=y, iterations=iterations, solve_time=elapsed)

    def _shift_duals(self, y: np.ndarray, keys: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        """The last solution's multipliers moved one step earlier, to warm-start this step's QP.

        Per-step blocks shift by one step (the last step repeats); a collision row takes the
        multiplier of the row that had the same key one step later.
        """
        n, r = self.horizon, self.rows_per_step
        shifted = np.zeros(self.num_rows)

        def shift(start: int, width: int) -> None:
            block = y[start : start + n * width].reshape(n, width)
            shifted[start : start + n * width] = np.vstack([block[1:], block[-1:]]).ravel()

        shifted[: STATE_SIZE] = y[self.row_dynamics : self.row_dynamics + STATE_SIZE]
        shift(self.row_dynamics, STATE_SIZE)
        shift(self.row_controls, CONTROL_SIZE)
        shift(self.row_speed, 1)
        shift(self.row_heading, 1)
        shift(self.row_road, 1)
        old_slot, old_key = keys
        new_slot, new_key = self._keys
        if len(old_slot) and len(new_slot):
            # Identify rows by (key, step); the old row at step t + 1 becomes the new one at step t.
            old_id = old_key * (n + 2) + old_slot // r - 1
            new_id = new_key * (n + 2) + new_slot // r
            order = np.argsort(old_id)
            position = np.clip(np.searchsorted(old_id[order], new_id), 0, len(order) - 1)
            match = old_id[order][position] == new_id
            values = y[self.row_collision + old_slot[order][position]]
            shifted[self.row_collision + new_slot[match]] = values[match]
        return shifted


class _OsqpSolver:
    """osqp directly: setup once on the pattern, then update values."""

    def __init__(self, qp: MpcQP, problem: QPProblem):
        self.solver = osqp.OSQP()
        # Built from the data arrays directly, so explicit zeros stay in the pattern.
        self.solver.setup(
            qp.hessian.csc(problem.P),
            problem.q,
            qp.constraints.csc(problem.A),
            problem.l,
            problem.u,
            verbose=False,
            warm_starting=True,
            **OSQP_OPTIONS,
            **qp.settings,
        )

    def solve(self, problem: QPProblem, warm):
        self.solver.update(q=problem.q, l=problem.l, u=problem.u, Px=problem.P, Ax=problem.A)
        if warm is not None:
            self.solver.warm_start(x=warm[0], y=warm[1])
        else:
            self.solver.warm_start(x=np.zeros(len(problem.q)), y=np.zeros(len(problem.l)))
        result = self.solver.solve(raise_error=False)
        status = str(result.info.status)
        ok = result.info.status_val in (osqp.SolverStatus.OSQP_SOLVED, osqp.SolverStatus.OSQP_SOLVED_INACCURATE)
        return np.array(result.x), np.array(result.y), status, ok, int(result.info.iter)


class _CasadiSolver:
    """casadi.conic with the osqp plugin: sparsity fixed at construction, values per call."""

    def __init__(self, qp: MpcQP, problem: QPProblem):
        # CasADi wants the full symmetric Hessian: mirror the upper triangle.
        full, self.full_order = qp.hessian.symmetric()
        self.h_sparsity = ca.Sparsity(full.shape[0], full.shape[1], full.indptr.tolist(), full.indices.tolist())
        a = qp.constraints.csc(np.ones(qp.constraints.size))
        self.a_sparsity = ca.Sparsity(a.shape[0], a.shape[1], a.indptr.tolist(), a.indices.tolist())
        options = {
            "osqp": {"verbose": False, "polish": True, "adaptive_rho": True, "adaptive_rho_tolerance": 2.0, **qp.settings},
            "warm_start_primal": True,
            "warm_start_dual": True,
            "error_on_fail": False,
        }
        self.solver = ca.conic("mpc", "osqp", {"h": self.h_sparsity, "a": self.a_sparsity}, options)
        self.n = qp.num_variables
        self.bound = np.full(self.n, INFINITY)

    def solve(self, problem: QPProblem, warm):
        # The CSC data of P upper triangle maps to the full pattern through full_order.
        args = dict(
            h=ca.DM(self.h_sparsity, problem.P[self.full_order]),
            g=problem.q,
            a=ca.DM(self.a_sparsity, problem.A),
            lba=problem.l,
            uba=problem.u,
            lbx=-self.bound,
            ubx=self.bound,
        )
        if warm is not None:
            args.update(x0=warm[0], lam_a0=warm[1])
        result = self.solver(**args)
        stats = self.solver.stats()
        status = str(stats.get("return_status", "unknown"))
        ok = bool(stats.get("success", False)) or status in ("solved", "solved inaccurate")
        iterations = int(stats.get("iter_count", -1)) if "iter_count" in stats else -1
        return np.asarray(result["x"]).ravel(), np.asarray(result["lam_a"]).ravel(), status, ok, iterations


def _qpsolvers_settings(name: str, settings: dict) -> dict:
    """qpsolvers keyword arguments for ``MpcQP``'s eps_abs, eps_rel and max_iter.

    osqp, piqp and proxqp take these names (all three test residuals against eps_abs + eps_rel
    times the problem's norms); osqp also gets the planner's ``OSQP_OPTIONS``. Clarabel has gap
    and (relative) feasibility tolerances instead. DAQP, an active-set method, solves each active
    set exactly and keeps its own tolerances (primal 1e-6); only its iteration limit is set.
    Other solvers keep their defaults.
    """
    if name == "osqp":
        return {**OSQP_OPTIONS, **settings, "raise_error": False}
    if name in ("piqp", "proxqp"):
        return dict(settings)
    if name == "clarabel":
        return {"tol_gap_abs": settings["eps_abs"], "tol_gap_rel": settings["eps_rel"], "tol_feas": settings["eps_rel"],
                "max_iter": settings["max_iter"]}  # fmt: skip
    if name == "daqp":
        return {"iter_limit": settings["max_iter"]}
    return {}


class _RowBlock(NamedTuple):
    """Rows ``sign * A[rows]`` of the constraint pattern, as CSR gathers from A's CSR data."""

    rows: np.ndarray  # source row of each block row
    sign: np.ndarray  # +1: a z <= u (or a z = b), -1: -a z <= -l
    lengths: np.ndarray  # entries per block row
    columns: np.ndarray  # column of each entry
    gather: np.ndarray  # index of each entry in A's CSR data
    entry_sign: np.ndarray  # sign of each entry


class _QpsolversSolver:
    """A qpsolvers solver on ``min 1/2 z'Pz + q'z  s.t.  A_eq z = b, G z <= h``; a fresh setup per call.

    Our rows ``l <= a z <= u`` become: an equality row where l == u, a G row ``a z <= u`` where u is
    finite and a G row ``-a z <= -l`` where l is finite; rows with both bounds infinite are
    dropped. Which kind a row is stays fixed for all rows but the collision rows (l = -inf while
    unused), so the gathers of the others are cached and those of the collision rows built per
    call. Multipliers come back in OSQP's convention (``P z + q + A'y = 0``, y > 0 at an active
    upper bound): y of an equality row, z of its upper minus z of its lower G row otherwise.
    """

    def __init__(self, qp: MpcQP, problem: QPProblem):
        import qpsolvers

        self.qpsolvers = qpsolvers
        self.name = qp.backend[len(QPSOLVERS_PREFIX) :]
        self.dense = self.name not in qpsolvers.sparse_solvers  # daqp: numpy matrices only
        self.settings = _qpsolvers_settings(self.name, qp.settings)
        self.n, self.m = qp.num_variables, qp.num_rows
        self.hessian, self.hessian_order = qp.hessian.symmetric()
        csr = qp.constraints.csc(np.arange(1, qp.constraints.size + 1, dtype=float)).tocsr()
        csr.sort_indices()
        self.a_order = csr.data.astype(np.int64) - 1  # A's CSR data = its CSC data[a_order]
        self.a_indptr, self.a_indices = csr.indptr, csr.indices
        self.fixed_rows = qp.row_collision
        self._fixed: tuple[np.ndarray, tuple[_RowBlock, _RowBlock]] | None = None  # (row kinds, blocks)

    def _block(self, rows: np.ndarray, sign: np.ndarray) -> _RowBlock:
        start = self.a_indptr[rows]
        lengths = self.a_indptr[rows + 1] - start
        first = np.cumsum(lengths) - lengths  # where each row's entries start in the block
        gather = np.repeat(start - first, lengths) + np.arange(lengths.sum())
        return _RowBlock(rows, sign, lengths, self.a_indices[gather], gather, np.repeat(sign, lengths))

    def _split(self, kinds: np.ndarray, offset: int) -> tuple[_RowBlock, _RowBlock]:
        """The equality and the inequality block of rows ``offset + i`` of the given kinds."""
        equal, upper, lower = kinds
        rows = offset + np.arange(kinds.shape[1])
        below = np.concatenate([rows[upper], rows[lower]])
        sign = np.concatenate([np.ones(np.count_nonzero(upper)), -np.ones(np.count_nonzero(lower))])
        return self._block(rows[equal], np.ones(np.count_nonzero(equal))), self._block(below, sign)

    def _blocks(self, problem: QPProblem) -> list[_RowBlock]:
        equal = problem.l == problem.u
        kinds = np.stack([equal, ~equal & np.isfinite(problem.u), ~equal & np.isfinite(problem.l)])
        fixed = kinds[:, : self.fixed_rows]
        if self._fixed is None or not np.array_equal(self._fixed[0], fixed):
            self._fixed = (fixed.copy(), self._split(fixed, 0))
        collision = self._split(kinds[:, self.fixed_rows :], self.fixed_rows)
        return [_RowBlock(*map(np.concatenate, zip(*pair))) for pair in zip(self._fixed[1], collision)]

    def _matrix(self, block: _RowBlock, a_csr: np.ndarray):
        if not len(block.rows):
            return None
        values = a_csr[block.gather] * block.entry_sign
        shape = (len(block.rows), self.n)
        if self.dense:
            matrix = np.zeros(shape)
            matrix[np.repeat(np.arange(shape[0]), block.lengths), block.columns] = values
            return matrix
        return sp.csr_matrix((values, block.columns, np.append(0, np.cumsum(block.lengths))), shape=shape).tocsc()

    def solve(self, problem: QPProblem, warm):
        qpsolvers = self.qpsolvers
        finite = all(np.all(np.isfinite(values)) for values in (problem.P, problem.q, problem.A))
        if not finite or np.isnan(problem.l).any() or np.isnan(problem.u).any():
            # proxqp loops forever on NaN data, daqp reports it solved: never hand it over.
            return np.full(self.n, np.nan), np.zeros(self.m), "not solved (non-finite QP data)", False, -1
        equality, inequality = self._blocks(problem)
        a_csr = problem.A[self.a_order]
        hessian = self.hessian.copy()
        hessian.data = problem.P[self.hessian_order]
        qp_problem = qpsolvers.Problem(
            hessian.toarray() if self.dense else hessian,
            problem.q,
            self._matrix(inequality, a_csr),
            np.where(inequality.sign > 0, problem.u[inequality.rows], -problem.l[inequality.rows]),
            self._matrix(equality, a_csr),
            problem.u[equality.rows],
        )
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # some solvers warn on every unsolved QP; the status says it
                solution = qpsolvers.solve_problem(
                    qp_problem, self.name, initvals=None if warm is None else warm[0], **self.settings
                )
        except qpsolvers.SolverError as error:  # the solver gave up; anything else is a bug here
            return np.full(self.n, np.nan), np.zeros(self.m), f"failed: {error}", False, -1
        info = solution.extras.get("info")
        iterations = int(getattr(info, "iter", -1))  # qpsolvers passes no iteration count for clarabel, daqp
        text = getattr(info, "status", solution.extras.get("status", "qpsolvers passes no status"))
        if not solution.found or solution.x is None:
            return np.full(self.n, np.nan), np.zeros(self.m), f"not solved ({text})", False, iterations
        y = np.zeros(self.m)
        y[equality.rows] = solution.y
        np.add.at(y, inequality.rows, inequality.sign * solution.z)
        return np.asarray(solution.x, dtype=float), y, "solved", True, iterations
