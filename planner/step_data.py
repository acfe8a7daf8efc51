"""One step's QP data around the linearisation point: the model's Jacobians, the references along
the lane (speed profile, curvature) and the bounds (controls with tyre friction, speed, heading, road).
"""

from __future__ import annotations

import numpy as np

from planner.config import BoundSettings, PlannerConfig
from planner.junction import stopping_speed
from planner.lanes import LaneGraph, ReferencePath
from planner.model import CONTROL_SIZE, BicycleModel
from planner.qp import StepData


def step_data(
    model: BicycleModel,
    config: PlannerConfig,
    graph: LaneGraph,
    path: ReferencePath,
    speed_wanted: float,
    state: np.ndarray,
    ego_size: np.ndarray,
    controls: np.ndarray,
    nominal: np.ndarray,
    previous_control: np.ndarray,
    stop: float | np.ndarray = np.inf,
) -> StepData:
    """The QP's numbers for one step, linearised at ``controls`` and their rollout ``nominal``.

    :param speed_wanted: the speed the lane choice allows [m/s]; (B,) one per scenario-tree branch,
        which makes ``speed_error`` (B, N)
    :param state: the ego's state now [x, y, heading, speed]
    :param ego_size: [length, width]
    :param previous_control: the control applied last step (for the rate terms)
    :param stop: arc length along ``path`` where a yielding ego stops (inf: none); (B,) one per branch. The speed
        reference is capped by the speed that stops there at ``JunctionSettings.approach_deceleration``, and the QP
        keeps the ego centre behind it (``StepData.progress_bounds``)
    """
    n = config.horizon
    jac_state, jac_control, next_states = model.linearise(nominal, controls)
    s_now, s, lateral, normal, heading, ref_heading = _lane_frame(path, state, nominal)
    times = np.arange(1, n + 1) * config.dt
    speed_ref = _speed_reference(config, path, s, state, speed_wanted, stop, _curve_speed(config, path, s, state), times)
    lower, upper = _road_bounds(graph, path, s, lateral, ego_size, n, config.bounds)
    return StepData(
        jac_state=jac_state,
        jac_control=jac_control,
        defect=next_states - nominal[1:],
        controls=controls,
        previous_control=previous_control,
        normal=normal,
        lateral=lateral,
        heading_error=heading - ref_heading,
        speed_error=nominal[1:, 3] - speed_ref,
        speed=nominal[1:, 3],
        control_bounds=_control_bounds(model, config, controls, nominal),
        speed_bounds=_speed_bounds(config, state, times),
        heading_bound=_heading_bound(config, path, state, s_now, heading, ref_heading),
        road_bounds=np.stack([lower, upper]),
        # Control t acts from state t; small-angle bicycle: yaw rate ~ v delta / L.
        steering_gain=nominal[:-1, 3] ** 2 / model.length,
        steering_reference=model.steering_for_curvature(path.value_at(path.curvature, np.concatenate([s[:1], s[:-1]]))),
        progress_bounds=_progress_bounds(config, float(s_now[0]), s, float(state[3]), stop, times),
    )


def _lane_frame(path: ReferencePath, state: np.ndarray, nominal: np.ndarray):
    """The nominal's steps 1..N in the lane's frame: the ego's arc length now ``s_now`` (1,), and per step the arc
    length ``s``, lateral offset, the lane's left normal (N, 2), the nominal's heading and the lane's heading there,
    unwrapped to within pi of it."""
    # The ego's position now rides in the same projection call as the nominal's.
    s, lateral = path.project(np.vstack([nominal[1:, :2], state[None, :2]]))
    s_now, s, lateral = s[-1:], s[:-1], lateral[:-1]
    _, tangent, ref_heading = path.sample(s)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    heading = nominal[1:, 2]
    ref_heading = ref_heading + 2 * np.pi * np.round((heading - ref_heading) / (2 * np.pi))
    return s_now, s, lateral, normal, heading, ref_heading


def curve_speeds(config: PlannerConfig, path: ReferencePath, speed: float) -> np.ndarray:
    """(P,) the speed the path's curves allow at each of its points, for an ego at ``speed``: looking
    ``curve_lookahead_time`` of travel ahead (at no less than ``min_curve_lookahead_speed``), so that the ego slows
    before a curve rather than in it. The speed reference's cap, and the junction's go test's (``planner.junction``)."""
    lookahead = max(speed, config.min_curve_lookahead_speed) * config.curve_lookahead_time
    return path.curve_speed(config.curve_acceleration, lookahead=lookahead)


def _progress_bounds(config: PlannerConfig, s_now: float, s: np.ndarray, speed: float, stop: float | np.ndarray, times: np.ndarray) -> np.ndarray:
    """(N,) or (B, N): how much farther along the path than the linearisation point (at arc lengths ``s``) a yielding
    ego's centre may be at each step: up to its stop; where even full braking from now (``min_acceleration``) cannot
    stop it there, as far as that braking takes it (plus ``bounds.admit``); and never less than where the linearisation
    point already is, so that it stays admissible, as the road bounds do (a linearisation point past the stop is then
    held where it is, and the capped speed reference brings the next ones back); inf without a stop."""
    braking = -config.min_acceleration
    braked = np.minimum(times, max(speed, 0.0) / braking)
    least = s_now + max(speed, 0.0) * braked - 0.5 * braking * braked**2 + config.bounds.admit
    stop = np.asarray(stop, dtype=float)
    room = np.maximum(np.maximum(stop[..., None], least) - s, 0.0)
    return np.where(np.isfinite(stop)[..., None], room, np.inf)


