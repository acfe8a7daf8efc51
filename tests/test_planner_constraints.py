"""Collision-constraint generation: geometry, probability weighting, time alignment, validation."""

from dataclasses import replace

import numpy as np
import pytest

from planner.config import CollisionSettings
from planner.constraints import collision_constraints, rank_within_step, separating_half_planes
from planner.modes import ForecastModes, prune_modes, stack_modes, validate_forecasts
from tnt_plan.forecast import AgentForecast
from tnt_plan.scene import Lane, Scene

N, DT = 30, 0.1
SIZE = np.array([5.0, 2.0])
# No merging and full follower weight unless a test asks: one row per (mode, step).
DEFAULTS = CollisionSettings(margin=0.0, gate=8.0, hard_probability=0.5, soft_weight=500.0, hard_weight=1.0e4, merge_angle=0.0, follower_factor=1.0)


# -- independent geometry (no planner code) ---------------------------------------------------


def corners(centre, heading, size=SIZE):
    u = np.array([np.cos(heading), np.sin(heading)])
    v = np.array([-np.sin(heading), np.cos(heading)])
    half_l, half_w = size / 2
    return np.array([centre + sx * half_l * u + sy * half_w * v for sx, sy in [(1, 1), (1, -1), (-1, -1), (-1, 1)]])


def overlap(a, b):
    """Separating-axis test for two convex polygons (corner arrays)."""
    for polygon in (a, b):
        for i in range(len(polygon)):
            edge = polygon[(i + 1) % len(polygon)] - polygon[i]
            axis = np.array([-edge[1], edge[0]])
            pa, pb = a @ axis, b @ axis
            if pa.max() < pb.min() or pb.max() < pa.min():
                return False
    return True


def distance(a, b):
    """Distance between two disjoint convex polygons: the smallest vertex-to-edge distance."""
    best = np.inf
    for p, q in ((a, b), (b, a)):
        for point in p:
            for i in range(len(q)):
                s, e = q[i], q[(i + 1) % len(q)]
                t = np.clip(np.dot(point - s, e - s) / np.dot(e - s, e - s), 0, 1)
                best = min(best, np.linalg.norm(point - (s + t * (e - s))))
    return best


# -- helpers ----------------------------------------------------------------------------------


def make_scene(agents: dict, ego=(0.0, 0.0, 20.0, 0.0, 0.0)):
    ids = [0, *agents]
    history = np.zeros((len(ids), 11, 5))
    history[0, :] = ego
    for row, state in enumerate(agents.values(), start=1):
        history[row, :] = state
    lane = Lane("a:b:0", np.stack([np.arange(-50.0, 200.0), np.zeros(250)], axis=1), 4.0)
    return Scene(0.0, DT, np.array(ids), 0, history, np.ones(history.shape[:2], bool), np.tile(SIZE, (len(ids), 1)), [lane])


def constant_velocity(state, steps=N):
    t = np.arange(1, steps + 1)[:, None] * DT
    return np.asarray(state[:2]) + t * np.asarray(state[2:4])


def single_modes(centres, headings, probability=1.0, agent_id=1):
    """ForecastModes of one agent, one mode, given its centre and heading at every step."""
    centres = np.asarray(centres, dtype=float)
    return ForecastModes(
        agent_id=np.array([agent_id]),
        mode=np.array([0]),
        probability=np.array([probability]),
        positions=centres[None],
        headings=np.asarray(headings, dtype=float)[None],
        size=SIZE[None],
        start=centres[None, 0],
    )


def ego_straight(speed=20.0, steps=N):
    positions = np.stack([np.arange(steps + 1) * DT * speed, np.zeros(steps + 1)], axis=1)
    return positions, np.zeros(steps + 1)


# -- geometry ---------------------------------------------------------------------------------

