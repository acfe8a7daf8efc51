import numpy as np
import pytest

from tnt_plan.evaluate.loop.metrics import (
    TTC_BOUND,
    TTC_HORIZON,
    TTC_TIME_STEP,
    driving_metrics,
    max_lateral_acceleration,
    min_gap,
    rms_jerk,
    time_to_collision,
    ttc_summary,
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
