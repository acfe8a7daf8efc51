import numpy as np
import pytest

from tnt_plan.evaluate.loop.metrics import (
    TTC_BOUND,
    TTC_HORIZON,
    TTC_TIME_STEP,
    braking,
    driving_metrics,
    forced_brakes,
    max_lateral_acceleration,
    min_gap,
    rms_jerk,
    time_to_collision,
    time_to_collision_into_ego,
    ttc_summary,
    wilson_interval,
)

DT = 0.1


def straight(x0, speed, steps=50, y=0.0):
    t = np.arange(steps) * DT
    states = np.zeros((steps, 5))
    states[:, 0] = x0 + speed * t
    states[:, 1] = y
    states[:, 2] = speed
    return states


def test_jerk_zero_for_constant_acceleration_and_known_for_a_jerk_ramp():
    t = np.arange(60) * DT
    states = np.zeros((60, 5))
    states[:, 2] = 10 + 2.0 * t  # constant acceleration
    assert rms_jerk(states, DT) == pytest.approx(0.0, abs=1e-9)
    states[:, 2] = 10 + 0.5 * 3.0 * t**2  # jerk 3 m/s^3
    assert rms_jerk(states, DT) == pytest.approx(3.0, rel=1e-6)


def test_lateral_acceleration_on_a_circle():
    radius, speed = 50.0, 10.0
    heading = np.arange(100) * DT * speed / radius
    states = np.zeros((100, 5))
    states[:, 2], states[:, 3], states[:, 4] = speed * np.cos(heading), speed * np.sin(heading), heading
    assert max_lateral_acceleration(states, DT) == pytest.approx(speed**2 / radius, rel=1e-6)


CARS = (5.0, np.array([5.0]))  # ego and other lengths [m]: highway-env's cars


def test_gap_to_a_slower_car_ahead():
    ego = straight(0.0, 20.0)
    lead = straight(30.0, 10.0)[None]
    valid = np.ones((1, 50), dtype=bool)
    # The bumper gap closes from 25 m at 10 m/s: after 9 steps (0.9 s) it is 16 m.
    assert min_gap(ego[:10], lead[:, :10], valid[:, :10], CARS) == pytest.approx(16.0)
    # Driving through the car is an overlap: a negative gap.
    assert min_gap(ego, lead, valid, CARS) == pytest.approx(-5.0)


def test_gaps_use_the_vehicles_own_lengths():
    ego = straight(0.0, 20.0)
    lead = straight(30.0, 20.0)[None]
    valid = np.ones((1, 50), dtype=bool)
    assert min_gap(ego, lead, valid, CARS) == pytest.approx(25.0)
    assert min_gap(ego, lead, valid, (5.0, np.array([12.0]))) == pytest.approx(30.0 - 8.5), "a truck ahead: half of 5 m + half of 12 m"


def test_neighbour_lane_and_opening_gaps_do_not_count():
    ego = straight(0.0, 20.0)
    beside = straight(2.0, 20.0, y=4.0)[None]  # next lane, alongside
    faster_ahead = straight(20.0, 30.0)[None]  # pulling away
    valid = np.ones((1, 50), dtype=bool)
    assert min_gap(ego, beside, valid, CARS) == float("inf")
    assert min_gap(ego, faster_ahead, valid, CARS) == pytest.approx(15.0)
    invalid = np.zeros((1, 50), dtype=bool)
    assert min_gap(ego, straight(10.0, 20.0)[None], invalid, CARS) == float("inf")


BOX = (5.0, 2.0)  # highway-env's cars: length and width [m]
ONE = np.ones((1, 50), dtype=bool)


def car(x, y, vx, vy, steps=50):
    """States of a car driving at a constant velocity, heading along it (or along x when it stands)."""
    t = np.arange(steps) * DT
    states = np.zeros((steps, 5))
    states[:, 0], states[:, 1], states[:, 2], states[:, 3] = x + vx * t, y + vy * t, vx, vy
    states[:, 4] = np.arctan2(vy, vx) if (vx or vy) else 0.0
    return states


