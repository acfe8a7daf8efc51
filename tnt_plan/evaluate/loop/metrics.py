"""Closed-loop driving metrics from recorded tracks (the prediction metrics are ``predictor.metrics``).

All inputs are world-frame states ``[x, y, vx, vy, heading]`` at a fixed ``dt``. The gap looks at the
vehicles in the ego's own lane band: within ``LANE_BAND`` of the ego's heading line, so a car passing
in the next lane is not a near miss. Time to collision is nuPlan's (``time_to_collision``): the ego's and
the others' rectangles projected at constant velocity over a short horizon, infinite when they do not meet
within it, and reported as the share of episodes and of steps under a bound, never as a mean of minima.
Forced brakes (``forced_brakes``) are the other side: another vehicle braking harder than 3 m/s^2 within 2 s of a
conflict with the ego (its own time to collision into the ego under the bound, the same nuPlan TTC with the roles
swapped; the ego leading it within its IDM gap; or its having to yield to the ego), one per braking run
(docs/collisions.md, "Forced brakes"). A rate over a cell's episodes carries its 95 % Wilson interval
(``wilson_interval``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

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


def _bumper_gaps(ego: np.ndarray, others: np.ndarray, valid: np.ndarray, lengths: tuple[float, np.ndarray]):
    """Longitudinal offsets (A, T) of the others in the ego frame, which are in its lane band, and the bumper-to-bumper
    distance along it (A, T) [m]."""
    longitudinal, band = _in_lane_band(ego, others, valid)
    ego_length, other_lengths = lengths
    bumpers = 0.5 * (ego_length + np.broadcast_to(np.asarray(other_lengths, dtype=float), (len(others),)))[:, None]
    return longitudinal, band, np.abs(longitudinal) - bumpers


def min_gap(ego: np.ndarray, others: np.ndarray, valid: np.ndarray, lengths: tuple[float, np.ndarray]) -> float:
    """Smallest bumper-to-bumper distance to a vehicle in the ego's lane band [m]; inf if none.

    :param lengths: the ego's length and the others' (A,) [m] (``Scene.size``, the recorder's sizes)
    """
    if others.size == 0:
        return float("inf")
    _, band, gaps = _bumper_gaps(ego, others, valid, lengths)
    return float(np.min(gaps[band])) if band.any() else float("inf")


def gap_ahead(ego: np.ndarray, others: np.ndarray, valid: np.ndarray, lengths: tuple[float, np.ndarray]) -> np.ndarray:
    """The bumper-to-bumper distance to the nearest vehicle ahead in the ego's lane band at every step (T,) [m]; inf
    where none is (``min_gap``'s band, ahead only: a centre in front of the ego's)."""
    if others.size == 0:
        return np.full(len(ego), np.inf)
    longitudinal, band, gaps = _bumper_gaps(ego, others, valid, lengths)
    return np.where(band & (longitudinal > 0), gaps, np.inf).min(axis=0)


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


def _pairwise_ttc(subject: np.ndarray, subject_size: np.ndarray, objects: np.ndarray, object_sizes: np.ndarray, valid: np.ndarray):
    """nuPlan's time to collision of each subject into its object, (A, T) [s]: row a is subject a (its states (A, T, 5)
    and (A, 2) size) carried on at its velocity, heading fixed, against object a carried on the same way; infinite where
    none within the horizon. The subject is the one whose view counts: it must be moving (over 5 mm/s), an object more
    than 150 degrees off its heading is behind it, and a pair touching is left out from then on (``time_to_collision``)."""
    ttc = np.full(valid.shape, np.inf)
    if not valid.size:
        return ttc
    subject_half, object_half = 0.5 * subject_size, 0.5 * object_sizes  # (A, 2)
    offset = objects[:, :, :2] - subject[:, :, :2]  # (A, T, 2)
    closing = objects[:, :, 2:4] - subject[:, :, 2:4]
    heading = np.stack([np.cos(subject[:, :, 4]), np.sin(subject[:, :, 4])], -1)  # (A, T, 2)
    distance = np.linalg.norm(offset, axis=-1)
    behind = np.einsum("atd,atd->at", offset, heading) < np.cos(np.radians(TTC_BEHIND_ANGLE)) * distance
    subject_speed = np.hypot(subject[:, :, 2], subject[:, :, 3])
    # Only pairs that can meet within the horizon: their centres no farther apart than both can drive plus both half diagonals.
    reach = TTC_HORIZON * (subject_speed + np.hypot(objects[:, :, 2], objects[:, :, 3]))
    reach += (np.linalg.norm(subject_half, axis=1) + np.linalg.norm(object_half, axis=1))[:, None]
    near = valid & (distance <= reach)
    rows, cols = np.nonzero(near)
    subject_axes, object_axes = _axes(subject[rows, cols, 4]), _axes(objects[rows, cols, 4])
    start, end = _contact_window(offset[rows, cols], closing[rows, cols], subject_axes, subject_half[rows], object_axes, object_half[rows])
    # Touching now (t = 0 in the window): a collision; that pair is left out from this step on.
    touching = np.zeros_like(near)
    touching[rows, cols] = (start <= 0.0) & (end >= 0.0)
    collided = np.logical_or.accumulate(touching, axis=1)
    grid = np.maximum(np.ceil(start / TTC_TIME_STEP - 1e-9), 1.0)  # the first grid time at or after the first contact
    first = grid * TTC_TIME_STEP
    hit = (grid <= len(_TTC_TIMES)) & (first <= end + 1e-9)
    counted = hit & ~collided[rows, cols] & ~behind[rows, cols] & (subject_speed[rows, cols] > TTC_STOPPED_SPEED)
    ttc[rows[counted], cols[counted]] = _TTC_TIMES[grid[counted].astype(int) - 1]
    return ttc


def _as_many(ego: np.ndarray, ego_size, count: int) -> tuple[np.ndarray, np.ndarray]:
    """The ego's (T, 5) states and its size repeated ``count`` times: (count, T, 5) and (count, 2)."""
    size = np.asarray(ego_size, dtype=float)
    return np.broadcast_to(ego, (count, *ego.shape)), np.broadcast_to(size, (count, 2))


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
        subject, subject_size = _as_many(ego, ego_size, len(others))
        pairs = _pairwise_ttc(subject, subject_size, others, np.asarray(other_sizes, dtype=float).reshape(-1, 2), valid)
        ttc = pairs.min(axis=0)
    if at_fault_collision and steps:
        ttc[-1] = 0.0
    return ttc


