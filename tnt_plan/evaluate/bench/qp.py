"""QP solver benchmark: record the planner's QPs in closed loop, then replay them on every solver.

``qp_benchmark`` drives ``Planner(SixModes())`` through dense 4-lane highway traffic, keeps every
QP the planner assembles, and solves the same QPs, in the same order, with each QP backend of
``planner.qp`` (``tnt-plan bench qp``). Each backend keeps its own warm-start chain, as it would
in the planner, restarted at each new episode. Objectives and constraint violations are computed
here from the returned primal, not taken from the solvers.
"""

from __future__ import annotations

import os
import sys

import numpy as np
from tqdm import tqdm

from planner import Planner, PlannerConfig
from planner.planner import build_qp
from planner.qp import MpcQP
from planner.solvers import QPSOLVERS_PREFIX, QPProblem, available_backends, check_backend
from tnt_plan.evaluate.timing import machine, timing_summary
from tnt_plan.forecast import AgentForecast
from tnt_plan.scene import DT, FUTURE_STEPS

# Solutions violating no row by more than this are feasible: only they set a QP's reference objective.
FEASIBLE = 1e-6
# pip distributions of the qpsolvers solvers whose name differs from the solver's
_DISTRIBUTIONS = {
    "proxqp": "proxsuite", "highs": "highspy", "gurobi": "gurobipy", "hpipm": "hpipm_python", "jaxopt_osqp": "jaxopt",
}  # fmt: skip


class SixModes:
    """Synthetic K = 6 forecasts: they load the QP as a multi-modal predictor would, without one.

    Along each agent's heading: keep speed, accelerate at 1.5 m/s^2, brake at 3 m/s^2 (distance
    clipped at 0), drift one lane (4 m, smoothstep over the horizon) to the left or the right at
    constant speed, stop within the 5 m/s^2 braking distance; p = 0.5, 0.15, 0.15, 0.1, 0.05, 0.05.

    :param horizon: forecast steps
    :param dt: step [s]
    """

    probabilities = np.array([0.5, 0.15, 0.15, 0.1, 0.05, 0.05])

    def __init__(self, horizon: int = FUTURE_STEPS, dt: float = DT):
        self.dt = dt
        self.t = np.arange(1, horizon + 1) * dt

    def predict(self, scene, agent_ids=None) -> dict[int, AgentForecast]:
        t, duration = self.t, self.t[-1]
        ids = scene.agent_ids[scene.agent_ids != scene.ego_id].tolist() if agent_ids is None else list(agent_ids)
        lateral = 4.0 * (3 * (t / duration) ** 2 - 2 * (t / duration) ** 3) * np.array([0, 0, 0, 1, -1, 0])[:, None]
        forecasts = {}
        for agent in ids:
            x, y, vx, vy, heading = scene.current(agent)
            speed, direction = np.hypot(vx, vy), np.array([np.cos(heading), np.sin(heading)])
            along = np.stack([
                speed * t, speed * t + 0.75 * t**2, np.maximum(speed * t - 1.5 * t**2, 0.0),
                speed * t, speed * t, np.minimum(speed * t, speed**2 / 10.0),
            ])  # fmt: skip
            normal = np.array([-direction[1], direction[0]])
            xy = np.array([x, y]) + along[..., None] * direction + lateral[..., None] * normal
            forecasts[agent] = AgentForecast(agent, xy, self.probabilities, self.dt)
        return forecasts


def _machine(solvers) -> dict:
    packages = {"numpy", "scipy", "osqp", "casadi", "qpsolvers"}
    for solver in solvers:
        if solver.startswith(QPSOLVERS_PREFIX):
            name = solver[len(QPSOLVERS_PREFIX) :]
            packages.add(_DISTRIBUTIONS.get(name, name))
    return machine(packages)


def record_qps(steps: int, seeds, config: PlannerConfig, progress: bool = True) -> dict:
    """Closed-loop highway episodes under ``Planner(SixModes())``, keeping every QP the planner assembles.

    :param steps: closed-loop steps in all, split evenly over the seeds (an episode that ends
        early gives fewer)
    :param seeds: one episode per seed: ``make_env("highway", seed, lanes_count=4, vehicles_density=2.0)``
    :param config: the planner's configuration
    :param progress: show a progress bar
    :return: {"inputs": [(episode, StepData, CollisionRows)], "plans": [Plan], "episode_steps": [int]}
    """
    from tnt_plan.highway import Driver, drive_seeds

    planner = Planner(SixModes(config.horizon, config.dt), config)
    inputs, plans, episode_steps, step_inputs = [], [], [0] * len(seeds), []
    assemble = planner.qp.assemble

    def recording(data, rows, **tree):  # the single plan's QP: tree is its empty branch_weights, shared_steps
        step_inputs.append((data, rows))
        return assemble(data, rows, **tree)

    planner.qp.assemble = recording  # this instance only: one entry per QP the planner builds
    with tqdm(total=steps, desc="closed loop", disable=not progress) as bar:
        for episode in drive_seeds(Driver(planner), "highway", seeds, steps, lanes_count=4, vehicles_density=2.0):
            inputs.extend((episode, data, rows) for data, rows in step_inputs)
            step_inputs.clear()
            plans.append(planner.last_plan)
            episode_steps[episode] += 1
            bar.update()
    return {"inputs": inputs, "plans": plans, "episode_steps": episode_steps}