PLACEMENTS = {
    "ahead": ((9.0, 0.0), 0.0, 0.0),
    "behind": ((-8.0, 0.5), 0.0, 0.1),
    "beside": ((0.5, 3.8), 0.0, 0.0),
    "beside rotated": ((1.0, -3.5), 0.3, -0.4),
    "diagonal": ((6.5, 3.5), 0.2, 1.0),
    "crossing": ((0.0, 6.0), 0.0, np.pi / 2),
    "oncoming": ((10.0, 2.5), 0.0, np.pi),
    "rotated ego": ((4.0, 5.0), 1.2, -0.7),
}


@pytest.mark.parametrize("name", list(PLACEMENTS))
def test_half_plane_separates_at_the_linearisation_point(name):
    offset_point, ego_heading, agent_heading = PLACEMENTS[name]
    agent = np.array(offset_point)
    normal, clearance = separating_half_planes(
        (np.zeros(2) - agent)[None], np.array([ego_heading]), SIZE, np.array([agent_heading]), SIZE[None]
    )
    normal, clearance = normal[0], clearance[0]
    ego_box, agent_box = corners(np.zeros(2), ego_heading), corners(agent, agent_heading)
    assert not overlap(ego_box, agent_box)
    # The clearance is the exact distance between the two rectangles, and n points agent -> ego.
    assert clearance == pytest.approx(distance(ego_box, agent_box), abs=1e-6)
    assert np.linalg.norm(normal) == pytest.approx(1.0)
    assert normal @ (np.zeros(2) - agent) > 0
    # Every ego position the half-plane admits keeps the rectangles apart (at the frozen heading).
    rng = np.random.default_rng(0)
    offset = normal @ agent + (normal @ (np.zeros(2) - agent) - clearance)  # n . p >= offset, margin 0
    samples = agent + rng.uniform(-12, 12, size=(400, 2))
    admitted = samples[samples @ normal >= offset + 1e-9]
    assert len(admitted) > 50
    assert not any(overlap(corners(p, ego_heading), agent_box) for p in admitted)


@pytest.mark.parametrize("name", list(PLACEMENTS))
def test_points_inside_violate_and_far_points_satisfy(name):
    offset_point, ego_heading, agent_heading = PLACEMENTS[name]
    agent = np.array(offset_point)
    ego_positions = np.zeros((2, 2))
    modes = single_modes([agent], [agent_heading])
    rows = collision_constraints(ego_positions, np.full(2, ego_heading), SIZE, modes, settings=DEFAULTS)
    assert rows.count == 1 and rows.step[0] == 1
    assert rows.satisfied(ego_positions)[0]
    inside = corners(agent, agent_heading, SIZE * 0.95)
    for point in [agent, *inside]:
        assert not rows.satisfied(np.stack([np.zeros(2), point]))[0]
    far = np.stack([np.zeros(2), 60.0 * rows.normal[0]])
    assert rows.satisfied(far)[0]


def test_overlapping_rectangles_give_the_penetration_depth():
    # Side by side, 1.5 m apart centre to centre: the 2 m wide boxes overlap by 0.5 m.
    normal, clearance = separating_half_planes(np.array([[0.0, -1.5]]), np.zeros(1), SIZE, np.zeros(1), SIZE[None])
    assert clearance[0] == pytest.approx(-0.5)
    np.testing.assert_allclose(normal[0], [0.0, -1.0], atol=1e-9)


def test_margin_shifts_the_half_plane():
    modes = single_modes([[10.0, 0.0]], [0.0])
    base = collision_constraints(np.zeros((2, 2)), np.zeros(2), SIZE, modes, settings=DEFAULTS)
    wide = collision_constraints(np.zeros((2, 2)), np.zeros(2), SIZE, modes, settings=replace(DEFAULTS, margin=0.5))
    assert wide.offset[0] - base.offset[0] == pytest.approx(0.5)
    assert base.clearance[0] == pytest.approx(5.0)  # 10 m centre to centre, 5 m long cars


