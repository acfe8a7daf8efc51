"""Closed-loop driving metrics from recorded tracks (the prediction metrics are ``predictor.metrics``).

All inputs are world-frame states ``[x, y, vx, vy, heading]`` at a fixed ``dt``. The gap looks at the
vehicles in the ego's own lane band: within ``LANE_BAND`` of the ego's heading line, so a car passing
in the next lane is not a near miss. Time to collision is nuPlan's (``time_to_collision``): the ego's and
the others' rectangles projected at constant velocity over a short horizon, infinite when they do not meet
within it, and reported as the share of episodes and of steps under a bound, never as a mean of minima.
"""

from __future__ import annotations

import numpy as np

from tnt_plan.scene import arc_length

LANE_BAND = 2.0  # m, half-width of the band ahead of and behind the ego that counts as its lane

# nuPlan's time_to_collision_within_bound metric (nuplan-devkit: nuplan/planning/metrics/evaluation_metrics/common/
# time_to_collision_within_bound.py, with the settings of nuplan/planning/script/config/common/simulation_metric/
# high_level/time_to_collision_within_bound_statistics.yaml and its stopped_speed_threshold default).
TTC_TIME_STEP = 0.1  # s, time_step_size: the projected boxes are tested every 0.1 s ...
TTC_HORIZON = 3.0  # s, time_horizon: ... at 0.1, 0.2, .., 2.9 s (np.arange(step, horizon, step)); no contact by then: infinite
TTC_BOUND = 0.95  # s, least_min_ttc: a step passes when its TTC is above it; the report counts the steps under it
TTC_STOPPED_SPEED = 5e-3  # m/s, stopped_speed_threshold: a stopped ego has no time to collision (infinite)
TTC_BEHIND_ANGLE = 150.0  # deg, is_agent_behind's angle_tolerance: a vehicle whose centre is farther off the ego's heading is behind it
# The times nuPlan tests, exactly as it makes them (29 of them: the horizon itself is not one).
_TTC_TIMES = np.round(np.arange(TTC_TIME_STEP, TTC_HORIZON, TTC_TIME_STEP), 9)


def speeds(states: np.ndarray) -> np.ndarray:
    return np.hypot(states[:, 2], states[:, 3])


def rms_jerk(states: np.ndarray, dt: float) -> float:
    """RMS of the longitudinal jerk, from the speed by finite differences [m/s^3]; 0 for < 3 steps."""
    speed = speeds(states)
    if len(speed) < 3:
        return 0.0
    jerk = np.diff(speed, n=2) / dt**2
    return float(np.sqrt(np.mean(jerk**2)))


def max_lateral_acceleration(states: np.ndarray, dt: float) -> float:
    """max |v * heading rate| [m/s^2]; 0 for < 2 steps."""
    if len(states) < 2:
        return 0.0
    yaw_rate = np.diff(np.unwrap(states[:, 4])) / dt
    speed = 0.5 * (speeds(states)[1:] + speeds(states)[:-1])
    return float(np.max(np.abs(speed * yaw_rate)))


def distance_travelled(states: np.ndarray) -> float:
    return float(arc_length(states[:, :2])[-1])


def _in_lane_band(ego: np.ndarray, others: np.ndarray, valid: np.ndarray):
    """Longitudinal offsets (A, T) of the others in the ego frame, and which are in its lane band."""
    c, s = np.cos(ego[:, 4]), np.sin(ego[:, 4])
    dx = others[:, :, 0] - ego[None, :, 0]
    dy = others[:, :, 1] - ego[None, :, 1]
    longitudinal = c * dx + s * dy
    lateral = -s * dx + c * dy
    return longitudinal, valid & (np.abs(lateral) < LANE_BAND)


def min_gap(ego: np.ndarray, others: np.ndarray, valid: np.ndarray, lengths: tuple[float, np.ndarray]) -> float:
    """Smallest bumper-to-bumper distance to a vehicle in the ego's lane band [m]; inf if none.

    :param lengths: the ego's length and the others' (A,) [m] (``Scene.size``, the recorder's sizes)
    """
    if others.size == 0:
        return float("inf")
    longitudinal, band = _in_lane_band(ego, others, valid)
    ego_length, other_lengths = lengths
    bumpers = 0.5 * (ego_length + np.broadcast_to(np.asarray(other_lengths, dtype=float), (len(others),)))[:, None]
    gaps = np.abs(longitudinal) - bumpers
    return float(np.min(gaps[band])) if band.any() else float("inf")


