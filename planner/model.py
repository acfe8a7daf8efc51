"""The ego's kinematic bicycle model: the one model used by the QP, the fallback and the tests.

It is highway-env's ``Vehicle`` model (``highway_env/vehicle/kinematics.py``)::

    beta = atan(tan(delta) / 2)
    x'   = v cos(psi + beta)
    y'   = v sin(psi + beta)
    psi' = v sin(beta) / (L / 2)
    v'   = a

with state ``[x, y, psi, v]`` (position of the vehicle's centre, heading, speed) and control
``[a, delta]`` (acceleration, front-wheel steering angle).

Discretisation: explicit Euler with ``substeps`` sub-steps per control step ``dt``. This is not a
shortcut: highway-env itself integrates the model with one explicit Euler step per simulation step
(``Vehicle.step``) while holding the action over the policy step, so with ``substeps`` equal to
``simulation_frequency / policy_frequency`` (1 in ``make_env``'s default 10 Hz / 10 Hz) the
planner's prediction of its own motion is exact with respect to the simulator. RK4 would be
closer to the continuous ODE and further from the plant it controls.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from tnt_plan.scene import DT, FUTURE_STEPS

STATE_SIZE = 4  # x, y, psi, v
CONTROL_SIZE = 2  # acceleration, steering
VEHICLE_LENGTH = 5.0  # m, highway-env's Vehicle.LENGTH


def bicycle_derivative(state, control, length: float = VEHICLE_LENGTH):
    """Continuous-time derivative of the kinematic bicycle, in CasADi symbols or numbers.

    :param state: ``[x, y, psi, v]``
    :param control: ``[a, delta]``
    :param length: vehicle length L [m]; the centre of gravity is at L / 2
    :return: ``[x', y', psi', v']`` as a CasADi column
    """
    psi, v = state[2], state[3]
    acceleration, steering = control[0], control[1]
    beta = ca.atan(ca.tan(steering) / 2)
    return ca.vertcat(
        v * ca.cos(psi + beta),
        v * ca.sin(psi + beta),
        v * ca.sin(beta) / (length / 2),
        acceleration,
    )


class BicycleModel:
    """The kinematic bicycle discretised at ``dt``, with CasADi functions for rollout and Jacobians.

    :param dt: control step [s]; a control is held constant over it
    :param length: vehicle length L [m]
    :param substeps: explicit Euler steps per control step (the simulator's steps per policy step)
    :param horizon: N, the number of steps that ``rollout`` and ``linearise`` handle in one call
    """

    def __init__(self, dt: float = DT, length: float = VEHICLE_LENGTH, substeps: int = 1, horizon: int = FUTURE_STEPS):
        if not np.isfinite(dt) or dt <= 0:
            raise ValueError(f"dt must be positive, got {dt}")
        if not np.isfinite(length) or length <= 0:
            raise ValueError(f"length must be positive, got {length}")
        if int(substeps) != substeps or substeps < 1:
            raise ValueError(f"substeps must be a positive integer, got {substeps}")
        if int(horizon) != horizon or horizon < 1:
            raise ValueError(f"horizon must be a positive integer, got {horizon}")
        self.dt = float(dt)
        self.length = float(length)
        self.substeps = int(substeps)
        self.horizon = int(horizon)

        state = ca.SX.sym("state", STATE_SIZE)
        control = ca.SX.sym("control", CONTROL_SIZE)
        h = self.dt / self.substeps
        next_state = state
        for _ in range(self.substeps):
            next_state = next_state + h * bicycle_derivative(next_state, control, self.length)
        #: x_{t+1} = F(x_t, u_t)
        self.step_function = ca.Function("bicycle_step", [state, control], [next_state], ["x", "u"], ["x_next"])
        #: (F, A, B) = (F(x, u), dF/dx, dF/du) at (x, u)
        self.jacobian_function = ca.Function(
            "bicycle_jacobians",
            [state, control],
            [next_state, ca.jacobian(next_state, state), ca.jacobian(next_state, control)],
            ["x", "u"],
            ["x_next", "A", "B"],
        )
        # One CasADi call for the whole horizon instead of N Python-level calls.
        self._rollout = self.step_function.mapaccum("bicycle_rollout", self.horizon)
        self._linearise = self.jacobian_function.map(self.horizon)

    def steering_for_curvature(self, curvature) -> np.ndarray:
        """Steering whose steady turn has this curvature [1/m]: kappa = sin(beta) / (L/2),
        beta = atan(tan(delta) / 2) (curvatures beyond the model's reach are clipped)."""
        beta = np.arcsin(np.clip(np.asarray(curvature, dtype=float) * self.length / 2.0, -0.999, 0.999))
        return np.arctan(2.0 * np.tan(beta))

    def step(self, state: np.ndarray, control: np.ndarray) -> np.ndarray:
        """One control step: the state after holding ``control`` for ``dt``.

        :param state: ``[x, y, psi, v]``
        :param control: ``[a, delta]``
        :return: the next state, shape (4,)
        """
        return np.asarray(self.step_function(state, control)).reshape(STATE_SIZE)

    def rollout(self, state: np.ndarray, controls: np.ndarray) -> np.ndarray:
        """States reached from ``state`` under ``controls``.

        :param state: initial state ``[x, y, psi, v]``
        :param controls: (N, 2) controls, N = ``horizon``
        :return: (N+1, 4) states, the first one being ``state``
        """
        controls = np.asarray(controls, dtype=float)
        if controls.shape != (self.horizon, CONTROL_SIZE):
            raise ValueError(f"controls must have shape ({self.horizon}, {CONTROL_SIZE}), got {controls.shape}")
        states = np.asarray(self._rollout(np.asarray(state, dtype=float), controls.T)).T
        return np.vstack([np.asarray(state, dtype=float)[None], states])

    def linearise(self, states: np.ndarray, controls: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Jacobians along a trajectory: ``x_{t+1} ~= F_t + A_t (x_t - x_bar_t) + B_t (u_t - u_bar_t)``.

        :param states: (N+1, 4) or (N, 4) linearisation states x_bar (only the first N are used)
        :param controls: (N, 2) linearisation controls u_bar
        :return: A (N, 4, 4) = dF/dx, B (N, 4, 2) = dF/du, F (N, 4) = F(x_bar_t, u_bar_t)
        """
        states = np.asarray(states, dtype=float)[: self.horizon]
        controls = np.asarray(controls, dtype=float)
        if states.shape != (self.horizon, STATE_SIZE) or controls.shape != (self.horizon, CONTROL_SIZE):
            raise ValueError(
                f"linearise needs ({self.horizon}, 4) states and ({self.horizon}, 2) controls, "
                f"got {states.shape} and {controls.shape}"
            )
        next_flat, a_flat, b_flat = self._linearise(states.T, controls.T)
        # CasADi's map concatenates the per-step blocks horizontally: (4, 4 N) -> (N, 4, 4).
        a = np.asarray(a_flat).reshape(STATE_SIZE, self.horizon, STATE_SIZE).transpose(1, 0, 2)
        b = np.asarray(b_flat).reshape(STATE_SIZE, self.horizon, CONTROL_SIZE).transpose(1, 0, 2)
        return a, b, np.asarray(next_flat).T