def test_gate_drops_far_agents():
    modes = single_modes([[40.0, 0.0]], [0.0])
    assert collision_constraints(np.zeros((2, 2)), np.zeros(2), SIZE, modes, settings=DEFAULTS).count == 0
    assert collision_constraints(np.zeros((2, 2)), np.zeros(2), SIZE, modes, settings=replace(DEFAULTS, gate=40.0)).count == 1


# -- probability ------------------------------------------------------------------------------


def test_zero_probability_mode_is_ignored():
    ego, heading = ego_straight()
    agent = (10.0, 4.0, 20.0, 0.0, 0.0)
    stay = constant_velocity(agent)
    cut_in = stay.copy()
    cut_in[:, 1] = np.linspace(4.0, 0.0, N)
    scene = make_scene({1: agent})
    forecasts = {1: AgentForecast(1, np.stack([stay, cut_in]), np.array([1.0, 0.0]))}
    modes = stack_modes(scene, forecasts, N, epsilon=0.0)
    assert modes.mode.tolist() == [0]
    rows = collision_constraints(ego, heading, SIZE, modes, settings=DEFAULTS)
    assert rows.count > 0 and set(rows.mode.tolist()) == {0}
    assert modes.dropped_mass == {1: 0.0}


def test_weights_scale_with_probability_and_hard_above_threshold():
    ego, heading = ego_straight(speed=0.0)
    scene = make_scene({1: (8.0, 0.0, 0.0, 0.0, 0.0), 2: (0.0, 3.5, 0.0, 0.0, 0.0), 3: (0.0, -3.5, 0.0, 0.0, 0.0)})
    hold = lambda x, y: np.tile([x, y], (N, 1))  # noqa: E731
    far = hold(500.0, 500.0)
    forecasts = {
        1: AgentForecast(1, np.stack([hold(8.0, 0.0), far]), np.array([0.6, 0.4])),  # hard
        2: AgentForecast(2, np.stack([far, hold(0.0, 3.5)]), np.array([0.7, 0.3])),  # soft, p = 0.3
        3: AgentForecast(3, np.stack([far, hold(0.0, -3.5)]), np.array([0.9, 0.1])),  # soft, p = 0.1
    }
    rows = collision_constraints(ego, heading, SIZE, stack_modes(scene, forecasts, N, epsilon=0.0), settings=DEFAULTS)
    for agent, probability in [(1, 0.6), (2, 0.3), (3, 0.1)]:
        mine = rows.agent_id == agent
        assert mine.sum() == N  # one row per step, from the near mode only
        np.testing.assert_allclose(rows.probability[mine], probability)
        if probability >= 0.5:
            assert rows.hard[mine].all() and np.allclose(rows.weight[mine], 1.0e4)
        else:
            assert not rows.hard[mine].any() and np.allclose(rows.weight[mine], 500.0 * probability)
    assert rows.weight[rows.agent_id == 2][0] == pytest.approx(3 * rows.weight[rows.agent_id == 3][0])


def test_pruning_keeps_the_likeliest_modes_up_to_one_minus_epsilon():
    p = np.array([0.6, 0.3, 0.08, 0.02])
    assert prune_modes(p, 0.05).tolist() == [True, True, True, False]
    assert prune_modes(p, 0.15).tolist() == [True, True, False, False]
    assert prune_modes(p, 0.0).tolist() == [True, True, True, True]
    assert prune_modes(p, 0.5).tolist() == [True, False, False, False]
    # Order does not matter, p = 0 never survives, and groups are pruned independently.
    assert prune_modes(p[::-1], 0.05).tolist() == [False, True, True, True]
    assert prune_modes(np.array([1.0, 0.0]), 0.0).tolist() == [True, False]
    grouped = prune_modes(np.array([0.6, 0.3, 0.08, 0.02, 0.5, 0.5]), 0.15, group=np.array([0, 0, 0, 0, 1, 1]))
    assert grouped.tolist() == [True, True, False, False, True, True]
    for epsilon in (0.0, 0.05, 0.2, 0.5):
        assert p[prune_modes(p, epsilon)].sum() >= 1 - epsilon - 1e-12