def ttc(ego, *others, sizes=None, **kwargs):
    others = np.array(others).reshape(-1, len(ego), 5)
    sizes = np.tile(BOX, (len(others), 1)) if sizes is None else np.asarray(sizes)
    return time_to_collision(ego, BOX, others, sizes, np.ones(others.shape[:2], dtype=bool), **kwargs)


def test_ttc_is_the_first_projected_contact_on_nuplans_grid():
    ego = straight(0.0, 20.0)
    # The bumpers are 25 m apart and close at 10 m/s: contact in 2.5 s, one step later 2.4 s, ...
    result = ttc(ego, straight(30.0, 10.0))
    assert result[0] == pytest.approx(2.5) and result[1] == pytest.approx(2.4) and result[16] == pytest.approx(0.9)
    assert result[16] < TTC_BOUND < result[15]
    # The first grid time at or after the contact: 0.84 s is found at 0.9 s (nuPlan tests every 0.1 s).
    assert ttc(straight(0.0, 20.0, steps=1), straight(13.4, 10.0, steps=1))[0] == pytest.approx(0.9)
    # Contact later than the horizon's last test (2.9 s) is no time to collision: infinite, as in nuPlan.
    assert ttc(straight(0.0, 20.0, steps=1), straight(34.5, 10.0, steps=1))[0] == float("inf")  # contact at 2.95 s
    assert ttc(straight(0.0, 20.0, steps=1), straight(33.5, 10.0, steps=1))[0] == pytest.approx(2.9)
    assert TTC_HORIZON == 3.0 and TTC_TIME_STEP == 0.1 and TTC_BOUND == 0.95


def test_what_never_closes_has_no_time_to_collision():
    ego = straight(0.0, 20.0)
    assert np.isinf(ttc(ego, straight(20.0, 30.0))).all(), "pulling away"
    assert np.isinf(ttc(ego, straight(2.0, 20.0, y=4.0))).all(), "alongside in the next lane"
    assert np.isinf(ttc(ego, straight(-30.0, 40.0))).all(), "closing from behind: nuPlan leaves out the vehicles behind the ego"
    assert ttc(straight(0.0, 20.0, steps=1), car(200.0, 0.0, -20.0, 0.0, steps=1))[0] == float("inf"), "oncoming, 200 m off: not within 3 s"
    standing = straight(0.0, 0.0)
    assert np.isinf(ttc(standing, straight(20.0, -10.0))).all(), "a stopped ego has none (nuPlan), whatever comes at it"
    assert np.isinf(time_to_collision(ego, BOX, np.zeros((0, 50, 5)), np.zeros((0, 2)), np.zeros((0, 50), dtype=bool))).all()
    invalid = np.zeros((1, 50), dtype=bool)
    assert np.isinf(time_to_collision(ego, BOX, straight(30.0, 10.0)[None], np.array([BOX]), invalid)).all(), "unseen vehicles do not count"


def test_ttc_projects_rectangles_not_lanes():
    ego = car(0.0, 0.0, 10.0, 0.0, steps=1)
    # A car crossing from the right reaches the ego's path as the ego does: both centres at (20, 0) after 2 s.
    crossing = car(20.0, -20.0, 0.0, 10.0, steps=1)
    assert 1.0 < ttc(ego, crossing)[0] < 2.0, "their corners meet before their centres"
    late = car(20.0, -40.0, 0.0, 10.0, steps=1)  # 2 s behind: the ego is long past
    assert ttc(ego, late)[0] == float("inf")
    # A truck: its own length and width count.
    assert ttc(ego, car(27.5, 0.0, 0.0, 0.0, steps=1), sizes=[(12.0, 2.5)])[0] == pytest.approx(1.9)  # bumpers 19 m apart