def time_to_collision_into_ego(ego: np.ndarray, ego_size, others: np.ndarray, other_sizes: np.ndarray, valid: np.ndarray):
    """Each other vehicle's time to collision into the ego, (A, T) [s]: ``time_to_collision`` with the roles swapped,
    as other vehicle j would see it: j carried on at its velocity against the ego carried on at its own, none while j
    is stopped or the ego is behind j (more than 150 degrees off j's heading), infinite beyond the 3 s horizon."""
    if not len(others):
        return np.full((0, len(ego)), np.inf)
    target, target_size = _as_many(ego, ego_size, len(others))
    return _pairwise_ttc(others, np.asarray(other_sizes, dtype=float).reshape(-1, 2), target, target_size, valid)


def ttc_summary(ttc: np.ndarray) -> dict:
    """An episode's TTC figures: ``min_ttc`` [s] (None: no projected collision within the horizon at any step, nuPlan's
    infinite) and ``ttc_below_bound_step_share``, the share of its steps with a TTC under ``TTC_BOUND``."""
    finite = ttc[np.isfinite(ttc)]
    return {
        "min_ttc": float(finite.min()) if finite.size else None,
        "ttc_below_bound_step_share": float(np.mean(ttc < TTC_BOUND)) if len(ttc) else 0.0,
    }


# Forced brakes: another vehicle braking hard just after a conflict with the ego (docs/collisions.md, "Forced brakes").
# m/s^2: braking harder than this is hard; highway-env's drivers brake at up to 6 (ACC_MAX), comfortably at 3 (the
# intersection's b) to 5 (IDMVehicle's b), and IDM's free-road term alone brakes at a = 3 (6 at the intersection) or less
BRAKE_THRESHOLD = 3.0
# s: a vehicle's braking is the forward speed it shed over this long (``braking``). highway-env's recorded speed is
# exact (it integrates the commanded acceleration), but its IDM snaps to +-6 m/s^2 for single steps as its front vehicle
# changes: one or two 0.1 s steps at 6 m/s^2 (0.6-1.2 m/s shed) are not a hard brake, three are
BRAKE_WINDOW = 0.5
CONFLICT_WINDOW = 2.0  # s: a conflict with the ego at most this long before a hard step's braking window, or in it, caused it
# s: a vehicle's time to collision into the ego under nuPlan's bound is a conflict (a near miss, seen from that vehicle).
# Not any within nuPlan's 3 s horizon: in 20 IDM-ego intersection episodes, of the 23 hard brakes that only such a TTC
# tied to the ego, highway-env's driver braked for the ego (its front vehicle, which ``led`` now sees) in 5, for another
# car (its front vehicle, or one it yielded to) in 12, and with no front vehicle on its lane in 6.
CONFLICT_TTC = TTC_BOUND