def _axes(heading: np.ndarray) -> np.ndarray:
    """The unit vectors along a rectangle's length and width, (..., 2, 2)."""
    c, s = np.cos(heading), np.sin(heading)
    return np.stack([np.stack([c, s], -1), np.stack([-s, c], -1)], -2)


def _contact_window(offset, closing, ego_axes, ego_half, other_axes, other_half):
    """When two rectangles moving apart by ``offset + t * closing`` (headings fixed) overlap: (start, end) [s] per pair,
    start > end where they never do. Each of the four separating axes (the rectangles' edges) holds them apart outside
    an interval of t, as the projected distance is linear in t; the rectangles overlap on the intersection of the four.

    :param offset: the other's centre minus the ego's, (N, 2); ``closing``: the other's velocity minus the ego's, (N, 2)
    :param ego_axes: (N, 2, 2) (``_axes``); ``ego_half``: half length and half width, (N, 2); the same for the other
    """
    axes = np.concatenate([ego_axes, other_axes], axis=1)  # (N, 4, 2): the four candidate separating axes
    reach = np.abs(np.einsum("nkd,njd->nkj", axes, ego_axes)) @ ego_half[:, :, None]  # half extents along each axis
    reach = reach[..., 0] + (np.abs(np.einsum("nkd,njd->nkj", axes, other_axes)) @ other_half[:, :, None])[..., 0]
    where = np.einsum("nkd,nd->nk", axes, offset)  # the centres' distance along each axis at t = 0 ...
    rate = np.einsum("nkd,nd->nk", axes, closing)  # ... and how fast it changes
    with np.errstate(divide="ignore", invalid="ignore"):
        a, b = (-reach - where) / rate, (reach - where) / rate
    still = np.abs(rate) < 1e-12  # no relative motion along the axis: overlapping on it always or never
    inside = np.abs(where) <= reach
    lo = np.where(still, np.where(inside, -np.inf, np.inf), np.minimum(a, b))
    hi = np.where(still, np.where(inside, np.inf, -np.inf), np.maximum(a, b))
    return lo.max(axis=1), hi.min(axis=1)


def time_to_collision(
    ego: np.ndarray, ego_size, others: np.ndarray, other_sizes: np.ndarray, valid: np.ndarray, *, at_fault_collision: bool = False
) -> np.ndarray:  # fmt: skip
    """nuPlan's time to collision at every step (T,) [s]: the first of the times 0.1, 0.2, .., 2.9 s at which the ego's
    rectangle, carried on at its velocity with its heading fixed, overlaps another vehicle's carried on the same way;
    infinite when none does within the horizon.

    As nuPlan: a stopped ego (speed <= 5 mm/s) has none; vehicles behind it (centre more than 150 degrees off its
    heading) are left out; a vehicle the ego is touching is left out from then on (a collision, not a time to one),
    and an at-fault collision is a TTC of 0 at its step. Two departures: nuPlan also leaves out the vehicles beside the
    ego (30 to 150 degrees off, ``is_agent_ahead``/``is_agent_behind``) while the ego keeps to its route's lanes outside
    a junction; the recorded tracks hold no lanes, so here they always count, as nuPlan counts them in junctions and
    lane changes. And the 150 degrees are seen from the ego's centre, not its rear axle: a car beside and a little
    behind may count as behind here and not for nuPlan (road objects, which the tracks do not hold, never count). The boxes' first contact is found in
    closed form (``_contact_window``) and rounded up to nuPlan's 0.1 s grid, which is what testing the grid finds.

    :param ego: the ego's states (T, 5); ``ego_size``: its length and width [m]
    :param others: the other vehicles' states (A, T, 5), ``other_sizes`` their (A, 2) lengths and widths, ``valid`` (A, T)
    :param at_fault_collision: the episode ended in a collision the ego caused, at its last step
    """
    steps = len(ego)
    ttc = np.full(steps, np.inf)
    if len(others):
        ego_half = 0.5 * np.asarray(ego_size, dtype=float)
        other_half = 0.5 * np.asarray(other_sizes, dtype=float).reshape(-1, 2)
        offset = others[:, :, :2] - ego[None, :, :2]  # (A, T, 2)
        closing = others[:, :, 2:4] - ego[None, :, 2:4]
        heading = np.stack([np.cos(ego[:, 4]), np.sin(ego[:, 4])], -1)  # (T, 2)
        distance = np.linalg.norm(offset, axis=-1)
        behind = np.einsum("atd,td->at", offset, heading) < np.cos(np.radians(TTC_BEHIND_ANGLE)) * distance
        # Only pairs that can meet within the horizon: their centres no farther apart than both can drive plus both half diagonals.
        reach = TTC_HORIZON * (speeds(ego)[None] + np.hypot(others[:, :, 2], others[:, :, 3]))
        reach += np.linalg.norm(ego_half) + np.linalg.norm(other_half, axis=1)[:, None]
        near = valid & (distance <= reach)
        rows, cols = np.nonzero(near)
        ego_axes, other_axes = _axes(ego[cols, 4]), _axes(others[rows, cols, 4])
        halves = (np.broadcast_to(ego_half, (len(rows), 2)), other_half[rows])
        start, end = _contact_window(offset[rows, cols], closing[rows, cols], ego_axes, halves[0], other_axes, halves[1])
        # Touching now (t = 0 in the window): a collision; that vehicle is left out from this step on.
        touching = np.zeros_like(near)
        touching[rows, cols] = (start <= 0.0) & (end >= 0.0)
        collided = np.logical_or.accumulate(touching, axis=1)
        grid = np.maximum(np.ceil(start / TTC_TIME_STEP - 1e-9), 1.0)  # the first grid time at or after the first contact
        first = grid * TTC_TIME_STEP
        hit = (grid <= len(_TTC_TIMES)) & (first <= end + 1e-9)
        counted = hit & ~collided[rows, cols] & ~behind[rows, cols] & (speeds(ego)[cols] > TTC_STOPPED_SPEED)
        np.minimum.at(ttc, cols[counted], _TTC_TIMES[grid[counted].astype(int) - 1])
    if at_fault_collision and steps:
        ttc[-1] = 0.0
    return ttc


