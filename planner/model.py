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

import math

import casadi as ca
import numpy as np

from tnt_plan.scene import DT, FUTURE_STEPS

STATE_SIZE = 4  # x, y, psi, v
CONTROL_SIZE = 2  # acceleration, steering
VEHICLE_LENGTH = 5.0  # m, highway-env's Vehicle.LENGTH
MAX_SIN_BETA = 0.999  # steering_for_curvature's clip: sin(beta) = 1 is a turn about the centre of gravity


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
    """The kinematic bicycle discretised at ``dt``: its CasADi functions, and the same evaluated in numpy.

    ``step_function`` and ``jacobian_function`` define the discrete model in CasADi. ``step``,
    ``rollout`` and ``linearise`` evaluate them in numpy (tested against them to 1e-10): the planner
    calls them hundreds of times a step, and a CasADi call from Python costs more than the maths.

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

    def steering_for_curvature(self, curvature) -> np.ndarray:
        """Steering whose steady turn has this curvature [1/m]: kappa = sin(beta) / (L/2),
        beta = atan(tan(delta) / 2) (curvatures beyond the model's reach are clipped)."""
        beta = np.arcsin(np.clip(np.asarray(curvature, dtype=float) * self.length / 2.0, -MAX_SIN_BETA, MAX_SIN_BETA))
        return np.arctan(2.0 * np.tan(beta))

    def steering_for_curvature_value(self, curvature: float) -> float:
        """``steering_for_curvature`` of one float."""
        beta = math.asin(min(max(curvature * self.length / 2.0, -MAX_SIN_BETA), MAX_SIN_BETA))
        return math.atan(2.0 * math.tan(beta))

    def step(self, state: np.ndarray, control: np.ndarray) -> np.ndarray:
        """One control step: the state after holding ``control`` for ``dt``.

        :param state: ``[x, y, psi, v]``
        :param control: ``[a, delta]``
        :return: the next state, shape (4,)
        """
        x, y, psi, v = (float(value) for value in np.asarray(state, dtype=float).reshape(STATE_SIZE))
        acceleration, steering = (float(value) for value in np.asarray(control, dtype=float).reshape(CONTROL_SIZE))
        return np.array(self.step_values(x, y, psi, v, acceleration, steering))

    def step_values(self, x: float, y: float, psi: float, v: float, acceleration: float, steering: float) -> tuple[float, float, float, float]:
        """``step`` on Python floats, for loops that take one step at a time (rollouts, the tracker)."""
        # The operations in the CasADi graph's order, so that the two agree to the bit.
        h, half = self.dt / self.substeps, self.length / 2.0
        beta = math.atan(math.tan(steering) / 2.0)
        sin_beta = math.sin(beta)
        for _ in range(self.substeps):
            x, y, psi, v = x + h * (v * math.cos(psi + beta)), y + h * (v * math.sin(psi + beta)), psi + h * ((v * sin_beta) / half), v + h * acceleration
        return x, y, psi, v

    def rollout(self, state: np.ndarray, controls: np.ndarray) -> np.ndarray:
        """States reached from ``state`` under ``controls``.

        :param state: initial state ``[x, y, psi, v]``
        :param controls: (N, 2) controls, N = ``horizon``
        :return: (N+1, 4) states, the first one being ``state``
        """
        controls = np.asarray(controls, dtype=float)
        if controls.shape != (self.horizon, CONTROL_SIZE):
            raise ValueError(f"controls must have shape ({self.horizon}, {CONTROL_SIZE}), got {controls.shape}")
        states = np.empty((self.horizon + 1, STATE_SIZE))
        states[0] = np.asarray(state, dtype=float).reshape(STATE_SIZE)
        current = tuple(float(value) for value in states[0])
        for t, (acceleration, steering) in enumerate(controls.tolist()):
            current = self.step_values(*current, acceleration, steering)
            states[t + 1] = current
        return states

    def linearise(self, states: np.ndarray, controls: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Jacobians along a trajectory: ``x_{t+1} ~= F_t + A_t (x_t - x_bar_t) + B_t (u_t - u_bar_t)``.

        ``jacobian_function`` evaluated at every step at once, in numpy: the chain rule through the
        explicit Euler sub-steps, each ``I + h df/dx`` and ``h df/du``.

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
        n, h, half = self.horizon, self.dt / self.substeps, self.length / 2.0
        acceleration, steering = controls[:, 0], controls[:, 1]
        beta = np.arctan(np.tan(steering) / 2.0)
        # d beta / d delta = (1/2 sec^2 delta) / (1 + tan^2 delta / 4); each expression in the CasADi graph's order
        beta_rate = (0.5 / np.cos(steering) ** 2) / (1.0 + (np.tan(steering) / 2.0) ** 2)
        sin_beta, cos_beta = np.sin(beta), np.cos(beta)
        a = np.broadcast_to(np.eye(STATE_SIZE), (n, STATE_SIZE, STATE_SIZE)).copy()
        b = np.zeros((n, STATE_SIZE, CONTROL_SIZE))
        x = states.copy()
        for _ in range(self.substeps):
            psi, v = x[:, 2], x[:, 3]
            cos_course, sin_course = np.cos(psi + beta), np.sin(psi + beta)
            step_x = np.broadcast_to(np.eye(STATE_SIZE), (n, STATE_SIZE, STATE_SIZE)).copy()
            step_x[:, 0, 2], step_x[:, 0, 3] = -(h * (v * sin_course)), h * cos_course
            step_x[:, 1, 2], step_x[:, 1, 3] = h * (v * cos_course), h * sin_course
            step_x[:, 2, 3] = (h * (1.0 / half)) * sin_beta
            step_u = np.zeros((n, STATE_SIZE, CONTROL_SIZE))
            step_u[:, 3, 0] = h
            step_u[:, 0, 1] = -(h * (v * (sin_course * beta_rate)))
            step_u[:, 1, 1] = h * (v * (cos_course * beta_rate))
            step_u[:, 2, 1] = (h * (1.0 / half)) * (v * (cos_beta * beta_rate))
            a, b = (step_x, step_u) if self.substeps == 1 else (step_x @ a, step_x @ b + step_u)
            x = np.stack([x[:, 0] + h * (v * cos_course), x[:, 1] + h * (v * sin_course), psi + h * ((v * sin_beta) / half), v + h * acceleration], axis=1)
        return a, b, x