@dataclass(frozen=True)
class FollowingGap:
    """IDM's desired gap, s* = d0 + v T + v dv / (2 sqrt(a b)), of a follower at speed v closing on its leader at dv,
    centre to centre as highway-env measures it (``IDMVehicle.desired_gap``, ``lane_distance_to``). The defaults are
    highway-env's ``IDMVehicle`` (the intersection's drivers keep d0 = 7 m, a = 6, b = 3)."""

    jam_distance: float = 10.0  # m, DISTANCE_WANTED: 5 m plus a car's length (centre to centre)
    time_headway: float = 1.5  # s, TIME_WANTED
    acceleration: float = 3.0  # m/s^2, COMFORT_ACC_MAX (a)
    deceleration: float = 5.0  # m/s^2, -COMFORT_ACC_MIN (b)

    def desired(self, speed: np.ndarray, closing: np.ndarray) -> np.ndarray:
        return self.jam_distance + speed * self.time_headway + speed * closing / (2.0 * np.sqrt(self.acceleration * self.deceleration))


def _speed_along_heading(states: np.ndarray) -> np.ndarray:
    return states[..., 2] * np.cos(states[..., 4]) + states[..., 3] * np.sin(states[..., 4])


def braking(states: np.ndarray, valid: np.ndarray, dt: float, window: float = BRAKE_WINDOW) -> np.ndarray:
    """How hard each vehicle braked over the ``window`` up to each step, (A, T) [m/s^2, positive when braking]: the
    forward speed (along its heading) it shed, (v(t - window) - v(t)) / window; NaN where the window is not all on its
    track. Speeds below 0 count as 0: highway-env's IDM, stopped too close, reverses (to -40 m/s), which is no brake."""
    lag = max(1, int(round(window / dt)))
    speed = np.maximum(_speed_along_heading(states), 0.0)
    out = np.full(speed.shape, np.nan)
    if speed.shape[-1] > lag:
        whole = np.lib.stride_tricks.sliding_window_view(valid, lag + 1, axis=-1).all(axis=-1)
        out[..., lag:] = np.where(whole, (speed[..., :-lag] - speed[..., lag:]) / (lag * dt), np.nan)
    return out


def ego_leads_within_gap(ego: np.ndarray, others: np.ndarray, valid: np.ndarray, gap: FollowingGap = FollowingGap(), rows=None):
    """Where the ego is vehicle j's leader within j's desired gap, (len(rows), T): the nearest vehicle ahead in j's lane
    band (``LANE_BAND`` of j's heading line; the ego's centre, as highway-env puts a vehicle in the lane nearest its
    centre), its centre closer ahead than j's IDM desired gap (``FollowingGap``), which IDM brakes to keep.

    :param rows: the vehicles j to look at (default: all)
    """
    rows = np.arange(len(others)) if rows is None else np.asarray(rows, dtype=int)
    out = np.zeros((len(rows), len(ego)), dtype=bool)
    for i, j in enumerate(rows):
        me = others[j]
        ahead_ego, band_ego = _in_lane_band(me, ego[None], valid[j][None])
        ahead, band = _in_lane_band(me, np.delete(others, j, axis=0), np.delete(valid, j, axis=0) & valid[j][None])
        ahead_ego, band_ego = ahead_ego[0], band_ego[0] & (ahead_ego[0] > 0)
        between = (band & (ahead > 0) & (ahead < ahead_ego[None])).any(axis=0)
        heading = np.stack([np.cos(me[:, 4]), np.sin(me[:, 4])], -1)
        closing = np.einsum("td,td->t", me[:, 2:4] - ego[:, 2:4], heading)
        out[i] = band_ego & ~between & (ahead_ego < gap.desired(_speed_along_heading(me), closing))
    return out