def test_touching_is_a_collision_not_a_time_to_one():
    ego = straight(0.0, 20.0)
    into = straight(4.0, 10.0)  # overlapping from step 0 on
    assert np.isinf(ttc(ego, into)).all(), "a vehicle the ego touches is left out from then on (nuPlan)"
    result = ttc(ego, straight(30.0, 10.0), at_fault_collision=True)
    assert result[-1] == 0.0 and result[0] == pytest.approx(2.5), "an at-fault collision is a TTC of 0 at its step"


def _corners(state, size):
    c, s = np.cos(state[4]), np.sin(state[4])
    half = 0.5 * np.asarray(size)
    local = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]]) * half
    return state[:2] + local @ np.array([[c, s], [-s, c]])


def _overlap(a, b):
    """Two convex polygons overlap unless one of their edges' normals separates them."""
    for poly in (a, b):
        for i in range(len(poly)):
            edge = poly[(i + 1) % len(poly)] - poly[i]
            normal = np.array([-edge[1], edge[0]])
            pa, pb = a @ normal, b @ normal
            if pa.max() < pb.min() or pb.max() < pa.min():
                return False
    return True


def test_the_closed_form_finds_what_testing_nuplans_grid_finds():
    """Random scenes against nuPlan's loop: both boxes moved to each grid time and tested, the first overlap kept."""
    rng = np.random.default_rng(0)
    grid = np.arange(TTC_TIME_STEP, TTC_HORIZON, TTC_TIME_STEP)
    found = 0
    for _ in range(300):
        ego = np.array([0.0, 0.0, *rng.normal(0, 8, 2), 0.0])
        ego[4] = np.arctan2(ego[3], ego[2])
        other = np.array([*rng.uniform(-25, 25, 2), *rng.normal(0, 8, 2), rng.uniform(-np.pi, np.pi)])
        sizes = rng.uniform([3.0, 1.5], [12.0, 3.0], (2, 2))
        got = time_to_collision(ego[None], sizes[0], other[None, None], sizes[1:], np.ones((1, 1), dtype=bool))[0]
        expected = np.inf
        if not _overlap(_corners(ego, sizes[0]), _corners(other, sizes[1])):
            heading = np.array([np.cos(ego[4]), np.sin(ego[4])])
            offset = other[:2] - ego[:2]
            if offset @ heading >= np.cos(np.radians(150)) * np.linalg.norm(offset):
                for t in grid:
                    moved_ego, moved_other = ego.copy(), other.copy()
                    moved_ego[:2] += t * ego[2:4]
                    moved_other[:2] += t * other[2:4]
                    if _overlap(_corners(moved_ego, sizes[0]), _corners(moved_other, sizes[1])):
                        expected = t
                        break
        assert got == pytest.approx(expected), (ego, other, sizes)
        found += np.isfinite(expected)
    assert found > 20, "the random scenes hold contacts to find"


def test_ttc_summary_counts_the_steps_under_the_bound():
    summary = ttc_summary(np.array([np.inf, 2.0, 0.9, 0.5, np.inf]))
    assert summary == {"min_ttc": 0.5, "ttc_below_bound_step_share": pytest.approx(0.4)}
    assert ttc_summary(np.full(4, np.inf)) == {"min_ttc": None, "ttc_below_bound_step_share": 0.0}, "None: no contact within the horizon"


def test_ttc_of_a_long_dense_episode_is_cheap():
    import time

    rng = np.random.default_rng(1)
    steps, count = 300, 50
    ego = straight(0.0, 25.0, steps=steps)
    others = np.stack([straight(x, v, steps=steps, y=y) for x, v, y in zip(rng.uniform(-200, 400, count), rng.uniform(15, 30, count),
                                                                          rng.choice([0.0, 4.0, 8.0, 12.0], count))])  # fmt: skip
    valid = np.ones((count, steps), dtype=bool)
    time_to_collision(ego, BOX, others, np.tile(BOX, (count, 1)), valid)
    started = time.perf_counter()
    time_to_collision(ego, BOX, others, np.tile(BOX, (count, 1)), valid)
    assert time.perf_counter() - started < 0.1, "a few ms on a laptop; tens of ms is the budget"


