"""Property-based tests (hypothesis): the contracts and the two entry points on arbitrary input.

Each either accepts the input and keeps its promises, or refuses it with a ValueError: never
another exception, never a silent wrong answer.
"""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from planner import Planner
from tnt_plan.forecast import AgentForecast, ConstantVelocity
from tnt_plan.scene import DT, Lane, Scene

FAST = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
SLOW = settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
any_float = st.floats(allow_nan=True, allow_infinity=True, width=64)
sane = st.floats(-500, 500, allow_nan=False)


@FAST
@given(
    trajectories=hnp.arrays(np.float64, hnp.array_shapes(min_dims=1, max_dims=4, max_side=6), elements=any_float),
    probabilities=hnp.arrays(np.float64, hnp.array_shapes(min_dims=0, max_dims=2, max_side=6), elements=any_float),
    dt=any_float,
)
def test_agent_forecast_accepts_only_what_it_promises(trajectories, probabilities, dt):
    try:
        forecast = AgentForecast(1, trajectories, probabilities, dt)
    except ValueError:
        return
    assert forecast.trajectories.ndim == 3 and forecast.trajectories.shape[2] == 2 and np.isfinite(forecast.trajectories).all()
    assert forecast.probabilities.shape == (forecast.num_modes,) and abs(forecast.probabilities.sum() - 1) < 1e-3
    assert np.all(np.diff(forecast.probabilities) <= 1e-4) and dt > 0
    assert not forecast.trajectories.flags.writeable and not forecast.probabilities.flags.writeable


@FAST
@given(
    agents=st.integers(0, 4),
    steps=st.integers(0, 4),
    history=st.one_of(sane, any_float),
    wrong=st.sampled_from(["none", "ids", "size", "valid", "ego", "dt", "duplicate"]),
)
def test_scene_accepts_only_consistent_input(agents, steps, history, wrong):
    ids = np.arange(agents)
    states = np.full((agents, steps, 5), history)
    valid = np.ones((agents, steps), bool)
    size = np.tile([5.0, 2.0], (agents, 1))
    ego, dt = 0, DT
    if wrong == "ids":
        ids = ids[:-1] if agents else np.arange(2)
    elif wrong == "size":
        size = size[:, :1]
    elif wrong == "valid":
        valid = valid[:, :-1] if steps else np.ones((agents, 3), bool)
    elif wrong == "ego":
        ego = agents + 7
    elif wrong == "dt":
        dt = -0.1
    elif wrong == "duplicate" and agents >= 2:
        ids = np.zeros(agents, dtype=int)
    try:
        scene = Scene(0.0, dt, ids, ego, states, valid, size, [])
    except ValueError:
        return
    assert wrong == "none" or (wrong == "duplicate" and agents < 2)
    assert scene.history.shape == (len(scene.agent_ids), scene.history_steps + 1, 5)
    assert np.isfinite(scene.history[scene.valid]).all() and scene.ego_id in scene.agent_ids.tolist()


def road_scene(agents: list[tuple[float, float, float, float]]) -> Scene:
    """The ego at the origin at 25 m/s on a straight 3-lane road, and ``agents`` (x, y, vx, vy)."""
    states = [(0.0, 0.0, 25.0, 0.0), *agents]
    history = np.zeros((len(states), 11, 5))
    for row, (x, y, vx, vy) in enumerate(states):
        back = (np.arange(11) - 10)[:, None] * DT
        history[row] = np.hstack([np.array([x, y]) + back * np.array([vx, vy]), np.tile([vx, vy, np.arctan2(vy, vx) if vx or vy else 0.0], (11, 1))])
    x = np.arange(-200.0, 400.0)
    lanes = [Lane(f"a:b:{i}", np.stack([x, np.full_like(x, 4.0 * i)], axis=1), 4.0, 30.0) for i in range(3)]
    return Scene(0.0, DT, np.arange(len(states)), 0, history, np.ones(history.shape[:2], bool), np.tile([5.0, 2.0], (len(states), 1)), lanes)


agent = st.tuples(st.floats(-60, 60), st.floats(-2, 10), st.floats(-5, 35), st.floats(-3, 3))


@SLOW
@given(agents=st.lists(agent, max_size=8))
def test_plan_on_any_traffic_is_finite_and_within_bounds(agents):
    planner = Planner(ConstantVelocity())
    plan = planner.plan(road_scene(agents))
    c = planner.config
    assert np.isfinite(plan.trajectory).all() and np.isfinite(plan.controls).all()
    assert np.all(plan.controls[:, 0] >= c.min_acceleration - 1e-9) and np.all(plan.controls[:, 0] <= c.max_acceleration + 1e-9)
    assert np.all(np.abs(plan.controls[:, 1]) <= c.max_steering + 1e-9)
    assert plan.fallback == plan.status.startswith("fallback")


@pytest.fixture(scope="module")
def tnt():
    from predictor import TNT

    return TNT()


@SLOW
@given(agents=st.lists(agent, min_size=1, max_size=6))
def test_tnt_predict_on_any_traffic_gives_valid_forecasts_or_a_value_error(tnt, agents):
    scene = road_scene(agents)
    try:
        forecasts = tnt.predict(scene)
    except ValueError:
        return
    assert sorted(forecasts) == list(range(1, len(agents) + 1))
    for agent_id, forecast in forecasts.items():
        assert forecast.trajectories.shape == (tnt.config.num_modes, tnt.config.future_steps, 2)
        assert np.isfinite(forecast.trajectories).all()
        start = scene.current(agent_id)[:2]
        assert np.linalg.norm(forecast.trajectories[:, 0] - start, axis=1).max() < 10.0, "world frame, starting at the agent"