def ttc_summary(ttc: np.ndarray) -> dict:
    """An episode's TTC figures: ``min_ttc`` [s] (None: no projected collision within the horizon at any step, nuPlan's
    infinite) and ``ttc_below_bound_step_share``, the share of its steps with a TTC under ``TTC_BOUND``."""
    finite = ttc[np.isfinite(ttc)]
    return {
        "min_ttc": float(finite.min()) if finite.size else None,
        "ttc_below_bound_step_share": float(np.mean(ttc < TTC_BOUND)) if len(ttc) else 0.0,
    }


def driving_metrics(
    ego: np.ndarray, others: np.ndarray, valid: np.ndarray, dt: float, *, sizes: tuple, at_fault_collision: bool = False
) -> dict:  # fmt: skip
    """Speed, distance, comfort and safety margins of one episode's ego track.

    :param sizes: the ego's (length, width) and the others' (A, 2) [m] (the recorder's sizes)
    :param at_fault_collision: the episode ended in a collision the ego caused (its TTC is 0 at that step)
    """
    if ego.ndim != 2 or ego.shape[1] != 5 or len(ego) == 0:
        raise ValueError(f"ego states must have shape (T, 5) with T >= 1, got {ego.shape}")
    if others.shape[1:] != ego.shape or valid.shape != others.shape[:2]:
        raise ValueError(f"others {others.shape} and valid {valid.shape} do not match the ego's {ego.shape}")
    ego_size, other_sizes = np.asarray(sizes[0], dtype=float), np.asarray(sizes[1], dtype=float)
    if ego_size.shape != (2,) or other_sizes.shape != (len(others), 2):
        raise ValueError(f"sizes must be the ego's (length, width) and the others' ({len(others)}, 2), got {ego_size.shape} and {other_sizes.shape}")
    ttc = time_to_collision(ego, ego_size, others, other_sizes, valid, at_fault_collision=at_fault_collision)
    return {
        "mean_speed": float(speeds(ego).mean()),
        "distance": distance_travelled(ego),
        "rms_jerk": rms_jerk(ego, dt),
        "max_lateral_acceleration": max_lateral_acceleration(ego, dt),
        **ttc_summary(ttc),
        "min_gap": min_gap(ego, others, valid, (float(ego_size[0]), other_sizes[:, 0])),
    }
