"""``plan()`` latency: a hand-built scene of agents x modes, and a closed loop, against the raw OSQP solve of the same QPs.

Three measurements, each in one run:

- **busy**: ``BusyRoad``, a closed loop on the model with cars ahead, beside and behind the ego in
  every lane, some slower than it, planned warm (as in a closed loop) and cold (as at an episode's
  first step, where the tracker builds the linearisation point); ``plan`` against its own QP solve.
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
import time

import numpy as np
import osqp

from planner import Planner, PlannerConfig
from planner.solvers import OSQP_OPTIONS
from tnt_plan.evaluate.timing import machine_summary, timing_summary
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


class BusyRoad:
    """A closed loop on the model: the ego drives its own plans on a 4-lane road among cars in every lane.

    Every lane holds a car ahead of the ego, one beside it and one behind it (the ego's own lane
    has no car beside it), at ``SPEEDS`` around the ego's 25 m/s, the car ahead in the ego's lane
    the slowest: the lane choice weighs changes, the speed allowance slows the ego, and the
    linearisation point is re-tracked. Each car moves at constant velocity and is forecast with
    ``MODES``; a car that falls more than ``WINDOW[0]`` m behind the ego or gets ``WINDOW[1]`` m
    ahead of it is replaced by a new car (a new id) at the other end of the window, in its lane,
    so the traffic around the ego stays as dense for as long as the benchmark runs. The ego's
    state advances by the planner's model under each plan's first control.

    :param seed: the cars' offsets and speeds
    :param ego_lane: the ego's lane (0..3)
    """

    LANES = 4
    WIDTH = 4.0  # m
    SLOTS = ((30.0, 45.0), (-4.0, 6.0), (-30.0, -15.0))  # ahead, beside, behind: longitudinal offsets from the ego [m]
    SPEEDS = (23.0, 27.0)  # m/s, the other cars' speeds ...
    SLOW_AHEAD = 20.0  # ... and the car ahead in the ego's lane
    WINDOW = (-60.0, 80.0)  # m around the ego where cars stay

    def __init__(self, seed: int = 0, ego_lane: int = 1, modes: int = 6):
        if not 1 <= modes <= len(MODES):
            raise ValueError(f"modes must be in 1..{len(MODES)}, got {modes}")
        self.rng = np.random.default_rng(seed)
        self.modes = modes
        x = np.arange(-100.0, 1000.0)  # a recorded highway's lanes are sampled 800 m or so around the ego
        self.lanes = [Lane(f"a:b:{i}", np.stack([x, np.full_like(x, self.WIDTH * i)], axis=1), self.WIDTH, 30.0) for i in range(self.LANES)]
        self.time = 0.0
        self.ego = np.array([0.0, self.WIDTH * ego_lane, 0.0, 25.0])  # x, y, heading, speed
        self.ego_history = [self.ego.copy()] * (HISTORY_STEPS + 1)
        self.next_id = 1
        # Per car: [id, x at time 0, y, speed]
        cars = []
        for lane in range(self.LANES):
            for slot, (low, high) in enumerate(self.SLOTS):
                if lane == ego_lane and slot == 1:
                    continue
                speed = self.SLOW_AHEAD if lane == ego_lane and slot == 0 else float(self.rng.uniform(*self.SPEEDS))
                cars.append(self._car(float(self.rng.uniform(low, high)), lane, speed))
        self.cars = np.array(cars)

    def _car(self, x_now: float, lane: int, speed: float) -> list[float]:
        car = [float(self.next_id), x_now - speed * self.time, self.WIDTH * lane, speed]
        self.next_id += 1
        return car

    def scene(self) -> tuple[Scene, dict]:
        """The scene now and the cars' forecasts."""
        past = (np.arange(HISTORY_STEPS + 1) - HISTORY_STEPS) * DT + self.time
        history = np.zeros((1 + len(self.cars), HISTORY_STEPS + 1, 5))
        ego = np.array(self.ego_history[-(HISTORY_STEPS + 1) :])
        history[0, :, 0], history[0, :, 1] = ego[:, 0], ego[:, 1]
        history[0, :, 2], history[0, :, 3], history[0, :, 4] = ego[:, 3] * np.cos(ego[:, 2]), ego[:, 3] * np.sin(ego[:, 2]), ego[:, 2]
        history[1:, :, 0] = self.cars[:, 1, None] + self.cars[:, 3, None] * past
        history[1:, :, 1], history[1:, :, 2] = self.cars[:, 2, None], self.cars[:, 3, None]
        ids = np.concatenate([[0], self.cars[:, 0]]).astype(int)
        scene = Scene(self.time, DT, ids, 0, history, np.ones(history.shape[:2], bool), np.tile([5.0, 2.0], (len(ids), 1)), self.lanes)
        horizon = PlannerConfig().horizon
        t = np.arange(1, horizon + 1) * DT
        blend = np.clip(t / 2.0, 0.0, 1.0)
        blend = 3 * blend**2 - 2 * blend**3
        probabilities = np.array(MODE_PROBABILITIES[: self.modes]) / sum(MODE_PROBABILITIES[: self.modes])
        forecasts = {}
        for row, agent in enumerate(ids[1:], start=1):
            x0, y0, vx = history[row, -1, :3]
            paths = [np.stack([x0 + (vx + dv) * t, y0 + dy * blend], axis=1) for dv, dy in MODES[: self.modes]]
            forecasts[int(agent)] = AgentForecast(int(agent), np.array(paths), probabilities, DT)
        return scene, forecasts

    def advance(self, model, control: np.ndarray) -> None:
        """Move on one step: the ego under ``control`` on ``model``, the cars at their speeds, and cars out of the window replaced."""
        self.ego = np.asarray(model.step(self.ego, control), dtype=float).reshape(4)
        self.ego_history.append(self.ego.copy())
        self.time = round(self.time + DT, 9)
        low, high = self.WINDOW
        for row, (_, x0, y, speed) in enumerate(self.cars):
            relative = x0 + speed * self.time - self.ego[0]
            if relative < low or relative > high:  # a new car at the other end of the window, in the same lane
                x_new = self.ego[0] + (high - 5.0 if relative < low else low + 5.0)
                self.cars[row] = self._car(x_new, int(round(y / self.WIDTH)), speed)