def _objective_and_violation(qp: MpcQP, problem: QPProblem, dz: np.ndarray) -> tuple[float, float]:
    """``1/2 dz'P dz + q'dz`` with the full symmetric P, and ``max(l - A dz, A dz - u, 0)``."""
    full, order = qp.hessian.symmetric()
    full.data = problem.P[order]
    objective = 0.5 * float(dz @ (full @ dz)) + float(problem.q @ dz)
    row = qp.constraints.csc(problem.A) @ dz
    violation = float(np.max(np.maximum(np.maximum(problem.l - row, row - problem.u), 0.0)))
    return objective, violation


def _replay(inputs, solvers, config: PlannerConfig, progress: bool):
    """Every solver on every recorded QP, in order, with its own warm-start chain (reset at each new episode): times,
    iterations, whether solved, objectives and violations (solvers x QPs)."""
    objectives = np.full((len(solvers), len(inputs)), np.nan)
    violations = np.full((len(solvers), len(inputs)), np.nan)
    times = np.zeros((len(solvers), len(inputs)))
    iterations = np.full((len(solvers), len(inputs)), -1)
    solved = np.zeros((len(solvers), len(inputs)), dtype=bool)
    with tqdm(total=len(solvers) * len(inputs), desc="replay", disable=not progress) as bar:
        for i, solver in enumerate(solvers):
            bar.set_postfix_str(solver)
            qp = build_qp(config, solver)
            episode = None
            for j, (episode_now, data, rows) in enumerate(inputs):
                if episode_now != episode:
                    qp.reset()  # as planner.reset() at a new episode
                    episode = episode_now
                problem = qp.assemble(data, rows)
                result = qp.solve(problem)
                times[i, j], iterations[i, j], solved[i, j] = result.solve_time, result.iterations, result.ok
                if result.ok:
                    objectives[i, j], violations[i, j] = _objective_and_violation(qp, problem, result.dz)
                bar.update()
    return times, iterations, solved, objectives, violations


def _per_solver(solvers, times, iterations, solved, objectives, violations) -> tuple[dict, np.ndarray]:
    """Each solver's figures, and the reference objective of each QP (inf where no solver solved it feasibly).

    The reference is the lowest objective among feasible solutions. A solution that violates rows can go below it (a
    negative gap); a QP no solver solved feasibly has no gap.
    """
    best = np.min(np.where(solved & (violations <= FEASIBLE), objectives, np.inf), axis=0)
    with np.errstate(invalid="ignore"):  # inf - inf where no reference: masked right here
        gap = np.where(np.isfinite(best), (objectives - best) / np.maximum(np.abs(best), 1.0), np.nan)
    per_solver = {}
    for i, solver in enumerate(solvers):
        known = iterations[i][iterations[i] >= 0]
        ok = solved[i]
        gaps = gap[i][ok & np.isfinite(gap[i])]
        per_solver[solver] = {
            "median_ms": float(np.median(times[i]) * 1e3),
            "p99_ms": float(np.percentile(times[i], 99) * 1e3),
            "iterations_median": float(np.median(known)) if len(known) else None,
            "iterations_max": int(known.max()) if len(known) else None,
            "failures": int(np.count_nonzero(~ok)),
            "gap_median": float(np.median(gaps)) if len(gaps) else None,
            "gap_max": float(np.max(gaps)) if len(gaps) else None,
            "max_violation": float(np.max(violations[i][ok])) if ok.any() else None,
            "times_ms": [round(float(t) * 1e3, 4) for t in times[i]],  # per QP, in order (``tnt-plan plot qp``)
        }
    return per_solver, best