def test_stack_modes_reports_the_pruned_mass():
    scene = make_scene({4: (10.0, 4.0, 10.0, 0.0, 0.0)})
    trajectories = np.stack([constant_velocity((10.0, 4.0 + k, 10.0, 0.0)) for k in range(4)])
    forecasts = {4: AgentForecast(4, trajectories, np.array([0.6, 0.3, 0.08, 0.02]))}
    modes = stack_modes(scene, forecasts, N, epsilon=0.15)
    assert modes.mode.tolist() == [0, 1]
    assert modes.dropped_mass[4] == pytest.approx(0.1)
    np.testing.assert_allclose(modes.start, [[10.0, 4.0]] * 2)


# -- time alignment ---------------------------------------------------------------------------


def test_mode_step_t_constrains_ego_step_t():
    ego, heading = ego_straight(speed=20.0)
    agent_path = np.full((N, 2), 1000.0)
    agent_path[11] = ego[12] + [0.0, 1.0]  # forecast index 11 is t = 12 dt: where the ego is at step 12
    rows = collision_constraints(ego, heading, SIZE, single_modes(agent_path, np.zeros(N)), settings=DEFAULTS)
    assert rows.step.tolist() == [12]
    assert rows.clearance[0] < 0  # overlapping there
    assert not rows.satisfied(ego)[0]


def test_forecasts_longer_than_the_horizon_are_cut():
    scene = make_scene({1: (10.0, 0.0, 5.0, 0.0, 0.0)})
    forecasts = {1: AgentForecast(1, constant_velocity((10.0, 0.0, 5.0, 0.0), steps=50)[None], np.ones(1))}
    modes = stack_modes(scene, validate_forecasts(forecasts, scene, horizon=N, dt=DT), N, epsilon=0.0)
    assert modes.positions.shape == (1, N, 2)
    np.testing.assert_allclose(modes.positions[0, -1], [10.0 + 5.0 * N * DT, 0.0])


def test_headings_follow_the_direction_of_travel():
    scene = make_scene({1: (0.0, 10.0, 0.0, 0.0, 0.3)})
    path = np.stack([np.zeros(N), 10.0 + np.arange(1, N + 1) * 0.5], axis=1)  # moving +y
    path[20:] = path[19]  # then stopped: keeps its last heading
    modes = stack_modes(scene, {1: AgentForecast(1, path[None], np.ones(1))}, N, epsilon=0.0)
    np.testing.assert_allclose(modes.headings[0, :19], np.pi / 2, atol=1e-9)
    np.testing.assert_allclose(modes.headings[0, 20:], np.pi / 2, atol=1e-9)
    parked = stack_modes(scene, {1: AgentForecast(1, np.tile([0.0, 10.0], (1, N, 1)), np.ones(1))}, N, epsilon=0.0)
    np.testing.assert_allclose(parked.headings, 0.3)  # never moved: the scene's heading


# -- several agents, several modes ------------------------------------------------------------