def test_driving_metrics_summary_and_bad_shapes():
    ego = straight(0.0, 20.0)
    none = (np.zeros((0, 50, 5)), np.zeros((0, 50), dtype=bool))
    result = driving_metrics(ego, *none, DT, sizes=(BOX, np.zeros((0, 2))))
    assert result["mean_speed"] == pytest.approx(20.0) and result["distance"] == pytest.approx(20.0 * 4.9)
    assert result["min_ttc"] is None and result["ttc_below_bound_step_share"] == 0.0 and result["min_gap"] == float("inf")
    lead = driving_metrics(ego, straight(30.0, 10.0)[None], ONE, DT, sizes=(BOX, np.array([BOX])))
    assert lead["min_ttc"] == pytest.approx(0.1) and lead["min_gap"] == pytest.approx(-5.0)
    assert lead["ttc_below_bound_step_share"] == pytest.approx(np.mean(ttc(ego, straight(30.0, 10.0)) < TTC_BOUND))
    with pytest.raises(ValueError, match="ego"):
        driving_metrics(ego[:, :4], *none, DT, sizes=(BOX, np.zeros((0, 2))))
    with pytest.raises(ValueError, match="sizes"):
        driving_metrics(ego, straight(30.0, 10.0)[None], ONE, DT, sizes=(5.0, np.array([5.0])))


def drive(x0, y0, speeds, lateral=None):
    """States of a car from (x0, y0) at the given speeds along x (one per step), its y following ``lateral`` (one per
    step, default y0), heading along its velocity (backwards when reversing): positions integrated from the speeds."""
    speeds = np.asarray(speeds, dtype=float)
    y = np.full(len(speeds), y0) if lateral is None else np.asarray(lateral, dtype=float)
    states = np.zeros((len(speeds), 5))
    states[:, 0] = x0 + np.concatenate([[0.0], np.cumsum(speeds[:-1]) * DT])
    states[:, 1] = y
    vy = np.gradient(y, DT)
    states[:, 2], states[:, 3] = speeds, vy
    states[:, 4] = np.arctan2(vy, np.abs(speeds))
    return states


def braking_follower(deceleration, start=20, duration=20, steps=80, speed=20.0):
    """A car at x = 0 in lane y = 0 at ``speed``, braking at ``deceleration`` from step ``start`` for ``duration`` steps."""
    t = np.arange(steps)
    braking = np.clip(t - start, 0, duration) * DT * deceleration
    return drive(0.0, 0.0, speed - braking)


def cut_in(x0, steps=80, speed=18.0, out=None):
    """The ego from the next lane (y = 4) into lane 0 between steps 5 and 15, ``x0`` ahead of the follower (and back
    out over the 10 steps from ``out``)."""
    t = np.arange(steps)
    lateral = 4.0 * (1 - np.clip((t - 5) / 10, 0, 1))
    if out is not None:
        lateral += 4.0 * np.clip((t - out) / 10, 0, 1)
    return drive(x0, 4.0, np.full(steps, speed), lateral)


def forced(ego, *others, **kwargs):
    others = np.stack(others)
    return forced_brakes(ego, BOX, others, np.tile(BOX, (len(others), 1)), np.ones(others.shape[:2], dtype=bool), DT, **kwargs)


def test_a_follower_braking_hard_right_after_the_ego_cut_in_is_one_forced_brake():
    events = forced(cut_in(15.0), braking_follower(4.0))
    assert len(events) == 1, events
    event = events[0]
    assert event["agent"] == 0 and event["conflicts"] == ["leader"], "15 m ahead at 18 m/s: within its 40 m IDM gap, no TTC"
    assert event["peak_deceleration"] == pytest.approx(4.0)
    # braking at 4 m/s^2 over steps 21-40: the 0.5 s window up to a step sheds more than 1.5 m/s at steps 24 to 41
    assert event["step"] == 24 and event["steps"] == 18