def _curve_speed(config: PlannerConfig, path: ReferencePath, s: np.ndarray, state: np.ndarray) -> np.ndarray:
    """(N,) ``curve_speeds`` at ``s``."""
    return path.value_at(curve_speeds(config, path, state[3]), s)


def _control_bounds(model: BicycleModel, config: PlannerConfig, controls: np.ndarray, nominal: np.ndarray) -> np.ndarray:
    """(2, N, 2) per-step [lower, upper] of [acceleration, steering].

    Steering stays within tyre friction: v^2 sin(beta) / (L/2) <= max_lateral_acceleration at the nominal speed
    (beta = atan(tan(delta) / 2)), but is never bounded tighter than the linearisation point's own steering, so that
    the bounds admit it."""
    speed = np.maximum(nominal[:-1, 3], config.bounds.min_friction_speed)  # v^2 = 0 at standstill would allow any curvature
    friction = model.steering_for_curvature(config.max_lateral_acceleration / speed**2)
    steering = np.maximum(np.minimum(config.max_steering, friction), np.abs(controls[:, 1]))
    control_bounds = np.zeros((2, config.horizon, CONTROL_SIZE))
    control_bounds[0, :, 0], control_bounds[1, :, 0] = config.min_acceleration, config.max_acceleration
    control_bounds[0, :, 1], control_bounds[1, :, 1] = -steering, steering
    return control_bounds


def _speed_bounds(config: PlannerConfig, state: np.ndarray, times: np.ndarray) -> np.ndarray:
    """(2, N) [lower, upper] speed: 0 to ``max_speed``, widened to what full braking or acceleration from the speed now
    reaches at each step, so that a start outside them (reversing, too fast) is still feasible."""
    return np.stack(
        [
            np.minimum(0.0, state[3] + config.max_acceleration * times),
            np.maximum(config.max_speed, state[3] + config.min_acceleration * times),
        ]
    )


def _heading_bound(config: PlannerConfig, path: ReferencePath, state: np.ndarray, s_now: np.ndarray, heading: np.ndarray,
                   ref_heading: np.ndarray) -> np.ndarray:  # fmt: skip
    """(N,) the largest heading error against the lane: keeps the plan from turning across the lane (a swerve or a
    loop), but never excludes the heading error the ego has now, nor the linearisation point's."""
    _, _, heading_now_ref = path.sample(s_now)
    heading_now_error = float(np.angle(np.exp(1j * (state[2] - heading_now_ref[0]))))
    bounds = config.bounds
    return np.maximum(max(config.max_heading_error, abs(heading_now_error) + bounds.heading_now_margin), np.abs(heading - ref_heading) + bounds.admit)


def _speed_reference(config: PlannerConfig, path: ReferencePath, s: np.ndarray, state, speed_wanted, stop, curve: np.ndarray,
                     times: np.ndarray) -> np.ndarray:  # fmt: skip
    """(N,) or (B, N) the speed to track at the nominal's projections ``s``: the speed the lane allows, approached at a
    comfortable rate (harder braking is left to the collision constraints, when a forecast demands it), within the
    speed limit and the curves' speed, and capped by the speed that stops at ``stop``."""
    change = config.comfort_acceleration * times
    ramp = np.clip(np.asarray(speed_wanted, dtype=float)[..., None], state[3] - change, state[3] + change)
    speed_ref = np.minimum(np.minimum(ramp, path.value_at(path.speed_limit, s)), curve)
    stop = np.asarray(stop, dtype=float)
    if np.isfinite(stop).any():
        speed_ref = np.minimum(speed_ref, stopping_speed(stop[..., None] - s, config.junction.approach_deceleration))
    return speed_ref


def _road_bounds(graph: LaneGraph, path: ReferencePath, s: np.ndarray, lateral: np.ndarray, ego_size, n: int,
                 bounds: BoundSettings) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """(N,) lower and upper lateral bounds of the ego's centre: the drivable strip (every ``bounds.road_bound_every``-th
    step, interpolated) less half the ego's width, widened to admit the linearisation point (see planner/qp.py)."""
    coarse = np.unique(np.append(np.arange(0, n, bounds.road_bound_every), n - 1))
    centre, coarse_tangent, _ = path.sample(s[coarse])
    lower, upper = graph.road_bounds(centre, coarse_tangent, path.value_at(path.width, s[coarse]))
    lower = np.minimum(np.interp(np.arange(n), coarse, lower) + 0.5 * ego_size[1], lateral - bounds.admit)
    upper = np.maximum(np.interp(np.arange(n), coarse, upper) - 0.5 * ego_size[1], lateral + bounds.admit)
    return lower, upper