def _runs(flags: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) step of each run of consecutive True steps."""
    edges = np.diff(np.concatenate([[0], flags.astype(np.int8), [0]]))
    return list(zip(np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0] - 1))


def _spawned_in_conflict(conflict: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """The conflicts a vehicle was placed in, (A, T): the run of conflict steps from its first recorded frame on, if it
    starts in one (highway-env spawns a car 23 m behind the ego at 32 m/s on the merge: its IDM brakes at once). Neither
    had driven yet, so the ego did not force it; the ego's later conflicts with it, once that run has ended, count."""
    held = np.zeros_like(conflict)
    for row in range(len(conflict)):
        seen = np.nonzero(valid[row])[0]
        if len(seen) and conflict[row, seen[0]]:
            free = np.nonzero(~conflict[row, seen[0] :])[0]
            held[row, seen[0] : seen[0] + (free[0] if len(free) else conflict.shape[1])] = True
    return held


def forced_brakes(
    ego: np.ndarray, ego_size, others: np.ndarray, other_sizes: np.ndarray, valid: np.ndarray, dt: float, *,
    gap: FollowingGap = FollowingGap(), led: np.ndarray | None = None, yields: np.ndarray | None = None,
    crashed: np.ndarray | None = None,
) -> list[dict]:  # fmt: skip
    """The hard brakes of other vehicles that followed a conflict with the ego, one per braking run.

    A hard brake is a run of consecutive steps at which a vehicle's ``braking`` exceeds ``BRAKE_THRESHOLD``. It is
    forced when at one of its steps the ego's centre was ahead of the vehicle's along its heading (highway-env's IDM
    brakes only for a car ahead of it; one it has passed is no cause) and the vehicle had a conflict with the ego at
    some step from ``CONFLICT_WINDOW`` before that step's braking window began up to the step: its
    ``time_to_collision_into_ego`` was under ``CONFLICT_TTC``, or the ego led it within its desired gap (``led``, or
    from the tracks ``ego_leads_within_gap``), or it was to yield to the ego (``yields``). A conflict the vehicle was
    in from its first frame on is the spawn's and counts only once it has ended (``_spawned_in_conflict``).

    :param gap: the others' IDM desired gap, for ``ego_leads_within_gap`` (without ``led``)
    :param led: (A, T) where the simulator's driver j had the ego as its front vehicle within its desired gap
        (``interactions.led_by_ego``); None: judged from the tracks (``ego_leads_within_gap``)
    :param yields: (A, T) where the road's rules had vehicle j yield to the ego (highway-env's ``RegulatedRoad``);
        None: no such rules
    :param crashed: (A, T) where vehicle j had crashed: highway-env stops a crashed car within a step, which is no
        brake; a braking window holding such a step is not counted
    :return: one dict per forced brake: the vehicle's row ``agent``, its first hard ``step`` and how many ``steps``,
        its ``peak_deceleration`` [m/s^2] and which ``conflicts`` preceded it ("ttc", "leader", "yield")
    """
    lag, lead = max(1, int(round(BRAKE_WINDOW / dt))), int(round(CONFLICT_WINDOW / dt))
    decel = braking(others, valid, dt)
    hard = np.nan_to_num(decel, nan=0.0) > BRAKE_THRESHOLD
    if crashed is not None and crashed.any():
        padded = np.concatenate([np.zeros((len(crashed), lag), dtype=bool), crashed], axis=1)
        hard &= ~np.lib.stride_tricks.sliding_window_view(padded, lag + 1, axis=-1).any(axis=-1)
    rows = np.nonzero(hard.any(axis=1))[0]
    if not len(rows):
        return []
    sizes = np.asarray(other_sizes, dtype=float).reshape(-1, 2)[rows]
    leader = ego_leads_within_gap(ego, others, valid, gap, rows) if led is None else np.asarray(led, dtype=bool)[rows]
    near_miss = time_to_collision_into_ego(ego, ego_size, others[rows], sizes, valid[rows]) < CONFLICT_TTC
    conflicts = {"ttc": near_miss, "leader": leader}
    if yields is not None:
        conflicts["yield"] = np.asarray(yields, dtype=bool)[rows]
    spawned = _spawned_in_conflict(np.logical_or.reduce(list(conflicts.values())), valid[rows])
    heading = np.stack([np.cos(others[rows, :, 4]), np.sin(others[rows, :, 4])], -1)
    facing = np.einsum("atd,atd->at", ego[None, :, :2] - others[rows, :, :2], heading) > 0.0  # the ego's centre ahead
    # At each step: a conflict at some step from lag + lead steps before it up to it, and the ego ahead now.
    padding = np.zeros((len(rows), lag + lead), dtype=bool)
    recent = {}
    for kind, mask in conflicts.items():
        held = np.concatenate([padding, mask & ~spawned], axis=1)
        recent[kind] = np.lib.stride_tricks.sliding_window_view(held, lag + lead + 1, axis=-1).any(axis=-1) & facing
    events = []
    for i, j in enumerate(rows):
        for first, last in _runs(hard[j]):
            why = [kind for kind, mask in recent.items() if mask[i, first : last + 1].any()]
            if why:
                peak = float(np.max(decel[j, first : last + 1]))
                events.append({"agent": int(j), "step": int(first), "steps": int(last - first + 1),
                               "peak_deceleration": peak, "conflicts": why})  # fmt: skip
    return events