def test_several_agents_with_several_modes():
    ego, heading = ego_straight(speed=20.0)
    agents = {1: (15.0, 0.0, 15.0, 0.0, 0.0), 2: (-3.0, 4.0, 22.0, 0.0, 0.0), 3: (120.0, -4.0, 20.0, 0.0, 0.0)}
    scene = make_scene(agents)
    forecasts = {}
    for agent, state in agents.items():
        base = constant_velocity(state)
        brake = base.copy()
        brake[:, 0] = state[0] + np.cumsum(np.maximum(state[2] - 4.0 * np.arange(1, N + 1) * DT, 0.0)) * DT
        shift = base.copy()
        shift[:, 1] += np.linspace(0.0, -4.0 if state[1] > 0 else 4.0, N)
        forecasts[agent] = AgentForecast(agent, np.stack([base, brake, shift]), np.array([0.6, 0.3, 0.1]))
    modes = stack_modes(scene, forecasts, N, epsilon=0.0)
    assert modes.count == 9
    rows = collision_constraints(ego, heading, SIZE, modes, settings=DEFAULTS)
    assert set(rows.agent_id.tolist()) == {1, 2}  # agent 3 stays 100 m away
    assert {(a, m) for a, m in zip(rows.agent_id, rows.mode)} >= {(1, 0), (1, 1), (2, 0), (2, 2)}
    # Sorted by step, then by clearance; ranks count rows within a step.
    order = np.lexsort((rows.clearance, rows.step))
    np.testing.assert_array_equal(order, np.arange(rows.count))
    rank = rank_within_step(rows.step)
    assert (rank[np.r_[True, rows.step[1:] != rows.step[:-1]]] == 0).all()
    # Ahead of the ego, agent 1's braking mode is closer than its constant-speed mode.
    early = (rows.agent_id == 1) & (rows.step == 5)
    assert set(rows.mode[early].tolist()) >= {0, 1}
    assert rows.mode[early][np.argmin(rows.clearance[early])] == 1


def test_identical_modes_merge_into_one_row_with_their_summed_probability():
    ego, heading = ego_straight(speed=0.0)
    scene = make_scene({1: (8.0, 0.0, 0.0, 0.0, 0.0)})
    hold = np.tile([8.0, 0.0], (N, 1))
    near_hold = hold + [0.3, 0.0]
    forecasts = {1: AgentForecast(1, np.stack([np.full((N, 2), 500.0), hold, near_hold]), np.array([0.4, 0.3, 0.3]))}
    modes = stack_modes(scene, forecasts, N, epsilon=0.0)
    separate = collision_constraints(ego, heading, SIZE, modes, settings=DEFAULTS)
    merged = collision_constraints(ego, heading, SIZE, modes, settings=replace(DEFAULTS, merge_angle=np.deg2rad(15)))
    assert separate.count == 2 * N and not separate.hard.any()
    assert merged.count == N
    np.testing.assert_allclose(merged.probability, 0.6)
    assert merged.hard.all()  # together the two modes pass the hard threshold
    assert (merged.mode == 1).all()  # the tighter (closer) mode stands for both


def test_rows_merge_only_where_their_geometry_agrees_and_a_far_mode_keeps_its_own_hardness():
    """A likely mode (0.45) 2 m farther than an unlikely one (0.1), same normals: the unlikely row is not made hard by
    the likely mode's mass (the tightest row would stand for a row 2 m looser); each keeps its own row and mass."""
    ego, heading = ego_straight(speed=0.0)
    scene = make_scene({1: (8.0, 0.0, 0.0, 0.0, 0.0)})
    hold = np.tile([8.0, 0.0], (N, 1))
    forecasts = {1: AgentForecast(1, np.stack([np.full((N, 2), 500.0), hold + [2.0, 0.0], hold]), np.array([0.45, 0.45, 0.1]))}
    modes = stack_modes(scene, forecasts, N, epsilon=0.0)
    rows = collision_constraints(ego, heading, SIZE, modes, settings=replace(DEFAULTS, merge_angle=np.deg2rad(15), merge_tolerance=0.5))
    assert rows.count == 2 * N
    near, far = rows.mode == 2, rows.mode == 1
    np.testing.assert_allclose(rows.probability[near], 0.1)
    np.testing.assert_allclose(rows.probability[far], 0.45)
    assert not rows.hard.any()
    # Within the tolerance they merge (into the tighter), and their summed mass is the row's; so they do without one
    # (the default, every row of the bin).
    merged = collision_constraints(ego, heading, SIZE, modes, settings=replace(DEFAULTS, merge_angle=np.deg2rad(15), merge_tolerance=2.5))
    assert merged.count == N and merged.hard.all() and (merged.mode == 2).all()
    whole_bin = collision_constraints(ego, heading, SIZE, modes, settings=replace(DEFAULTS, merge_angle=np.deg2rad(15)))
    assert whole_bin.count == N and whole_bin.hard.all()