def qp_benchmark(steps: int = 300, seeds=(1, 2), solvers=None, progress: bool = True, command: str | None = None) -> dict:
    """Record the QPs of closed-loop planning steps, then time every QP backend on the same QPs.

    :param steps: closed-loop steps in all (split over the seeds); one QP each
    :param seeds: highway-env seeds, one episode each
    :param solvers: QP backends (``planner.qp.available_backends()`` names); None: all available
    :param progress: show progress bars
    :param command: the command line to record in the result (default: this call)
    :return: machine, recording statistics and per-solver results (see ``format_qp_table``);
        times in ms; ``gap`` is relative, ``(f - f_best) / max(|f_best|, 1)``, against the lowest
        objective of a feasible solution of that QP (see ``FEASIBLE``)
    """
    call = f"qp_benchmark(steps={steps}, seeds={tuple(seeds)}, solvers={solvers})"
    solvers = list(available_backends() if solvers is None else solvers)
    if not solvers:
        raise ValueError("qp_benchmark needs at least one solver")
    seeds = list(seeds)
    if steps < 1 or not seeds:
        raise ValueError(f"qp_benchmark needs steps >= 1 and at least one seed, got {steps} and {seeds}")
    config = PlannerConfig()
    for solver in solvers:
        check_backend(solver)  # an unknown solver fails now, not after the recording
    load_before = os.getloadavg()
    recorded = record_qps(steps, seeds, config, progress)
    inputs, plans = recorded["inputs"], recorded["plans"]
    if not inputs:
        raise ValueError("the closed loop assembled no QP")

    times, iterations, solved, objectives, violations = _replay(inputs, solvers, config, progress)
    per_solver, best = _per_solver(solvers, times, iterations, solved, objectives, violations)
    qp = build_qp(config, "osqp")
    return {
        "command": command or f"{sys.executable} -c 'from tnt_plan.evaluate.bench.qp import qp_benchmark; {call}'",
        "machine": _machine(solvers),
        "load_average_before": list(load_before),
        "load_average_after": list(os.getloadavg()),
        "seeds": seeds,
        "episode_steps": recorded["episode_steps"],
        "qps": len(inputs),
        "qp_size": {"variables": qp.num_variables, "rows": qp.num_rows, "hessian_nnz": qp.hessian.size,
                    "constraint_nnz": qp.constraints.size},  # fmt: skip
        "forecast_modes_median": float(np.median([sum(f.num_modes for f in p.forecasts.values()) for p in plans])),
        "recording_fallbacks": int(sum(p.fallback for p in plans)),
        "plan_ms": timing_summary([p.solve_time for p in plans]),
        "plan_qp_ms": timing_summary([p.qp_time for p in plans]),
        "gap": (
            "relative: (f - f_best) / max(|f_best|, 1), f = 1/2 dz'P dz + q'dz of the returned dz, f_best the "
            f"lowest f of the solutions of that QP that violate no row by more than {FEASIBLE:g} (negative: "
            "below it by violating rows)"
        ),
        "qps_without_reference": int(np.count_nonzero(~np.isfinite(best))),
        "violation": "max over solved QPs of max(l - A dz, A dz - u, 0), from the returned dz",
        "solvers": per_solver,
    }


def _label(solver: str) -> str:
    labels = {"osqp": "`osqp` (osqp package, warm-started)", "casadi": "`casadi` (casadi.conic osqp, warm-started)"}
    return labels.get(solver, f"`{solver}`")


def format_qp_table(result: dict) -> str:
    """The benchmark as markdown: a header line, one table row per solver, and the plan() times.

    :param result: what ``qp_benchmark`` returned
    :return: markdown text
    """

    def number(value, digits=2, scientific=False):
        if value is None:
            return "n/a"
        return f"{value:.1e}" if scientific else f"{value:.{digits}f}"

    machine = result["machine"]
    size = result["qp_size"]
    lines = [
        f"{result['qps']} QPs ({size['variables']} variables, {size['rows']} rows) from closed-loop steps "
        f"{' + '.join(map(str, result['episode_steps']))} (seeds {', '.join(map(str, result['seeds']))}), "
        f"median {result['forecast_modes_median']:.0f} forecast modes per step. "
        f"Machine: {machine['cpu_model'] or machine['processor']}, {machine['cpu_count']} CPUs, load average "
        f"{result['load_average_before'][0]:.2f} before / {result['load_average_after'][0]:.2f} after.",
        "",
        "| solver | median [ms] | p99 [ms] | iterations median / max | failures | objective gap median / max | max violation |",
        "|---|---|---|---|---|---|---|",
    ]
    for solver, row in result["solvers"].items():
        iterations = "n/a" if row["iterations_median"] is None else f"{row['iterations_median']:.0f} / {row['iterations_max']}"
        lines.append(
            f"| {_label(solver)} | {number(row['median_ms'])} | {number(row['p99_ms'])} | {iterations} | {row['failures']} "
            f"| {number(row['gap_median'], scientific=True)} / {number(row['gap_max'], scientific=True)} "
            f"| {number(row['max_violation'], scientific=True)} |"
        )
    plan, solve = result["plan_ms"], result["plan_qp_ms"]
    lines += [
        "",
        f"`plan()` without prediction while recording (default backend): median {plan['median_ms']:.2f} ms, "
        f"p95 {plan['p95_ms']:.2f} ms, p99 {plan['p99_ms']:.2f} ms; of which the solver call: median {solve['median_ms']:.2f} ms, "
        f"p95 {solve['p95_ms']:.2f} ms, p99 {solve['p99_ms']:.2f} ms; {result['recording_fallbacks']} fallbacks.",
        "",
        f"Objective gap: {result['gap']}. Violation: {result['violation']}.",
        "",
        "Versions: " + ", ".join(f"{name} {version}" for name, version in result["machine"]["versions"].items()) + ".",
    ]
    return "\n".join(lines) + "\n"
