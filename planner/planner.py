"""The Planner facade: receding-horizon MPC with probability-weighted collision constraints.

One control step (``plan``):

1. forecast the other agents (the predictor) and keep each agent's likeliest modes;
2. choose the lane to follow (current / beside, by cost with hysteresis; along the route at
   junctions) and build its reference path;
3. linearise the bicycle model along the previous solution shifted by one step (real-time
   iteration), rolled out from the measured state;
4. build the collision half-planes at that linearisation point, fill the QP and solve it;
5. if the QP fails, brake in lane while tracking the lane centre (``fallback``).

Where errors go: input that breaks a contract raises ``ValueError`` at once (a scene that is not a
Scene or has NaN states, a scene dt other than the planner's, no usable lane, forecasts with NaN,
wrong shapes, probabilities not summing to 1, a dt or horizon mismatch, agents not in the scene;
a predictor that returns such forecasts is a bug to surface, not to drive around). Everything
that can go wrong while planning a well-formed scene (no lane in the ego's direction, an
infeasible or failed QP, any numerical trouble) returns a fallback Plan with ``fallback=True``
and the reason in ``status``; ``plan`` then never raises.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from planner.constraints import (
    CollisionConstraints,
    ForecastModes,
    collision_constraints,
    rank_within_step,
    stack_modes,
    validate_forecasts,
)
from planner.model import CONTROL_SIZE, BicycleModel
from planner.qp import CollisionRows, CostWeights, MpcQP, StepData, check_backend
from planner.reference import LaneGraph, LaneSelector, ReferencePath, RouteEdge, admissible_lanes
from tnt_plan.forecast import AgentForecast
from tnt_plan.scene import Scene


class _SolveFailed(Exception):
    """The QP gave no usable solution; the planner falls back."""

    def __init__(self, reason: str, solution=None):
        super().__init__(reason)
        self.solution = solution


@dataclass(frozen=True)
class PlannerConfig:
    """Planner parameters (SI units). Defaults match highway-env's vehicles and ContinuousAction.

    :param horizon: N, planning steps
    :param forecast_range: only agents this close to the ego are forecast and constrained [m]; at 3 s
        and highway-env's speed differences, farther ones cannot reach the ego's plan
    :param dt: step [s]; scenes and forecasts must use the same
    :param substeps: Euler steps of the model per step (the env's simulation / policy frequency)
    :param desired_speed: speed wanted where the lane's speed limit and traffic allow [m/s]
    :param max_speed: upper speed bound (highway-env's Vehicle.MAX_SPEED) [m/s]
    :param min_acceleration: braking bound (``tnt_plan.highway.make_env``'s ego: -6, as hard as
        highway-env's own drivers brake) [m/s^2]
    :param max_acceleration: acceleration bound (highway-env: 5) [m/s^2]
    :param max_steering: steering bound (highway-env: pi/4) [rad]
    :param max_lateral_acceleration: steering is bounded so that v^2 / R stays below this: about
        0.8 g, the tyre-road friction limit on dry asphalt (highway-env itself has none) [m/s^2]
    :param curve_acceleration: lateral acceleration allowed in curves; lowers the speed reference [m/s^2]
    :param comfort_acceleration: rate at which the speed reference moves towards the speed the lane
        allows [m/s^2]; harder braking comes from the collision constraints
    :param max_heading_error: bound on the heading error against the lane direction (relaxed to
        the current error when that is larger) [rad]
    :param weights: QP cost weights
    :param margin: clearance kept between the ego's and an agent's rectangles [m]
    :param gate: collision rows are built only where the rectangles are closer than this at the
        linearisation point [m]
    :param rows_per_step: R, the most collision rows per step (closest first)
    :param merge_angle: an agent's rows at one step with normals within this bin [rad] merge into
        the tightest, carrying their summed probability (0: no merging)
    :param follower_factor: weight factor (and never hard) for agents that start behind the ego
        heading its way: the ego does not swerve for traffic closing in from behind
    :param mode_epsilon: each agent's least likely modes are dropped while at most this mass goes
    :param min_probability: modes at or below this probability are always dropped (p = 0 never counts)
    :param hard_probability: modes at least this likely get hard rows
    :param soft_weight: weight on a soft row's squared slack per unit probability [1/m^2]
    :param hard_weight: weight on a hard row's squared slack [1/m^2]
    :param change_cost: a lane change must gain more than this [m/s]
    :param route_cost: cost per lane change still needed to follow the route [m/s]
    :param dead_end_cost: cost of a lane that ends ahead with no successor [m/s]
    :param dead_end_distance: lane ends within this distance count as dead ends [m]
    :param dwell_time: minimum time between lane changes [s]
    :param headway: time gap kept to the car ahead and needed behind for a lane change [s]
    :param min_gap: bumper gap kept at standstill [m]
    :param check_probability: modes at least this likely must leave the gap for a lane change free
    :param qp_backend: QP solver: "osqp" (the osqp package with warm starts, measured fastest),
        "casadi" (casadi.conic osqp) or "qpsolvers:NAME" for an installed qpsolvers solver (see
        ``planner.qp.available_backends``)
    :param eps_abs: QP absolute tolerance (OSQP's; see planner/qp.py for the other solvers)
    :param eps_rel: QP relative tolerance
    :param max_iter: QP iteration limit
    """

    horizon: int = 30
    dt: float = 0.1
    forecast_range: float = 60.0
    substeps: int = 1
    desired_speed: float = 30.0
    max_speed: float = 40.0
    min_acceleration: float = -6.0
    max_acceleration: float = 5.0
    max_steering: float = np.pi / 4
    max_lateral_acceleration: float = 8.0
    curve_acceleration: float = 4.0
    comfort_acceleration: float = 2.0
    max_heading_error: float = 0.6
    weights: CostWeights = field(default_factory=CostWeights)
    margin: float = 0.3
    gate: float = 8.0
    rows_per_step: int = 12
    merge_angle: float = np.deg2rad(15.0)
    follower_factor: float = 0.1
    mode_epsilon: float = 0.2
    min_probability: float = 0.0
    hard_probability: float = 0.5
    soft_weight: float = 50.0
    hard_weight: float = 1.0e3
    change_cost: float = 2.0
    route_cost: float = 30.0
    dead_end_cost: float = 10.0
    dead_end_distance: float = 60.0
    dwell_time: float = 2.0
    headway: float = 1.0
    min_gap: float = 2.0
    check_probability: float = 0.1
    qp_backend: str = "osqp"
    eps_abs: float = 1e-3
    eps_rel: float = 1e-3
    max_iter: int = 4000

    def __post_init__(self) -> None:
        positive = ("dt", "forecast_range", "desired_speed", "max_speed", "max_acceleration", "max_steering", "max_lateral_acceleration", "curve_acceleration",
                    "comfort_acceleration", "max_heading_error", "gate", "soft_weight", "hard_weight", "headway",
                    "eps_abs", "eps_rel")  # fmt: skip
        for name in positive:
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"PlannerConfig.{name} must be positive and finite, got {value}")
        for name in ("horizon", "substeps", "max_iter"):
            if int(getattr(self, name)) != getattr(self, name) or getattr(self, name) < 1:
                raise ValueError(f"PlannerConfig.{name} must be a positive integer, got {getattr(self, name)}")
        if self.rows_per_step < 0 or int(self.rows_per_step) != self.rows_per_step:
            raise ValueError(f"PlannerConfig.rows_per_step must be a non-negative integer, got {self.rows_per_step}")
        if not (np.isfinite(self.min_acceleration) and self.min_acceleration < 0):
            raise ValueError(f"PlannerConfig.min_acceleration must be negative, got {self.min_acceleration}")
        if not 0 <= self.mode_epsilon < 1:
            raise ValueError(f"PlannerConfig.mode_epsilon must be in [0, 1), got {self.mode_epsilon}")
        for name in ("min_probability", "hard_probability", "check_probability"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"PlannerConfig.{name} must be in [0, 1], got {getattr(self, name)}")
        try:
            check_backend(self.qp_backend)
        except ValueError as error:
            raise ValueError(f"PlannerConfig.qp_backend: {error}") from None
        for name in ("margin", "change_cost", "route_cost", "dead_end_cost", "dead_end_distance", "dwell_time", "min_gap"):
            if not np.isfinite(getattr(self, name)) or getattr(self, name) < 0:
                raise ValueError(f"PlannerConfig.{name} must be non-negative and finite, got {getattr(self, name)}")


def build_qp(config: PlannerConfig, backend: str | None = None) -> MpcQP:
    """The QP a ``Planner(config=config)`` solves, on ``backend`` (default ``config.qp_backend``)."""
    return MpcQP(
        config.horizon, config.rows_per_step, config.weights, backend or config.qp_backend,
        config.eps_abs, config.eps_rel, config.max_iter,
    )  # fmt: skip


@dataclass
class Plan:
    """One planning step's result.

    :param trajectory: (N+1, 4) [x, y, heading, speed] predicted by the model under ``controls``;
        row 0 is the current state
    :param controls: (N, 2) [acceleration m/s^2, steering rad]; row 0 is applied now
    :param forecasts: the validated forecasts the plan was made against
    :param constraints: the collision rows in the QP, ``active`` and ``slack`` filled in
    :param fallback: True when the QP failed and the controls brake in lane instead
    :param status: the solver's status ("solved", ...) or "fallback: <why>"
    :param solve_time: planning time without prediction: lane choice, linearisation, constraints,
        QP assembly and solve [s]
    :param qp_time: the solver call alone [s]
    :param prediction_time: the predictor call [s] (0 when forecasts were given)
    :param iterations: solver iterations
    :param lane_id: the lane followed at the ego's position
    :param lane_costs: the lane choice's candidate costs {lane id: m/s-equivalent}
    :param reference: (N+1, 2) reference-lane centre at the trajectory's projections
    :param dropped_mass: {agent id: forecast probability mass pruned}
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
    reference: np.ndarray | None = None
    dropped_mass: dict[int, float] = field(default_factory=dict)


class Planner:
    """Receding-horizon MPC: ``plan(scene)``; ``tnt_plan.highway.Driver(planner).act(env)`` drives highway-env with it.

    :param predictor: any object with ``predict(scene, agent_ids=None) -> {id: AgentForecast}``
    :param config: planner parameters
    """

    def __init__(self, predictor, config: PlannerConfig | None = None):
        if not callable(getattr(predictor, "predict", None)):
            raise ValueError(f"predictor must have a predict(scene) method, got {type(predictor).__name__}")
        self.predictor = predictor
        self.config = config = config or PlannerConfig()
        if not isinstance(config, PlannerConfig):
            raise ValueError(f"config must be a PlannerConfig, got {type(config).__name__}")
        self.model = BicycleModel(dt=config.dt, substeps=config.substeps, horizon=config.horizon)
        self.qp = build_qp(config)
        self.lanes = LaneSelector(config, vehicle_length=self.model.length)
        self.reset()

    def reset(self) -> None:
        """Start a new episode: forget the warm start and the lane memory."""
        self.qp.reset()
        self.lanes.reset()
        self._previous: tuple[float, np.ndarray] | None = None  # (time, controls) of the last plan
        self._last_control = np.zeros(CONTROL_SIZE)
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
        :return: the plan, also kept as ``last_plan`` (a fallback plan when the QP fails; see the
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
        graph = LaneGraph(scene.lanes)
        prediction_time = 0.0
        if forecasts is None:
            start = time.perf_counter()
            distance = np.linalg.norm(scene.history[:, -1, :2] - ego[:2], axis=1)
            near = [int(a) for a, d in zip(scene.agent_ids, distance) if a != scene.ego_id and d <= config.forecast_range]
            forecasts = self.predictor.predict(scene, near)
            prediction_time = time.perf_counter() - start
        forecasts = validate_forecasts(forecasts, scene, config.horizon, config.dt)

        start = time.perf_counter()
        modes = stack_modes(scene, forecasts, config.horizon, config.mode_epsilon, config.min_probability)
        heading = float(ego[4])
        state = np.array([ego[0], ego[1], heading, ego[2] * np.cos(heading) + ego[3] * np.sin(heading)])
        ego_size = scene.size[scene.index_of(scene.ego_id)]
        try:
            choice = self.lanes.choose(graph, state, modes, route, scene.time)
            plan = self._solve(scene, state, ego_size, modes, graph, choice, forecasts)
        except _SolveFailed as failure:
            plan = self._fallback(state, graph, route, scene.time, forecasts, f"fallback: {failure}", failure.solution)
        except Exception as error:  # noqa: BLE001 - never raise mid-episode; the reason goes in the plan
            plan = self._fallback(state, graph, route, scene.time, forecasts, f"fallback: {type(error).__name__}: {error}")
        plan.solve_time = time.perf_counter() - start
        plan.prediction_time = prediction_time
        plan.dropped_mass = modes.dropped_mass
        self._previous = (scene.time, plan.controls)
        self._last_control = plan.controls[0].copy()
        self.last_plan = plan
        return plan

    def _guess(self, time_now: float, state: np.ndarray, path: ReferencePath, speed: float) -> np.ndarray:
        """Linearisation controls: the last plan shifted by one step, or a lane-tracking guess."""
        if self._previous is not None and 0.0 < time_now - self._previous[0] <= 1.5 * self.config.dt:
            controls = self._previous[1]
            return np.vstack([controls[1:], controls[-1:]])
        return self._track(state, path, speed)

    def _collision_rows(self, nominal: np.ndarray, ego_size, modes: ForecastModes) -> CollisionConstraints:
        config = self.config
        return collision_constraints(
            nominal[:, :2], nominal[:, 2], ego_size, modes, config.margin, config.gate, config.hard_probability,
            config.soft_weight, config.hard_weight, config.merge_angle, config.follower_factor,
        )  # fmt: skip

    def _solve(self, scene: Scene, state, ego_size, modes: ForecastModes, graph: LaneGraph, choice, forecasts) -> Plan:
        config, n = self.config, self.config.horizon
        path = choice.path
        controls = self._guess(scene.time, state, path, choice.speed)
        nominal = self.model.rollout(state, controls)
        one_second = min(n, int(round(1.0 / config.dt)))
        tracking = choice.speed < state[3] - 2.0 and nominal[one_second, 3] > state[3] - 0.5
        if tracking:
            # The lane now wants the ego slower (it yields) but the last plan holds its speed: its
            # collision rows would be linearised passing in front; start from slowing down instead.
            controls = self._track(state, path, choice.speed)
            nominal = self.model.rollout(state, controls)
        rows = self._collision_rows(nominal, ego_size, modes)
        if np.any(rows.hard & (rows.clearance < 0.0)):
            # The linearisation point runs through a likely mode (an aborted lane change, a car
            # that cut in): a half-plane built inside it can point the wrong way, even ahead of a
            # slower leader. Take the alternative that stays clearest of the likely modes.
            def worst(rows):
                return rows.clearance[rows.hard].min(initial=np.inf)

            alternatives = [] if tracking else [self._track(state, path, choice.speed)]
            for alternative in alternatives + [self._track(state, path, 0.0, braking=True)]:
                alternative_nominal = self.model.rollout(state, alternative)
                alternative_rows = self._collision_rows(alternative_nominal, ego_size, modes)
                if worst(alternative_rows) > worst(rows):
                    controls, nominal, rows = alternative, alternative_nominal, alternative_rows
        jac_state, jac_control, next_states = self.model.linearise(nominal, controls)

        # References at the nominal trajectory's projections onto the lane.
        s, lateral = path.project(nominal[1:, :2])
        _, tangent, ref_heading = path.sample(s)
        normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
        heading = nominal[1:, 2]
        ref_heading = ref_heading + 2 * np.pi * np.round((heading - ref_heading) / (2 * np.pi))
        curve = path.value_at(path.curve_speed(config.curve_acceleration, lookahead=max(state[3], 5.0) * 1.5), s)
        # Approach the speed the lane allows at a comfortable rate; harder braking is left to the
        # collision constraints, when a forecast demands it.
        times = np.arange(1, n + 1) * config.dt
        change = config.comfort_acceleration * times
        ramp = np.clip(choice.speed, state[3] - change, state[3] + change)
        speed_ref = np.minimum(np.minimum(ramp, path.value_at(path.speed_limit, s)), curve)
        # Road bounds change slowly along the path: evaluate every 5th step and interpolate.
        coarse = np.unique(np.append(np.arange(0, n, 5), n - 1))
        centre, coarse_tangent, _ = path.sample(s[coarse])
        lower, upper = graph.road_bounds(centre, coarse_tangent, path.value_at(path.width, s[coarse]))
        # Hard bounds that always admit the linearisation point (see planner/qp.py).
        lower = np.minimum(np.interp(np.arange(n), coarse, lower) + 0.5 * ego_size[1], lateral - 0.01)
        upper = np.maximum(np.interp(np.arange(n), coarse, upper) - 0.5 * ego_size[1], lateral + 0.01)

        # Steering within tyre friction: v^2 sin(beta) / (L/2) <= max_lateral_acceleration at the
        # nominal speed (beta = atan(tan(delta) / 2)), never excluding the linearisation point.
        friction = self.model.steering_for_curvature(config.max_lateral_acceleration / np.maximum(nominal[:-1, 3], 0.1) ** 2)
        steering = np.maximum(np.minimum(config.max_steering, friction), np.abs(controls[:, 1]))
        control_bounds = np.zeros((2, n, CONTROL_SIZE))
        control_bounds[0, :, 0], control_bounds[1, :, 0] = config.min_acceleration, config.max_acceleration
        control_bounds[0, :, 1], control_bounds[1, :, 1] = -steering, steering

        # The heading bound keeps the plan from turning across the lane (a swerve or a loop);
        # it never excludes the heading the ego has now.
        _, _, heading_now_ref = path.sample(path.project(state[None, :2])[0])
        heading_now_error = float(np.angle(np.exp(1j * (state[2] - heading_now_ref[0]))))
        speed_bounds = np.stack(
            [
                np.minimum(0.0, state[3] + config.max_acceleration * times),
                np.maximum(config.max_speed, state[3] + config.min_acceleration * times),
            ]
        )
        data = StepData(
            jac_state=jac_state,
            jac_control=jac_control,
            defect=next_states - nominal[1:],
            controls=controls,
            previous_control=self._last_control,
            normal=normal,
            lateral=lateral,
            heading_error=heading - ref_heading,
            speed_error=nominal[1:, 3] - speed_ref,
            speed=nominal[1:, 3],
            control_bounds=control_bounds,
            speed_bounds=speed_bounds,
            heading_bound=np.maximum(
                max(config.max_heading_error, abs(heading_now_error) + 0.05), np.abs(heading - ref_heading) + 0.01
            ),
            road_bounds=np.stack([lower, upper]),
            # Control t acts from state t; small-angle bicycle: yaw rate ~ v delta / L.
            steering_gain=nominal[:-1, 3] ** 2 / self.model.length,
            steering_reference=self.model.steering_for_curvature(path.value_at(path.curvature, np.concatenate([s[:1], s[:-1]]))),
        )

        rank = rank_within_step(rows.step)
        fits = rank < config.rows_per_step
        overflow = int(np.count_nonzero(~fits))
        rows = rows.subset(fits)
        rows.overflow = overflow
        slot = (rows.step - 1) * config.rows_per_step + rank[fits]
        points = nominal[rows.step, :2]
        rhs = rows.offset - np.einsum("ci,ci->c", rows.normal, points)
        problem = self.qp.assemble(data, CollisionRows(slot, rows.normal, rhs, rows.weight, rows.agent_id * 1024 + rows.mode))
        solution = self.qp.solve(problem)
        if not solution.ok:
            raise _SolveFailed(f"QP {solution.status}", solution)

        dz = solution.dz
        new_controls = controls + dz[self.qp.control_index]
        new_controls[:, 0] = np.clip(new_controls[:, 0], config.min_acceleration, config.max_acceleration)
        new_controls[:, 1] = np.clip(new_controls[:, 1], -config.max_steering, config.max_steering)
        trajectory = self.model.rollout(state, new_controls)
        if not np.all(np.isfinite(trajectory)):
            raise _SolveFailed("non-finite trajectory", solution)
        qp_positions = nominal[:, :2] + dz[self.qp.state_index[:, :2]]
        rows.slack = self.qp.collision_slack(dz)[slot]
        residual = np.einsum("ci,ci->c", rows.normal, qp_positions[rows.step]) + rows.slack - rows.offset
        multiplier = solution.y[self.qp.row_collision + slot]
        rows.active = (np.abs(multiplier) > 1e-6) | (residual < 1e-3)
        s_plan, _ = path.project(trajectory[:, :2])
        reference, _, _ = path.sample(s_plan)
        return Plan(
            trajectory=trajectory,
            controls=new_controls,
            forecasts=dict(forecasts),
            constraints=rows,
            fallback=False,
            status=solution.status,
            solve_time=0.0,
            qp_time=solution.solve_time,
            iterations=solution.iterations,
            lane_id=choice.lane_id,
            lane_costs=choice.costs,
            reference=reference,
        )

    def _track(self, state: np.ndarray, path: ReferencePath | None, speed: float, braking: bool = False) -> np.ndarray:
        """Controls of a pure-pursuit tracker along ``path`` (straight ahead without one), run on the model.

        :param state: start state
        :param path: lane to track, or None
        :param speed: speed to approach at +-2 m/s^2 (ignored when braking)
        :param braking: brake at ``min_acceleration`` to a stop instead
        :return: (N, 2) controls
        """
        config = self.config
        controls = np.zeros((config.horizon, CONTROL_SIZE))
        current = np.asarray(state, dtype=float).copy()
        for t in range(config.horizon):
            velocity = current[3]
            if braking:
                acceleration = max(config.min_acceleration, -max(velocity, 0.0) / config.dt)
            else:
                acceleration = float(np.clip((speed - velocity) / 1.0, -2.0, 2.0))
            steering = 0.0
            if path is not None:
                s_now, _ = path.project(current[None, :2])
                lookahead = float(np.clip(velocity, 4.0, 15.0))
                target, _, _ = path.sample(s_now + lookahead)
                offset = target[0] - current[:2]
                alpha = np.arctan2(offset[1], offset[0]) - current[2]
                curvature = 2.0 * np.sin(alpha) / max(np.linalg.norm(offset), 1e-6)
                steering = float(np.clip(self.model.steering_for_curvature(curvature), -config.max_steering, config.max_steering))
            controls[t] = acceleration, steering
            current = self.model.step(current, controls[t])
        return controls

    def _fallback(self, state, graph: LaneGraph, route, time_now: float, forecasts, status: str, solution=None) -> Plan:
        """Brake in the lane the ego is in while tracking its centre (straight ahead if there is no lane)."""
        path = None
        try:
            lane = graph.locate(state[:2], float(state[2]))
            if lane is not None:
                ahead = max(float(state[3]) * self.config.horizon * self.config.dt, 0.0) + 30.0
                path = graph.path(lane, state[:2], ahead, 10.0, route)
                self.lanes.previous, self.lanes.previous_time = path, time_now  # keep this lane next step
        except Exception:  # noqa: BLE001 - the fallback itself must not fail: brake straight ahead
            path = None
        controls = self._track(state, path, 0.0, braking=True)
        trajectory = self.model.rollout(state, controls)
        reference = None
        if path is not None:
            s_plan, _ = path.project(trajectory[:, :2])
            reference = path.sample(s_plan)[0]
        self.qp.reset()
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
            reference=reference,
        )