def busy_road_latency(steps: int = 200, warmup: int = 5, seed: int = 0, modes: int = 6) -> dict:
    """``plan`` on ``BusyRoad``, per step: wall time, its QP's solve time (``Plan.qp_time``) and their ratio.

    ``warm``: the closed loop itself, each plan shifted from the last (the tracker runs only where the
    lane slows the ego or a hard row is violated). ``cold``: the same scenes, each planned by a
    planner just reset, as at an episode's first step: the pure-pursuit tracker builds every
    linearisation point, and the QP starts without a warm start.
    """
    planner, cold = Planner(_Given(), strict=True), Planner(_Given(), strict=True)
    road = BusyRoad(seed=seed, modes=modes)
    times = {"warm": ([], []), "cold": ([], [])}
    rows, lanes = [], []
    for step in range(steps + warmup):
        scene, forecasts = road.scene()
        start = time.perf_counter()
        plan = planner.plan(scene, forecasts)
        elapsed = time.perf_counter() - start
        cold.reset()
        start = time.perf_counter()
        cold_plan = cold.plan(scene, forecasts)
        cold_elapsed = time.perf_counter() - start
        road.advance(planner.model, plan.controls[0])
        if step >= warmup:
            for name, (wall, qp), this, taken in (("warm", times["warm"], plan, elapsed), ("cold", times["cold"], cold_plan, cold_elapsed)):
                wall.append(taken)
                qp.append(this.qp_time)
            rows.append(plan.constraints.count)
            lanes.append(plan.lane_id)
    result = {"agents": len(road.cars), "modes": modes, "steps": steps, "collision_rows_median": float(np.median(rows)),
              "lane_changes": int(sum(a != b for a, b in zip(lanes, lanes[1:])))}  # fmt: skip
    for name, (wall, qp) in times.items():
        wall, qp = np.array(wall), np.array(qp)
        result[name] = {"plan": timing_summary(wall), "qp_solve_in_plan": timing_summary(qp), "plan_over_qp": float(np.median(wall / np.maximum(qp, 1e-9)))}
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
        "machine": machine_summary(),
        "load_average_before": list(os.getloadavg()),
        "scene": {
            "agents": agents, "modes": modes, "steps": steps, "collision_rows_median": float(np.median(rows[keep])),
            "plan": timing_summary(wall[keep]), "qp_solve_in_plan": timing_summary(qp_time[keep]),
            "raw_osqp_solve": timing_summary(raw_osqp_times(planner, problems)[keep]),
        },  # fmt: skip
    }
    result["busy"] = busy_road_latency(steps, warmup)
    if trees:
        result["tree"] = {str(b): {"plan": timing_summary(tree_wall[b][keep]), "tree_steps": tree_steps[b]} for b in trees}
    if closed_loop_steps:
        result["closed_loop"] = closed_loop_latency(closed_loop_steps)
    result["load_average_after"] = list(os.getloadavg())
    return result


