"""The Planner facade: receding-horizon MPC with probability-weighted collision constraints.

One control step (``plan``):

1. forecast the other agents (the predictor, given the ego's last plan shifted to now as
   ``Scene.ego_plan``: ``PlannerConfig.condition_forecasts``) and keep each agent's likeliest modes;
2. choose the lane to follow (current / beside, by cost with hysteresis; along the route at
   junctions) and build its reference path (``planner.lane_choice``);
3. linearise the bicycle model along the previous solution shifted by one step (real-time
   iteration), rolled out from the measured state;
4. build the collision half-planes at that linearisation point, fill the QP and solve it;
5. if planning fails, brake in lane while tracking the lane centre (``fallback``).

Where errors go (docs/design.md, "Two kinds of failure"): input that breaks a contract raises
``ValueError`` at once (a scene that is not a Scene or has NaN states, a scene dt other than the
planner's, no usable lane, forecasts that do not fit the plan, agents not in the scene). A
well-formed scene that cannot be planned (no lane in the ego's direction, a failed QP, a
non-finite solution) raises ``PlanningError`` inside the planner, and ``plan`` returns a fallback
Plan with ``fallback=True`` and the reason in ``status``; with ``strict=True`` it raises instead.
Anything else is a bug and raises.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from planner.config import PlannerConfig
from planner.constraints import CollisionConstraints, collision_constraints, rank_within_step
from planner.errors import PlanningError
from planner.forecasting import agents_to_forecast, check_forecasts_reach, predict_or_fall_back, reused_forecasts
from planner.lane_choice import LaneChoice, LaneSelector
from planner.lanes import LaneGraph, ReferencePath
from planner.model import CONTROL_SIZE, BicycleModel
from planner.modes import ForecastModes, stack_modes, validate_forecasts
from planner.qp import CollisionRows, MpcQP
from planner.solvers import QPSolution
from planner.route import RouteEdge, admissible_lanes
from planner.step_data import curve_speeds, step_data
from planner.timing import continues
from planner.tracker import track
from planner.tree import ScenarioTree, branch_references, grow_tree, risk_weights, row_shares, violation_cost
from tnt_plan.forecast import AgentForecast, ConstantVelocity
from tnt_plan.scene import Scene

# Row bookkeeping.
ROW_KEY_MODES = 1024  # a row's key is agent_id * this + mode: modes per agent it tells apart


def build_qp(config: PlannerConfig, backend: str | None = None, branches: int = 1) -> MpcQP:
    """The QP a ``Planner(config=config)`` solves for ``branches`` plans, on ``backend`` (default ``config.solver.backend``)."""
    solver = config.solver if backend is None else replace(config.solver, backend=backend)
    return MpcQP(horizon=config.horizon, rows_per_step=config.collision.rows_per_step, weights=config.weights, solver=solver,
                 branches=branches)  # fmt: skip


@dataclass
class Plan:
    """One planning step's result.

    :param trajectory: (N+1, 4) [x, y, heading, speed] predicted by the model under ``controls``;
        row 0 is the current state
    :param controls: (N, 2) [acceleration m/s^2, steering rad], physical units; row 0 is applied now (highway-env's
        ``env.step`` takes [-1, 1]: ``tnt_plan.highway.continuous_action`` maps a control to it)
    :param forecasts: the validated forecasts the plan was made against
    :param constraints: the collision rows in the QP, ``active`` and ``slack`` filled in
    :param fallback: True when the QP failed and the controls brake in lane instead
    :param status: the solver's status ("solved", ...) or "fallback: <why>"
    :param solve_time: planning time without prediction: lane choice, linearisation, constraints,
        QP assembly and solve [s]
    :param qp_time: the solver call alone [s]
    :param prediction_time: the predictor call, with the shifted plan it is given [s] (0 when forecasts were given)
    :param iterations: solver iterations
    :param lane_id: the lane followed at the ego's position
    :param lane_costs: the lane choice's candidate costs {lane id: m/s-equivalent}
    :param path: the reference path followed (None when a fallback found no lane)
    :param prediction_fault: why the planner's predictor was replaced by its fallback predictor this
        step ("" when it was not): "<exception type>: <message>" when it raised or returned forecasts
        that do not fit, "missing: ..." when agents went unforecast, "late: ..." past the budget
    :param dropped_mass: {agent id: forecast probability mass pruned}
    :param tree: the scenario tree this step (``PlannerConfig.max_branches`` > 1 and an agent
        branched): every branch's plan and probability. ``trajectory`` and ``controls`` are then the
        likeliest branch's, and every branch shares their first ``tree.shared_steps`` controls;
        ``constraints.branch`` tells each row's branch; a row's weight in the QP is its ``weight``
        times its share (``planner.tree.row_shares``)
    :param junction: the go / yield decision at the junction ahead ("go", "yield"; "" where nothing crosses)
    :param speed_allowed: the speed the lane choice allowed this step [m/s] (NaN in a fallback)
    """

    trajectory: np.ndarray
    controls: np.ndarray
    forecasts: dict[int, AgentForecast]
    constraints: CollisionConstraints
    fallback: bool
    status: str
    solve_time: float
    qp_time: float = 0.0
    prediction_time: float = 0.0
    iterations: int = 0
    lane_id: str = ""
    lane_costs: dict[str, float] = field(default_factory=dict)
    path: ReferencePath | None = None
    prediction_fault: str = ""
    dropped_mass: dict[int, float] = field(default_factory=dict)
    tree: ScenarioTree | None = None
    junction: str = ""
    speed_allowed: float = np.nan

    @property
    def reference(self) -> np.ndarray | None:
        """(N+1, 2) the reference lane's centre at the trajectory's projections (computed when asked)."""
        if self.path is None:
            return None
        s_plan, _ = self.path.project(self.trajectory[:, :2])
        return self.path.sample(s_plan)[0]


class Planner:
    """Receding-horizon MPC: ``plan(scene)``; ``tnt_plan.highway.Driver(planner).act(env)`` drives highway-env with it.

    :param predictor: any object with ``predict(scene, agent_ids=None) -> {id: AgentForecast}``
    :param config: planner parameters
    :param strict: raise ``PlanningError`` instead of falling back (for tests: a fallback there hides a failure)
    :param fallback_predictor: forecasts the step when ``predictor`` fails mid-episode (raises,
        returns forecasts that do not fit the scene or the plan, or answers later than
        ``PlannerConfig.prediction_budget``); default constant velocity
    """

    def __init__(self, predictor, config: PlannerConfig | None = None, *, strict: bool = False, fallback_predictor=None):
        for name, candidate in (("predictor", predictor), ("fallback_predictor", fallback_predictor)):
            if candidate is not None and not callable(getattr(candidate, "predict", None)):
                raise ValueError(f"{name} must have a predict(scene) method, got {type(candidate).__name__}")
        if predictor is None:
            raise ValueError("predictor must have a predict(scene) method, got NoneType")
        self.predictor = predictor
        self.config = config = config or PlannerConfig()
        if not isinstance(config, PlannerConfig):
            raise ValueError(f"config must be a PlannerConfig, got {type(config).__name__}")
        self.strict = bool(strict)
        for name, candidate in (("predictor", predictor), ("fallback_predictor", fallback_predictor)):
            check_forecasts_reach(name, candidate, config)
        self.fallback_predictor = fallback_predictor or ConstantVelocity(config.horizon, config.dt)
        self.model = BicycleModel(dt=config.dt, substeps=config.substeps, horizon=config.horizon)
        self.qp = build_qp(config)
        self.qps = {1: self.qp}  # the QP per number of branches (planner.tree)
        self.lanes = LaneSelector(config.lanes, desired_speed=config.desired_speed, horizon=config.horizon, dt=config.dt,
                                  vehicle_length=self.model.length, junction=config.junction,
                                  curve_speed=functools.partial(curve_speeds, config))  # fmt: skip
        self.reset()

    def reset(self) -> None:
        """Start a new episode: forget the warm start and the lane memory."""
        for qp in self.qps.values():
            qp.reset()
        self._last_branches = 1
        self.lanes.reset()
        self._previous: tuple[float, np.ndarray] | None = None  # (time, controls) of the last plan
        self._last_control = np.zeros(CONTROL_SIZE)
        self._graph: LaneGraph | None = None
        self._predicted: tuple[float, dict[int, AgentForecast]] | None = None  # (time, forecasts) the predictor last made
        self.last_plan: Plan | None = None

    def route_through(
        self, edges: Sequence[tuple[str, str]], ends: dict[tuple[str, str], list[tuple[np.ndarray, np.ndarray]]]
    ) -> list[RouteEdge]:
        """The route as ``plan`` takes it, from a road's route edges and their lanes' ends.

        A simulator adapter (``tnt_plan.highway.Driver``) reads these off its road network.

        :param edges: route edges (from, to) in driving order
        :param ends: {(from, to): [(start point, end point) of lane 0, lane 1, ...]}
        """
        return admissible_lanes(edges, ends)

    # -- planning -----------------------------------------------------------------------------

    def plan(
        self, scene: Scene, forecasts: Mapping[int, AgentForecast] | None = None, route: Sequence[RouteEdge] | None = None
    ) -> Plan:
        """Plan from a scene.

        :param scene: the scene now (its ``ego_id`` is the vehicle planned for)
        :param forecasts: the other agents' forecasts; None asks the predictor
        :param route: the ego's route (``route_through``; ``tnt_plan.highway.Driver`` builds it from
            the env); None follows lanes straight on
        :return: the plan, also kept as ``last_plan`` (a fallback plan when planning fails; see the
            module docstring)
        """
        config = self.config
        if not isinstance(scene, Scene):
            raise ValueError(f"scene must be a Scene, got {type(scene).__name__}")
        if abs(scene.dt - config.dt) > 1e-9:
            raise ValueError(f"scene dt {scene.dt} does not match the planner's dt {config.dt}")
        ego = scene.current(scene.ego_id)
        if not np.all(np.isfinite(ego)):
            raise ValueError(f"ego state contains NaN or infinite values: {ego}")
        graph = self._lane_graph(scene)
        heading = float(ego[4])
        state = np.array([ego[0], ego[1], heading, ego[2] * np.cos(heading) + ego[3] * np.sin(heading)])
        prediction_time, fault = 0.0, ""
        if forecasts is None:
            start = time.perf_counter()
            # The ego's intent, once: the predictor may be told it, and the reach rule reads it.
            wanted = config.condition_forecasts or config.reach_acceleration is not None
            intended = self._shifted_plan(scene.time, state) if wanted else None
            forecasts, fault = self._forecast(self._conditioned(scene, intended), ego, intended)
            prediction_time = time.perf_counter() - start
        else:  # the caller's own forecasts: bad ones are its error
            forecasts = validate_forecasts(forecasts, scene, horizon=config.horizon, dt=config.dt)

        start = time.perf_counter()
        collision = config.collision
        modes = stack_modes(scene, forecasts, config.horizon, epsilon=collision.mode_epsilon, min_probability=collision.min_probability,
                            min_travel=collision.min_travel)  # fmt: skip
        ego_size = scene.size[scene.index_of(scene.ego_id)]
        try:
            choice = self.lanes.choose(graph, state, modes, route, scene.time)
            plan = self._solve(scene, state, ego_size, modes, graph, choice, forecasts)
        except PlanningError as failure:
            if self.strict:
                raise
            plan = self._fallback(state, graph, route, scene.time, forecasts, f"fallback: {failure}", failure.solution)
        plan.solve_time = time.perf_counter() - start
        plan.prediction_time = prediction_time
        plan.prediction_fault = fault
        plan.dropped_mass = modes.dropped_mass
        # The next step is linearised at this plan shifted; after a tree, at its most cautious branch,
        # the one nearest to a single plan that answers every mode (the likeliest may be the boldest).
        self._previous = (scene.time, plan.controls if plan.tree is None else plan.tree.controls[plan.tree.cautious])
        self._last_control = plan.controls[0].copy()
        self.last_plan = plan
        return plan

    def _conditioned(self, scene: Scene, intended: np.ndarray | None) -> Scene:
        """The scene the predictors are asked about: with ``ego_plan`` the ego's intended positions (``_shifted_plan``),
        where ``PlannerConfig.condition_forecasts`` asks for it and the caller gave none (the caller's is kept)."""
        if not self.config.condition_forecasts or scene.ego_plan is not None or intended is None:
            return scene
        return replace(scene, ego_plan=intended)

    def _shifted_plan(self, time_now: float, state: np.ndarray) -> np.ndarray | None:
        """(N, 2) the x, y the ego intends to be at ``time_now`` + dt, + 2 dt, ...: the last plan shifted to now.

        The shifted plan is the controls the next linearisation starts from (the last plan's; after a tree, its most
        cautious branch's), rolled out from ``state``, the ego now, since the ego may have left the plan; where the
        shift leaves the last steps uncovered, the plan's last step's displacement goes on (constant velocity).
        None without a plan within the horizon (the first step, after ``reset``, or a stale one).
        """
        if self._previous is None:
            return None
        n, dt = self.config.horizon, self.config.dt
        elapsed = int(round((time_now - self._previous[0]) / dt))
        if not 0 <= elapsed < n:  # a plan from the future is another episode's; one N steps old has nothing left ahead
            return None
        left = n - elapsed
        # rollout takes N controls; the states past the plan's end are replaced by the constant-velocity tail below
        controls = np.vstack([self._previous[1][elapsed:], np.zeros((elapsed, CONTROL_SIZE))])
        positions = self.model.rollout(state, controls)[: left + 1, :2]
        tail = positions[-1] + np.arange(1, elapsed + 1)[:, None] * (positions[-1] - positions[-2])
        intended = np.vstack([positions[1:], tail])
        return intended if np.all(np.isfinite(intended)) else None  # a diverged rollout says nothing of the ego's intent

    def _forecast(self, scene: Scene, ego: np.ndarray, intended: np.ndarray | None) -> tuple[dict[int, AgentForecast], str]:
        """The forecasts of the agents to forecast, and the fault that brought in the fallback predictor ("" if none);
        ``planner.forecasting`` has the rules. Both predictors get the same scene (``_conditioned``)."""
        near = agents_to_forecast(scene, ego, intended, self.config)
        junction = self.last_plan is not None and bool(self.last_plan.junction)
        reused = reused_forecasts(self._predicted, scene.time, near, self.config, junction)
        if reused is not None:
            return reused, ""
        self._predicted = None
        forecasts, fault = predict_or_fall_back(self.predictor, self.fallback_predictor, scene, near, self.config, self.strict)
        if not fault:
            self._predicted = (scene.time, forecasts)
        return forecasts, fault

    def _lane_graph(self, scene: Scene) -> LaneGraph:
        """The scene's lane graph, kept from the last step while the lanes stay the same."""
        if self._graph is None or not self._graph.same_lanes(scene.lanes):
            self._graph = LaneGraph(scene.lanes, self.config.lane_graph)
        return self._graph

    def _solve(self, scene: Scene, state, ego_size, modes: ForecastModes, graph: LaneGraph, choice: LaneChoice, forecasts) -> Plan:
        """One QP around the linearisation point (one plan, or every branch of the scenario tree);
        raises ``PlanningError`` when it gives no usable plan."""
        config = self.config
        controls, nominal, rows = self._linearisation_point(scene.time, state, ego_size, modes, choice)
        tree = grow_tree(modes, choice, nominal, ego_size, rows.mode_clearance, max_branches=config.max_branches, settings=config.tree,
                         follower_angle=config.collision.follower_angle)  # fmt: skip
        speed, stop = (choice.speed, choice.stop) if tree is None else branch_references(tree, choice)
        data = step_data(self.model, config, graph, choice.path, speed, state, ego_size, controls, nominal, self._last_control, stop)
        qp, rows, slot, problem = self._assemble(data, tree, rows, nominal, ego_size)
        solution = self.solve_qp(qp, problem)
        if not solution.ok:
            raise PlanningError(f"QP {solution.status}", solution)
        new_controls, chosen = self._solution_controls(controls, solution.dz, qp, tree)
        trajectories = np.stack([self.model.rollout(state, c) for c in new_controls])
        if not np.all(np.isfinite(trajectories)):
            raise PlanningError("non-finite trajectory", solution)
        if tree is not None:
            tree.trajectories, tree.controls = trajectories, new_controls
        self._mark_active(rows, slot, qp, problem, solution, nominal)
        return Plan(
            trajectory=trajectories[chosen],
            controls=new_controls[chosen],
            forecasts=dict(forecasts),
            constraints=rows,
            fallback=False,
            status=solution.status,
            solve_time=0.0,
            qp_time=solution.solve_time,
            iterations=solution.iterations,
            lane_id=choice.lane_id,
            lane_costs=choice.costs,
            path=choice.path,
            tree=tree,
            junction=choice.junction.action if choice.junction is not None else "",
            speed_allowed=choice.speed,
        )

    def _assemble(self, data, tree: ScenarioTree | None, rows: CollisionConstraints, nominal: np.ndarray, ego_size):
        """The QP of one plan or of the tree's branches, filled with this step's data and collision rows: the QP,
        the rows placed in it (a tree's: every branch's, built at ``nominal``), their slots and the problem."""
        if tree is None:
            qp = self._qp_for(1)
            rows, slot = self._place_rows(rows)
            weight = rows.weight
        else:
            qp = self._qp_for(tree.count)
            rows, slot, weight = self._branch_rows(tree, nominal, ego_size)
        # The QP is in deviations from the linearisation point: n . (p_bar + dp) >= b becomes n . dp >= b - n . p_bar.
        points = nominal[rows.step, :2]
        rhs = rows.offset - np.einsum("ci,ci->c", rows.normal, points)
        problem = qp.assemble(
            data, CollisionRows(slot, rows.normal, rhs, weight, rows.agent_id * ROW_KEY_MODES + rows.mode),
            branch_weights=None if tree is None else tree.weight, shared_steps=None if tree is None else tree.shared_steps,
        )  # fmt: skip
        return qp, rows, slot, problem

    def _solution_controls(self, controls: np.ndarray, dz: np.ndarray, qp: MpcQP, tree: ScenarioTree | None) -> tuple[np.ndarray, int]:
        """(B, N, 2) every plan's controls: the linearisation point's plus the QP's step, clipped to the control
        bounds (which the solver meets only to its tolerance); and the plan reported, the tree's likeliest branch."""
        config = self.config
        new_controls = controls[None] + dz[qp.branch_control_index]  # (B, N, 2)
        new_controls[..., 0] = np.clip(new_controls[..., 0], config.min_acceleration, config.max_acceleration)
        new_controls[..., 1] = np.clip(new_controls[..., 1], -config.max_steering, config.max_steering)
        if tree is None:
            return new_controls, 0
        # OSQP meets the shared rows to its tolerance; the prefix is then made one to the bit.
        chosen = tree.likeliest
        tree.prefix_gap = float(np.abs(new_controls[:, : tree.shared_steps] - new_controls[chosen, : tree.shared_steps]).max())
        new_controls[:, : tree.shared_steps] = new_controls[chosen, : tree.shared_steps]
        return new_controls, chosen

    def _mark_active(self, rows: CollisionConstraints, slot: np.ndarray, qp: MpcQP, problem, solution: QPSolution, nominal: np.ndarray) -> None:
        """Fill in each row's slack and whether it binds at the solution: a multiplier above
        ``CollisionSettings.active_multiplier``, or less room than ``active_residual`` at the QP's own positions."""
        settings = self.config.collision
        dz = solution.dz
        qp_positions = nominal[None, :, :2] + dz[qp.branch_state_index[..., :2]]  # (B, N+1, 2)
        rows.slack = qp.collision_slack(dz, problem)[slot]
        residual = np.einsum("ci,ci->c", rows.normal, qp_positions[rows.branch, rows.step]) + rows.slack - rows.offset
        multiplier = solution.y[qp.row_collision + slot]
        rows.active = (np.abs(multiplier) > settings.active_multiplier) | (residual < settings.active_residual)

    def _branch_rows(self, tree: ScenarioTree, nominal: np.ndarray, ego_size) -> tuple[CollisionConstraints, np.ndarray, np.ndarray]:
        """Every branch's collision rows as one set, their slots (branch b's from b N R) and their
        weights in the QP; sets the branches' cost weights (``tree.weight``) on the way."""
        config = self.config
        per_branch = [self._collision_rows(nominal, ego_size, modes) for modes in tree.branch_modes]
        tree.weight = risk_weights(tree.probability, [violation_cost(r, config.collision.margin) for r in per_branch], config.tree.risk)
        placed = [self._place_rows(r) for r in per_branch]
        for branch, (r, _) in enumerate(placed):
            r.branch[:] = branch
        rows = CollisionConstraints.union([r for r, _ in placed])
        block = config.horizon * config.collision.rows_per_step
        slot = np.concatenate([s + branch * block for branch, (_, s) in enumerate(placed)])
        return rows, slot, rows.weight * row_shares(tree, rows)

    def solve_qp(self, qp: MpcQP, problem) -> QPSolution:
        """Solve one step's QP: the one place the planner calls a solver (a fault injector wraps it)."""
        return qp.solve(problem)

    def _qp_for(self, branches: int) -> MpcQP:
        """The QP of a tree of ``branches`` plans (1: ``self.qp``), built on first use.

        Each size keeps its own solver and warm start; a QP not used at the last step forgets its
        warm start, since its multipliers belong to an older step.
        """
        qp = self.qps.get(branches)
        if qp is None:
            qp = self.qps[branches] = build_qp(self.config, branches=branches)
        if branches != self._last_branches:
            qp.reset()
        self._last_branches = branches
        return qp

    def _linearisation_point(self, time_now: float, state, ego_size, modes: ForecastModes, choice: LaneChoice):
        """Controls, their rollout and the collision rows built there.

        The last plan shifted by one step, unless the lane now wants the ego slower while that
        plan holds its speed (its rows would be linearised passing in front: start from slowing
        down), or it runs through a likely mode (an aborted lane change, a car that cut in: a
        half-plane built inside it can point the wrong way), where the alternative that stays
        clearest of the likely modes is taken.
        """
        n, dt = self.config.horizon, self.config.dt
        path, speed = choice.path, choice.speed
        shifted = self._previous is not None and continues(time_now, self._previous[0], 1.5 * dt)  # the next step, to rounding
        controls = np.vstack([self._previous[1][1:], self._previous[1][-1:]]) if shifted else self._track(state, path, speed)
        nominal = self.model.rollout(state, controls)
        later = min(n, int(round(self.config.holding_time / dt)))
        slowing = speed < state[3] - self.config.slowing and nominal[later, 3] > state[3] - self.config.holding
        if slowing:
            controls = self._track(state, path, speed)
            nominal = self.model.rollout(state, controls)
        rows = self._collision_rows(nominal, ego_size, modes)

        def worst(rows: CollisionConstraints) -> float:
            return rows.clearance[rows.hard].min(initial=np.inf)

        if np.any(rows.hard & (rows.clearance < 0.0)):
            alternatives = [] if slowing else [self._track(state, path, speed)]
            for alternative in alternatives + [self._track(state, path, 0.0, braking=True)]:
                alternative_nominal = self.model.rollout(state, alternative)
                alternative_rows = self._collision_rows(alternative_nominal, ego_size, modes)
                if worst(alternative_rows) > worst(rows):
                    controls, nominal, rows = alternative, alternative_nominal, alternative_rows
        return controls, nominal, rows

    def _collision_rows(self, nominal: np.ndarray, ego_size, modes: ForecastModes) -> CollisionConstraints:
        return collision_constraints(nominal[:, :2], nominal[:, 2], ego_size, modes, settings=self.config.collision)

    def _place_rows(self, rows: CollisionConstraints) -> tuple[CollisionConstraints, np.ndarray]:
        """The rows that fit the QP (the closest ``rows_per_step`` per step) and their slots."""
        per_step = self.config.collision.rows_per_step
        rank = rank_within_step(rows.step)
        fits = rank < per_step
        overflow = int(np.count_nonzero(~fits))
        rows = rows.subset(fits)
        rows.overflow = overflow
        return rows, (rows.step - 1) * per_step + rank[fits]

    def _track(self, state: np.ndarray, path: ReferencePath | None, speed: float, braking: bool = False) -> np.ndarray:
        c = self.config
        return track(self.model, state, path, speed, horizon=c.horizon, comfort_acceleration=c.comfort_acceleration,
                     max_steering=c.max_steering, braking=c.min_acceleration if braking else None, settings=c.tracker)  # fmt: skip

    def _fallback(self, state, graph: LaneGraph, route, time_now: float, forecasts, status: str, solution=None) -> Plan:
        """Brake in the lane the ego is in while tracking its centre (straight ahead if there is no lane)."""
        path = None
        lane = graph.locate(state[:2], float(state[2]))
        if lane is not None:
            ahead = max(float(state[3]) * self.config.horizon * self.config.dt, 0.0) + self.config.lanes.path_ahead
            path = graph.path(lane, state[:2], ahead, self.config.lanes.path_behind, route)
            self.lanes.remember(path, time_now)  # keep this lane next step
        controls = self._track(state, path, 0.0, braking=True)
        trajectory = self.model.rollout(state, controls)
        for qp in self.qps.values():
            qp.reset()
        return Plan(
            trajectory=trajectory,
            controls=controls,
            forecasts=dict(forecasts),
            constraints=CollisionConstraints.empty(),
            fallback=True,
            status=status,
            solve_time=0.0,
            qp_time=solution.solve_time if solution is not None else 0.0,
            iterations=solution.iterations if solution is not None else 0,
            lane_id=path.lane_ids[0] if path is not None and path.lane_ids else "",
            path=path,
        )
