"""The planner's bicycle model against highway-env's own vehicle integration."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from highway_env.vehicle.kinematics import Vehicle

from planner.model import BicycleModel

STATES = [
    [0.0, 0.0, 0.0, 20.0],
    [100.0, 4.0, 0.3, 12.0],
    [-5.0, 30.0, -2.5, 0.0],
    [1.0, 2.0, 3.0, 30.0],
]
CONTROLS = [[0.0, 0.0], [2.0, 0.1], [-5.0, -np.pi / 4], [5.0, np.pi / 4], [1.0, -0.3]]


def highway_env_step(state, control, dt, substeps=1):
    """Advance highway-env's Vehicle with the action held for ``substeps`` simulation steps of dt/substeps."""
    vehicle = Vehicle(None, np.array(state[:2], dtype=float), heading=state[2], speed=state[3])  # no road: kinematics only
    vehicle.act({"acceleration": control[0], "steering": control[1]})
    for _ in range(substeps):
        vehicle.step(dt / substeps)
    return np.array([*vehicle.position, vehicle.heading, vehicle.speed])


@pytest.mark.parametrize("state", STATES)
@pytest.mark.parametrize("control", CONTROLS)
def test_one_step_matches_highway_env(state, control):
    model = BicycleModel(dt=0.1)
    np.testing.assert_allclose(model.step(np.array(state), np.array(control)), highway_env_step(state, control, 0.1), atol=1e-10)


def test_substeps_match_a_faster_simulation():
    model = BicycleModel(dt=0.1, substeps=3)
    state, control = STATES[1], CONTROLS[4]
    reference = highway_env_step(state, control, 0.1, substeps=3)
    np.testing.assert_allclose(model.step(np.array(state), np.array(control)), reference, atol=1e-10)
    # ... and one Euler step is measurably different, so the test can tell them apart.
    assert np.abs(BicycleModel(dt=0.1).step(np.array(state), np.array(control)) - reference).max() > 1e-4


def test_model_equations_against_a_hand_computation():
    model = BicycleModel(dt=0.1, length=5.0)
    x, y, psi, v, a, delta = 1.0, 2.0, 0.2, 10.0, 1.5, 0.2
    beta = np.arctan(np.tan(delta) / 2)
    expected = [
        x + 0.1 * v * np.cos(psi + beta),
        y + 0.1 * v * np.sin(psi + beta),
        psi + 0.1 * v * np.sin(beta) / 2.5,
        v + 0.1 * a,
    ]
    np.testing.assert_allclose(model.step(np.array([x, y, psi, v]), np.array([a, delta])), expected, atol=1e-12)


def test_rollout_repeats_step():
    model = BicycleModel(horizon=5)
    controls = np.array([[1.0, 0.1], [0.0, -0.2], [-2.0, 0.0], [0.5, 0.3], [0.0, 0.0]])
    states = model.rollout(np.array(STATES[1]), controls)
    assert states.shape == (6, 4)
    current = np.array(STATES[1])
    for t in range(5):
        current = model.step(current, controls[t])
        np.testing.assert_allclose(states[t + 1], current, atol=1e-12)


def test_jacobians_match_finite_differences():
    model = BicycleModel(horizon=3)
    rng = np.random.default_rng(0)
    states = np.array(STATES[:3])
    controls = rng.uniform([-3, -0.5], [3, 0.5], size=(3, 2))
    jac_state, jac_control, next_states = model.linearise(states, controls)
    eps = 1e-6
    for t in range(3):
        np.testing.assert_allclose(next_states[t], model.step(states[t], controls[t]), atol=1e-12)
        for i in range(4):
            bump = np.zeros(4)
            bump[i] = eps
            numeric = (model.step(states[t] + bump, controls[t]) - model.step(states[t] - bump, controls[t])) / (2 * eps)
            np.testing.assert_allclose(jac_state[t][:, i], numeric, atol=1e-6)
        for j in range(2):
            bump = np.zeros(2)
            bump[j] = eps
            numeric = (model.step(states[t], controls[t] + bump) - model.step(states[t], controls[t] - bump)) / (2 * eps)
            np.testing.assert_allclose(jac_control[t][:, j], numeric, atol=1e-6)


def test_linearisation_predicts_small_deviations():
    model = BicycleModel(horizon=1)
    state, control = np.array(STATES[1]), np.array([1.0, 0.1])
    jac_state, jac_control, next_state = model.linearise(state[None], control[None])
    deviation_x, deviation_u = np.array([0.01, -0.02, 0.005, 0.1]), np.array([0.05, 0.002])
    predicted = next_state[0] + jac_state[0] @ deviation_x + jac_control[0] @ deviation_u
    exact = model.step(state + deviation_x, control + deviation_u)
    assert np.abs(predicted - exact).max() < 1e-4
    assert np.abs(next_state[0] - exact).max() > 1e-2  # the deviation itself is not negligible


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(dt=0.0), "dt"),
        (dict(dt=np.nan), "dt"),
        (dict(length=-1.0), "length"),
        (dict(substeps=0), "substeps"),
        (dict(horizon=0), "horizon"),
    ],
)
def test_bad_parameters(kwargs, match):
    with pytest.raises(ValueError, match=match):
        BicycleModel(**kwargs)


def test_bad_shapes():
    model = BicycleModel(horizon=4)
    with pytest.raises(ValueError, match="controls"):
        model.rollout(np.zeros(4), np.zeros((3, 2)))
    with pytest.raises(ValueError, match="linearise"):
        model.linearise(np.zeros((4, 4)), np.zeros((4, 3)))


@pytest.mark.parametrize("curvature", [0.05, -0.02, 0.0])
def test_steering_for_curvature_drives_that_circle(curvature):
    model = BicycleModel(dt=0.01, horizon=2000)
    steering = float(model.steering_for_curvature(curvature))
    states = model.rollout(np.array([0.0, 0.0, 0.0, 8.0]), np.tile([0.0, steering], (2000, 1)))
    heading_rate_per_metre = np.diff(states[:, 2]) / np.linalg.norm(np.diff(states[:, :2], axis=0), axis=1)
    np.testing.assert_allclose(heading_rate_per_metre, curvature, atol=1e-6)


@settings(max_examples=60, deadline=None)
@given(
    states=arrays(np.float64, (6, 4), elements=st.floats(-50.0, 50.0)),
    controls=arrays(np.float64, (6, 2), elements=st.floats(-1.2, 1.2)),
    substeps=st.integers(1, 4),
)
def test_numpy_evaluation_equals_the_casadi_model(states, controls, substeps):
    """step, rollout and linearise run in numpy; the CasADi functions define the model."""
    model = BicycleModel(dt=0.1, substeps=substeps, horizon=6)
    a, b, f = model.linearise(states, controls)
    for t in range(6):
        f_ref, a_ref, b_ref = (np.asarray(value) for value in model.jacobian_function(states[t], controls[t]))
        np.testing.assert_allclose(f[t], f_ref.ravel(), rtol=0, atol=1e-10)
        np.testing.assert_allclose(a[t], a_ref, rtol=0, atol=1e-10)
        np.testing.assert_allclose(b[t], b_ref, rtol=0, atol=1e-10)
        np.testing.assert_allclose(model.step(states[t], controls[t]), np.asarray(model.step_function(states[t], controls[t])).ravel(), rtol=0, atol=1e-10)
    rolled = model.rollout(states[0], controls)
    reference = np.asarray(model.step_function.mapaccum("rollout", 6)(states[0], controls.T)).T
    np.testing.assert_allclose(rolled[1:], reference, rtol=0, atol=1e-10)