def test_followers_get_weak_soft_rows():
    ego, heading = ego_straight(speed=20.0)
    scene = make_scene({1: (-7.0, 0.0, 30.0, 0.0, 0.0)})
    forecasts = {1: AgentForecast(1, constant_velocity((-7.0, 0.0, 30.0, 0.0))[None], np.ones(1))}
    modes = stack_modes(scene, forecasts, N, epsilon=0.0)
    rows = collision_constraints(ego, heading, SIZE, modes, settings=replace(DEFAULTS, follower_factor=0.1))
    assert rows.count > 0 and not rows.hard.any()
    np.testing.assert_allclose(rows.weight, 0.1 * 500.0)


# -- bad forecasts ----------------------------------------------------------------------------


def good_forecast(agent_id=1, steps=N, dt=DT, modes=2):
    trajectories = np.stack([constant_velocity((10.0, 4.0 * k, 10.0, 0.0), steps) for k in range(modes)])
    return AgentForecast(agent_id, trajectories, np.full(modes, 1.0 / modes), dt)


def test_a_forecast_cannot_change_after_it_was_checked():
    # What the planner relies on is checked once, when the forecast is made (tnt_plan.forecast).
    forecast = good_forecast()
    with pytest.raises(ValueError, match="read-only"):
        forecast.trajectories[0, 3, 1] = np.nan
    with pytest.raises(ValueError, match="read-only"):
        forecast.probabilities[:] = [0.5, 0.2]
    source = np.zeros((1, N, 2))
    AgentForecast(1, source, np.ones(1))
    source[0, 0, 0] = 1.0  # the caller's own array stays writable: the forecast holds a copy


@pytest.mark.parametrize(
    "forecasts, match",
    [
        ({1: good_forecast(steps=20)}, "shorter than the planner's 30"),
        ({1: good_forecast(dt=0.2)}, "dt 0.2 does not match"),
        ({9: good_forecast(agent_id=9)}, "not in the scene"),
        ({2: good_forecast(agent_id=1)}, "stored under key 2"),
        ({1: np.zeros((2, N, 2))}, "must be an AgentForecast"),
        ([good_forecast()], "mapping"),
    ],
)
def test_bad_forecasts_raise_a_clear_error(forecasts, match):
    scene = make_scene({1: (10.0, 0.0, 10.0, 0.0, 0.0)})
    with pytest.raises(ValueError, match=match):
        validate_forecasts(forecasts, scene, horizon=N, dt=DT)


def test_the_egos_own_forecast_is_ignored():
    scene = make_scene({1: (10.0, 0.0, 10.0, 0.0, 0.0)})
    result = validate_forecasts({0: good_forecast(agent_id=0), 1: good_forecast()}, scene, horizon=N, dt=DT)
    assert list(result) == [1]


# -- margins from the forecast's error and the tracker's covariance ---------------------------


def _ahead_forecast(std=None):
    """An agent 12 m ahead in the ego's lane at the ego's speed, one mode, with ``std`` (N, 2) or none."""
    path = constant_velocity((12.0, 0.0, 20.0, 0.0))
    return {1: AgentForecast(1, path[None], np.ones(1), position_std=None if std is None else std[None])}


def _rows(scene, forecasts, settings=DEFAULTS):
    modes = stack_modes(scene, forecasts, N, epsilon=0.0)
    positions, headings = ego_straight()
    return collision_constraints(positions, headings, SIZE, modes, settings=settings)


def test_zero_uncertainty_gives_the_rows_of_exact_forecasts():
    scene = make_scene({1: (12.0, 0.0, 20.0, 0.0, 0.0)})
    exact, zero = _rows(scene, _ahead_forecast()), _rows(scene, _ahead_forecast(np.zeros((N, 2))))
    assert exact.count == zero.count > 0
    np.testing.assert_array_equal(exact.offset, zero.offset)
    np.testing.assert_array_equal(exact.margin, np.full(exact.count, DEFAULTS.margin))


