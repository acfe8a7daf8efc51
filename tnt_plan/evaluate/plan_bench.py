"""``plan()`` latency: a hand-built scene of agents x modes, and a closed loop, against the raw OSQP solve of the same QPs.

Two measurements, each in one run:

- **scene**: a straight 4-lane road, the ego at 25 m/s and ``agents`` vehicles within 50 m of it,
  each with ``modes`` forecast modes (keep lane at three speeds, change left, change right,
  brake). Everything moves at constant velocity, and ``plan`` is called once per 0.1 s step, so the
  warm start works as in a closed loop. The forecasts are given: no predictor runs.
- **closed loop**: highway-env (the scoreboard's highway), the MPC with constant-velocity
  forecasts; ``plan`` time without the prediction (``Plan.prediction_time`` taken out).

For both, every QP the planner assembled is solved again with the osqp package alone: set up once
on the first, then ``update`` and ``solve`` per QP, cold-started, timing the ``solve`` call only. That
is the floor the rest of ``plan`` (lane choice, linearisation, constraints, assembly) adds to.
"""

from __future__ import annotations

import os
import platform
import time

import numpy as np
import osqp

from planner import Planner, PlannerConfig
from planner.solvers import OSQP_OPTIONS
from tnt_plan.forecast import AgentForecast
from tnt_plan.scene import DT, HISTORY_STEPS, Lane, Scene

# Each agent's modes: (speed change [m/s], lateral move [m] over 2 s), with their probabilities.
MODES = ((0.0, 0.0), (-2.0, 0.0), (2.0, 0.0), (0.0, 4.0), (0.0, -4.0), (-4.0, 0.0))
MODE_PROBABILITIES = (0.4, 0.2, 0.15, 0.1, 0.1, 0.05)


class _Given:
    """No predictor: the benchmark passes the forecasts to ``plan``."""

    def predict(self, scene, agent_ids=None):
        raise AssertionError("the benchmark passes its forecasts to plan()")


def hand_built_scenes(agents: int = 10, modes: int = 6, steps: int = 60, seed: int = 0) -> list[tuple[Scene, dict]]:
    """``steps`` consecutive (scene, forecasts) of the straight 4-lane road (see the module docstring)."""
    if not 1 <= modes <= len(MODES):
        raise ValueError(f"modes must be in 1..{len(MODES)}, got {modes}")
    if agents < 0 or steps < 1:
        raise ValueError(f"agents must be >= 0 and steps >= 1, got {agents} and {steps}")
    rng = np.random.default_rng(seed)
    x = np.arange(-200.0, 800.0)
    lanes = [Lane(f"a:b:{i}", np.stack([x, np.full_like(x, 4.0 * i)], axis=1), 4.0, 30.0) for i in range(4)]
    starts = [(0.0, 4.0, 25.0)] + [(float(rng.uniform(-40, 50)), 4.0 * int(rng.integers(0, 4)), float(rng.uniform(18, 28))) for _ in range(agents)]
    probabilities = np.array(MODE_PROBABILITIES[:modes]) / sum(MODE_PROBABILITIES[:modes])
    horizon = PlannerConfig().horizon
    t = np.arange(1, horizon + 1) * DT
    blend = np.clip(t / 2.0, 0.0, 1.0)
    blend = 3 * blend**2 - 2 * blend**3
    result = []
    for step in range(steps):
        history = np.zeros((len(starts), HISTORY_STEPS + 1, 5))
        for row, (x0, y0, v) in enumerate(starts):
            past = (np.arange(HISTORY_STEPS + 1) - HISTORY_STEPS + step) * DT
            history[row, :, 0], history[row, :, 1], history[row, :, 2] = x0 + v * past, y0, v
        ids = np.arange(len(starts))
        scene = Scene(step * DT, DT, ids, 0, history, np.ones(history.shape[:2], bool), np.tile([5.0, 2.0], (len(ids), 1)), lanes)
        forecasts = {}
        for agent in ids[1:]:
            x0, y0, vx, _, _ = history[agent, -1]
            paths = [np.stack([x0 + (vx + dv) * t, y0 + dy * blend], axis=1) for dv, dy in MODES[:modes]]
            forecasts[int(agent)] = AgentForecast(int(agent), np.array(paths), probabilities, DT)
        result.append((scene, forecasts))
    return result


def _recording(planner: Planner) -> list:
    """Keep every QP ``planner`` assembles (this instance only)."""
    problems = []
    assemble = planner.qp.assemble

    def recorded(data, rows, **tree):  # the single plan's QP: tree is its empty branch_weights, shared_steps
        problem = assemble(data, rows, **tree)
        problems.append(problem)
        return problem

    planner.qp.assemble = recorded
    return problems