def closed_loop_latency(steps: int = 200, seeds=(1000, 1001)) -> dict:
    """``plan`` without prediction in the scoreboard's highway with constant-velocity forecasts."""
    from tnt_plan.forecast import ConstantVelocity
    from tnt_plan.evaluate.loop.closed_loop import OBSERVATION
    from tnt_plan.highway import Driver, drive_seeds, find_scenario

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
    for _ in drive_seeds(Driver(planner), "highway", seeds, steps, observation=OBSERVATION, **find_scenario("highway").closed_loop):
        pass
    return {"seeds": list(seeds), "plan_without_prediction": timing_summary(wall), "raw_osqp_solve": timing_summary(raw_osqp_times(planner, problems))}


def format_plan_latency(result: dict) -> str:
    """``plan_latency``'s result as the lines ``tnt-plan bench plan`` prints."""
    scene = result["scene"]
    lines = [f"plan() on {result['machine']} (load {result['load_average_before'][0]:.2f}):",
             f"  {scene['agents']} agents x {scene['modes']} modes, {scene['collision_rows_median']:.0f} collision rows: plan median "
             f"{scene['plan']['median_ms']:.2f} ms (p95 {scene['plan']['p95_ms']:.2f}); its QP solve {scene['qp_solve_in_plan']['median_ms']:.2f} ms;"
             f" raw OSQP solve of the same QPs {scene['raw_osqp_solve']['median_ms']:.2f} ms"]  # fmt: skip
    if "closed_loop" in result:
        loop = result["closed_loop"]
        lines.append(f"  closed loop (highway, cv forecasts, {loop['plan_without_prediction']['count']} steps): plan without prediction median "
                     f"{loop['plan_without_prediction']['median_ms']:.2f} ms (p95 {loop['plan_without_prediction']['p95_ms']:.2f});"
                     f" raw OSQP solve {loop['raw_osqp_solve']['median_ms']:.2f} ms")  # fmt: skip
    busy = result["busy"]
    for name, label in (("warm", "shifted from the last plan"), ("cold", "each from a reset planner: the tracker runs")):
        cell = busy[name]
        lines.append(f"  busy road ({busy['agents']} cars x {busy['modes']} modes in every lane, {busy['collision_rows_median']:.0f} rows), {label}: "
                     f"plan median {cell['plan']['median_ms']:.2f} ms (p95 {cell['plan']['p95_ms']:.2f}); its QP solve "
                     f"{cell['qp_solve_in_plan']['median_ms']:.2f} ms; plan / QP median {cell['plan_over_qp']:.1f}x")  # fmt: skip
    for b, tree in result.get("tree", {}).items():
        lines.append(f"  the same scene with PlannerConfig(max_branches={b}): plan median {tree['plan']['median_ms']:.2f} ms "
                     f"(p95 {tree['plan']['p95_ms']:.2f}), a tree at {tree['tree_steps']} of {tree['plan']['count']} steps")  # fmt: skip
    return "\n".join(lines)