def test_no_forced_brake_far_from_the_ego_or_when_braking_gently():
    assert forced(cut_in(100.0), braking_follower(4.0)) == [], "the same braking with the ego 100 m ahead: not within its gap"
    assert forced(cut_in(15.0), braking_follower(2.5)) == [], "2.5 m/s^2 is not a hard brake"
    # The ego cuts in and back out (in the follower's lane band over steps 10-30): a brake whose 0.5 s window begins
    # within 2 s of that is forced, one 3 s later is not.
    assert len(forced(cut_in(15.0, out=25), braking_follower(4.0, start=40))) == 1
    assert forced(cut_in(15.0, out=25), braking_follower(4.0, start=60)) == [], "no conflict in the 2.5 s before its first hard step"
    behind = drive(-30.0, 0.0, np.full(80, 18.0))
    led = np.zeros((1, 80), dtype=bool)
    led[0, 10:20] = True  # a conflict just before, as the simulator saw it ...
    assert len(forced(cut_in(15.0), braking_follower(4.0), led=led)) == 1
    assert forced(behind, braking_follower(4.0), led=led) == [], "... but the ego is behind the braking car: no cause"


def test_a_long_braking_run_counts_once_and_two_runs_twice():
    ego = cut_in(15.0, steps=120)
    long = braking_follower(3.5, start=20, duration=50, steps=120, speed=25.0)  # 5 s at 3.5 m/s^2
    events = forced(ego, long)
    assert len(events) == 1 and events[0]["steps"] > 45
    speeds = np.full(120, 20.0)
    speeds[20:] -= 0.4 * np.clip(np.arange(100), 0, 10)  # 1 s at 4 m/s^2
    speeds[40:] -= 0.4 * np.clip(np.arange(80), 0, 10)  # after 1 s of coasting, another
    assert len(forced(ego, drive(0.0, 0.0, speeds))) == 2


def test_braking_is_the_forward_speed_shed_over_half_a_second():
    speeds = np.concatenate([np.full(10, 3.0), 3.0 - 0.6 * np.arange(1, 11), np.full(10, -3.0)])  # 3 m/s to -3 at 6 m/s^2
    rate = braking(drive(0.0, 0.0, speeds)[None], np.ones((1, 30), dtype=bool), DT)[0]
    assert np.isnan(rate[:5]).all() and rate[5:10] == pytest.approx(0.0)
    assert rate[14] == pytest.approx(6.0), "3 m/s shed in 0.5 s, to a stop"
    assert rate[17] == pytest.approx(1.2 / 0.5) and rate[20] == pytest.approx(0.0), "reversing (highway-env's IDM does) is no brake"


def test_a_single_step_spike_is_not_a_hard_brake():
    speeds = np.full(80, 20.0)
    speeds[25:] -= 0.6  # one 0.1 s step at 6 m/s^2 (highway-env's IDM limit), then steady
    assert forced(cut_in(15.0), drive(0.0, 0.0, speeds)) == []
    speeds[26:] -= 1.2  # two more: 1.8 m/s shed within 0.5 s
    assert len(forced(cut_in(15.0), drive(0.0, 0.0, speeds))) == 1


def test_a_crossing_ego_is_a_conflict_by_its_time_to_collision_seen_from_the_other():
    # The ego crosses the other's path from the side, 18 m ahead of it, at 8 m/s; the other brakes at 5 m/s^2 from step 10.
    ego = drive(18.0, -14.0, np.zeros(60), lateral=-14.0 + np.arange(60) * DT * 8.0)
    ego[:, 2], ego[:, 3], ego[:, 4] = 0.0, 8.0, np.pi / 2
    other = braking_follower(5.0, start=10, duration=15, steps=60, speed=8.0)
    into_ego = time_to_collision_into_ego(ego, BOX, other[None], np.array([BOX]), np.ones((1, 60), dtype=bool))[0]
    assert into_ego[0] == pytest.approx(1.9) and into_ego[10] == pytest.approx(0.9), "its boxes meet the ego's at constant velocity"
    not_led = np.zeros((1, 60), dtype=bool)  # the simulator's driver did not have the ego as its front vehicle
    events = forced(ego, other, led=not_led)
    assert len(events) == 1 and events[0]["conflicts"] == ["ttc"], "under 0.95 s from step 10 on"
    late = drive(30.0, -14.0, np.zeros(60), lateral=-14.0 + np.arange(60) * DT * 8.0)
    late[:, 2], late[:, 3], late[:, 4] = 0.0, 8.0, np.pi / 2
    assert forced(late, other, led=not_led) == [], "30 m ahead: its time to collision never falls under 0.95 s"