def test_margin_grows_with_the_horizon_step_along_the_row_normal():
    scene = make_scene({1: (12.0, 0.0, 20.0, 0.0, 0.0)})
    t = np.arange(1, N + 1) * DT
    std = np.stack([0.2 * t, 0.0 * t], axis=1)  # error along the mode only: the rows ahead have normal -x
    rows = _rows(scene, _ahead_forecast(std), replace(DEFAULTS, max_uncertainty_margin=10.0))
    order = np.argsort(rows.step)
    extra = rows.margin[order] - DEFAULTS.margin
    assert np.all(np.diff(extra) > 0)
    # kappa sigma along the normal: the normal points along -x, straight along the mode.
    np.testing.assert_allclose(extra, DEFAULTS.kappa * 0.2 * t[rows.step[order] - 1], rtol=1e-9)
    across_only = _rows(scene, _ahead_forecast(std[:, ::-1]), replace(DEFAULTS, max_uncertainty_margin=10.0))
    np.testing.assert_allclose(across_only.margin, DEFAULTS.margin, atol=1e-9)  # no error along this normal


def test_margin_grows_with_the_tracker_covariance_and_is_capped():
    base = make_scene({1: (12.0, 0.0, 20.0, 0.0, 0.0)})
    widths = []
    for sigma in (0.0, 0.3, 1.0):
        cov = np.zeros((2, 4, 4))
        cov[1, :2, :2] = sigma**2 * np.eye(2)
        scene = replace(base, state_cov=cov)
        widths.append(_rows(scene, _ahead_forecast(), replace(DEFAULTS, max_uncertainty_margin=10.0)).margin.min())
    assert widths[0] == pytest.approx(DEFAULTS.margin)
    assert widths[1] == pytest.approx(DEFAULTS.margin + DEFAULTS.kappa * 0.3)
    assert widths[2] == pytest.approx(DEFAULTS.margin + DEFAULTS.kappa * 1.0)
    capped = _rows(replace(base, state_cov=cov), _ahead_forecast(), replace(DEFAULTS, max_uncertainty_margin=0.5))
    assert capped.margin.max() == pytest.approx(DEFAULTS.margin + 0.5)
    # A velocity covariance widens later steps more (carried forward at constant velocity).
    cov = np.zeros((2, 4, 4))
    cov[1, 2:, 2:] = 0.5**2 * np.eye(2)
    moving = _rows(replace(base, state_cov=cov), _ahead_forecast(), replace(DEFAULTS, max_uncertainty_margin=10.0))
    order = np.argsort(moving.step)
    np.testing.assert_allclose(moving.margin[order], DEFAULTS.margin + DEFAULTS.kappa * 0.5 * moving.step[order] * DT, rtol=1e-9)


def test_risk_level_sets_kappa_and_is_checked():
    assert CollisionSettings(risk_level=0.05).kappa == pytest.approx(1.6449, abs=1e-4)
    assert CollisionSettings(risk_level=0.5).kappa == pytest.approx(0.0, abs=1e-12)
    for bad in (0.0, 0.6, -0.1, float("nan")):
        with pytest.raises(ValueError, match="risk_level"):
            CollisionSettings(risk_level=bad)


def test_state_cov_is_checked_by_the_scene():
    base = make_scene({1: (12.0, 0.0, 20.0, 0.0, 0.0)})
    with pytest.raises(ValueError, match="state_cov must have shape"):
        replace(base, state_cov=np.zeros((1, 4, 4)))
    bad = np.zeros((2, 4, 4))
    bad[1, 0, 0] = np.nan
    with pytest.raises(ValueError, match="state_cov"):
        replace(base, state_cov=bad)