def raw_osqp_times(planner: Planner, problems: list) -> np.ndarray:
    """The osqp package's ``solve`` alone on each QP [s]: set up once, ``update`` per QP (not timed), cold start."""
    qp, settings = planner.qp, planner.config.solver
    solver = osqp.OSQP()
    first = problems[0]
    solver.setup(qp.hessian.csc(first.P), first.q, qp.constraints.csc(first.A), first.l, first.u, verbose=False, warm_starting=False,
                 eps_abs=settings.eps_abs, eps_rel=settings.eps_rel, max_iter=settings.max_iter, **OSQP_OPTIONS)  # fmt: skip
    times = []
    for problem in problems:
        solver.update(q=problem.q, l=problem.l, u=problem.u, Px=problem.P, Ax=problem.A)
        start = time.perf_counter()
        solver.solve(raise_error=False)
        times.append(time.perf_counter() - start)
    return np.array(times)


def _summary(seconds) -> dict:
    ms = np.asarray(seconds) * 1000
    return {"median_ms": float(np.median(ms)), "p95_ms": float(np.percentile(ms, 95)), "count": int(len(ms))}


def plan_latency(
    agents: int = 10, modes: int = 6, steps: int = 200, warmup: int = 5, closed_loop_steps: int = 200, branches: tuple[int, ...] = ()
) -> dict:
    """Both measurements of the module docstring; times in ms.

    :param branches: also time the scenario tree with these ``max_branches`` on the same scenes, each
        step's calls in turns with the single plan's (``result["tree"]``)
    """
    planner = Planner(_Given(), strict=True)
    trees = {b: Planner(_Given(), PlannerConfig(max_branches=b), strict=True) for b in branches if b > 1}
    scenes = hand_built_scenes(agents, modes, steps + warmup)
    for scene, forecasts in scenes[:warmup]:
        for each in (planner, *trees.values()):
            each.plan(scene, forecasts)
    for each in (planner, *trees.values()):
        each.reset()
    problems = _recording(planner)
    wall, qp_time, rows = [], [], []
    tree_wall = {b: [] for b in trees}
    tree_steps = dict.fromkeys(trees, 0)

    def plan_trees(step: int, scene, forecasts) -> None:
        for b, tree in trees.items():
            start = time.perf_counter()
            tree_steps[b] += tree.plan(scene, forecasts).tree is not None and step >= warmup
            tree_wall[b].append(time.perf_counter() - start)

    for step, (scene, forecasts) in enumerate(scenes):
        if step % 2:  # take turns going first: neither always runs on a warmer cache
            plan_trees(step, scene, forecasts)
        start = time.perf_counter()
        plan = planner.plan(scene, forecasts)
        wall.append(time.perf_counter() - start)
        qp_time.append(plan.qp_time)
        rows.append(plan.constraints.count)
        if not step % 2:
            plan_trees(step, scene, forecasts)
    keep = slice(warmup, None)
    result = {
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
        "load_average_before": list(os.getloadavg()),
        "scene": {
            "agents": agents, "modes": modes, "steps": steps, "collision_rows_median": float(np.median(rows[keep])),
            "plan": _summary(wall[keep]), "qp_solve_in_plan": _summary(qp_time[keep]),
            "raw_osqp_solve": _summary(raw_osqp_times(planner, problems)[keep]),
        },  # fmt: skip
    }
    if trees:
        result["tree"] = {str(b): {"plan": _summary(tree_wall[b][keep]), "tree_steps": tree_steps[b]} for b in trees}
    if closed_loop_steps:
        result["closed_loop"] = closed_loop_latency(closed_loop_steps)
    result["load_average_after"] = list(os.getloadavg())
    return result


def closed_loop_latency(steps: int = 200, seeds=(1000, 1001)) -> dict:
    """``plan`` without prediction in the scoreboard's highway with constant-velocity forecasts."""
    from tnt_plan.evaluate.baselines import ConstantVelocity
    from tnt_plan.evaluate.closed_loop import OBSERVATION, SCENARIO_CONFIG
    from tnt_plan.highway import Driver, drive_seeds

    planner = Planner(ConstantVelocity(), strict=True)
    problems = _recording(planner)
    plan_call = planner.plan
    wall = []

    def timed(*args, **kwargs):
        start = time.perf_counter()
        plan = plan_call(*args, **kwargs)
        wall.append(time.perf_counter() - start - plan.prediction_time)
        return plan

    planner.plan = timed
    for _ in drive_seeds(Driver(planner), "highway", seeds, steps, observation=OBSERVATION, **SCENARIO_CONFIG["highway"]):
        pass
    return {"seeds": list(seeds), "plan_without_prediction": _summary(wall), "raw_osqp_solve": _summary(raw_osqp_times(planner, problems))}