def test_time_to_collision_into_the_ego_swaps_the_roles():
    stopped = straight(0.0, 0.0)
    coming = straight(-30.0, 10.0)  # closes from behind on a stopped ego: contact in 2.5 s
    valid = np.ones((1, 50), dtype=bool)
    assert np.isinf(time_to_collision(stopped, BOX, coming[None], np.array([BOX]), valid)).all(), "a stopped ego has none"
    into = time_to_collision_into_ego(stopped, BOX, coming[None], np.array([BOX]), valid)[0]
    assert into[0] == pytest.approx(2.5) and into[16] == pytest.approx(0.9), "the follower's own TTC into the ego"
    ahead = straight(30.0, 10.0)  # the ego behind a car it closes on: the car's view has the ego behind it
    assert np.isinf(time_to_collision_into_ego(straight(0.0, 20.0), BOX, ahead[None], np.array([BOX]), valid)).all()


def test_simulator_masks_say_who_was_led_yielded_or_crashed():
    far = cut_in(100.0)
    follower = braking_follower(4.0)
    led = np.zeros((1, 80), dtype=bool)
    led[0, 10:20] = True  # the simulator's driver had the ego as its front vehicle within its gap
    assert forced(far, follower, led=led)[0]["conflicts"] == ["leader"], "led replaces the tracks' lane band"
    yields = np.zeros((1, 80), dtype=bool)
    yields[0, 15] = True
    assert forced(far, follower, led=np.zeros((1, 80), dtype=bool), yields=yields)[0]["conflicts"] == ["yield"]
    crashed = np.zeros((1, 80), dtype=bool)
    crashed[0, 18:] = True  # highway-env stops a crashed car: no brake
    assert forced(cut_in(15.0), follower, crashed=crashed) == []
    spawned = np.zeros((1, 80), dtype=bool)
    spawned[0, :30] = True  # in conflict from its first frame on: the spawn's, not the ego's
    assert forced(far, follower, led=spawned) == []


def test_driving_metrics_count_the_forced_brakes():
    follower, seen, sizes = braking_follower(4.0)[None], np.ones((1, 80), dtype=bool), (BOX, np.array([BOX]))
    result = driving_metrics(cut_in(15.0), follower, seen, DT, sizes=sizes, agent_ids=[7])
    assert result["forced_brakes"] == 1 and result["forced_brake"] is True and result["forced_brake_events"][0]["agent"] == 7
    calm = driving_metrics(cut_in(100.0), follower, seen, DT, sizes=sizes)
    assert calm["forced_brakes"] == 0 and calm["forced_brake"] is False and calm["forced_brake_events"] == []
    with pytest.raises(ValueError, match="yields"):
        driving_metrics(cut_in(15.0), follower, seen, DT, sizes=sizes, yields=np.zeros((1, 3)))


@pytest.mark.parametrize("n", [1, 50, 100, 1000])
def test_wilson_intervals_hold_the_rate_at_0_and_100_percent(n):
    for rate in (0.0, 1.0, 0.5):
        low, high = wilson_interval(rate, n)
        assert 0.0 <= low <= rate <= high <= 1.0
    assert wilson_interval(0.0, n)[1] > 0 and wilson_interval(1.0, n)[0] < 1, "no certainty from finitely many episodes"