def driving_metrics(
    ego: np.ndarray, others: np.ndarray, valid: np.ndarray, dt: float, *, sizes: tuple, at_fault_collision: bool = False,
    agent_ids=None, gap: FollowingGap = FollowingGap(), led: np.ndarray | None = None, yields: np.ndarray | None = None,
    crashed: np.ndarray | None = None, ttc: np.ndarray | None = None,
) -> dict:  # fmt: skip
    """Speed, distance, comfort and safety margins of one episode's ego track, and the hard brakes it forced on others.

    :param sizes: the ego's (length, width) and the others' (A, 2) [m] (the recorder's sizes)
    :param at_fault_collision: the episode ended in a collision the ego caused (its TTC is 0 at that step)
    :param agent_ids: the others' (A,) ids, which name them in ``forced_brake_events`` (default: their rows)
    :param gap, led, yields, crashed: ``forced_brakes``'s (the others' IDM gap; (A, T) masks: led by the ego, yielding to it, crashed)
    :param ttc: ``time_to_collision`` of these tracks, where the caller has it already (None: worked out here)
    """
    if ego.ndim != 2 or ego.shape[1] != 5 or len(ego) == 0:
        raise ValueError(f"ego states must have shape (T, 5) with T >= 1, got {ego.shape}")
    if others.shape[1:] != ego.shape or valid.shape != others.shape[:2]:
        raise ValueError(f"others {others.shape} and valid {valid.shape} do not match the ego's {ego.shape}")
    ego_size, other_sizes = np.asarray(sizes[0], dtype=float), np.asarray(sizes[1], dtype=float)
    if ego_size.shape != (2,) or other_sizes.shape != (len(others), 2):
        raise ValueError(f"sizes must be the ego's (length, width) and the others' ({len(others)}, 2), got {ego_size.shape} and {other_sizes.shape}")
    for name, mask in (("led", led), ("yields", yields), ("crashed", crashed)):
        if mask is not None and np.shape(mask) != valid.shape:
            raise ValueError(f"{name} must have the others' shape {valid.shape}, got {np.shape(mask)}")
    names = np.arange(len(others)) if agent_ids is None else np.asarray(agent_ids)
    if names.shape != (len(others),):
        raise ValueError(f"agent_ids must name the {len(others)} others, got shape {names.shape}")
    if ttc is None:
        ttc = time_to_collision(ego, ego_size, others, other_sizes, valid, at_fault_collision=at_fault_collision)
    elif np.shape(ttc) != (len(ego),):
        raise ValueError(f"ttc must have one value per ego state, shape ({len(ego)},), got {np.shape(ttc)}")
    events = forced_brakes(ego, ego_size, others, other_sizes, valid, dt, gap=gap, led=led, yields=yields, crashed=crashed)
    return {
        "mean_speed": float(speeds(ego).mean()),
        "distance": distance_travelled(ego),
        "rms_jerk": rms_jerk(ego, dt),
        "max_lateral_acceleration": max_lateral_acceleration(ego, dt),
        **ttc_summary(ttc),
        "min_gap": min_gap(ego, others, valid, (float(ego_size[0]), other_sizes[:, 0])),
        "forced_brakes": len(events),
        "forced_brake": bool(events),
        "forced_brake_events": [{**event, "agent": int(names[event["agent"]])} for event in events],
    }


def wilson_interval(rate: float, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a rate seen over ``n`` episodes (sane at 0 % and 100 %, unlike rate +- 2 SE)."""
    if n <= 0:
        return rate, rate
    centre = (rate + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(rate * (1 - rate) / n + z * z / (4 * n * n))
    # The interval holds the rate itself: at 0 % and 100 % rounding would put a bound a hair beyond it.
    return min(rate, max(0.0, centre - half)), max(rate, min(1.0, centre + half))
