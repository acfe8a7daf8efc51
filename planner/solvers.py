"""QP backends behind ``MpcQP``: one problem layout, several solvers.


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

``tnt-plan bench qp`` (``tnt_plan/evaluate/bench/qp.py``) replays recorded closed-loop QPs on all
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import NamedTuple, Protocol

import casadi as ca
import numpy as np
import osqp
import scipy.sparse as sp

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



@dataclass
class QPProblem:
    """One step's numbers in the fixed layout: P (upper triangle) and A as CSC data arrays.

    ``slack_scale`` (N R,) turns the collision rows' scaled slack variables into metres.
    """

    P: np.ndarray
    q: np.ndarray
    A: np.ndarray
    l: np.ndarray  # noqa: E741 - OSQP's name
    u: np.ndarray
    slack_scale: np.ndarray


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


class Pattern:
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



class QPLayout(Protocol):
    """What a solver reads of the QP's fixed layout (``MpcQP`` is one)."""

    backend: str
    settings: dict  # eps_abs, eps_rel, max_iter
    hessian: Pattern  # upper triangle of P
    constraints: Pattern  # A
    num_variables: int
    num_rows: int
    row_collision: int  # first collision row: the rows before it keep their kind from step to step


def make_solver(layout: QPLayout, problem: QPProblem):
    """The backend's solver for ``layout``, set up on ``problem`` (its ``solve(problem, warm)``
    returns dz, y, status, ok, iterations)."""
    solver = {"osqp": _OsqpSolver, "casadi": _CasadiSolver}.get(layout.backend, _QpsolversSolver)
    return solver(layout, problem)


class _OsqpSolver:
    """osqp directly: setup once on the pattern, then update values."""

    def __init__(self, qp: QPLayout, problem: QPProblem):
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

    def __init__(self, qp: QPLayout, problem: QPProblem):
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

    def __init__(self, qp: QPLayout, problem: QPProblem):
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
