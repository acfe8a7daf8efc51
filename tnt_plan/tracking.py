"""A multi-object tracker between perception and the planner: smooth noisy detections, coast missed ones.

Perception hands over each step's detections as a Scene (noisy, and an agent it missed is absent).
``Tracker.update`` keeps one constant-velocity Kalman filter per agent, per axis (state [p, v],
measured p and v), and gives the planner the Scene of its tracks: every history column the
filtered estimate at that step, and an agent missed now carried forward on its track for up to
``max_coast`` steps instead of vanishing. The scene's ``state_cov`` is each track's covariance now
(zero where perception reports exact positions and the agent was seen; growing while it coasts),
so that the planner's margins widen with it. The ego passes through as measured, and so do the others
when perception reports their positions exactly (only the missed ones are then coasted).

Without it a single missed detection removes an agent, and its collision constraints, for that
step; and a 1 m position error lands in the predictor's history and the planner's half-planes
unfiltered.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tnt_plan.scene import Scene

MIN_SIGMA = 1e-6  # m: positions perception reports exactly are taken as measured (a tiny variance keeps the algebra regular)
MOVING = 1.0  # m/s; above this the heading follows the filtered velocity, below it the measured heading
# m/s: the least error assumed of a measured velocity. A simulator's (and a radar's) velocity points
# along the body, while a turning car moves at a slip angle to it: taken as exact, it drags a track
# off the path in every turn (tuned on development seeds 0-2 of intersection, highway and roundabout).
VELOCITY_MODEL_ERROR = 0.5


@dataclass
class _Track:
    mean: np.ndarray  # (2 axes, 2) [position, velocity] per axis
    cov: np.ndarray  # (2 axes, 2, 2)
    heading: float
    size: np.ndarray  # (2,) [length, width]
    last_seen: int  # step of the last detection
    states: dict[int, np.ndarray]  # step -> [x, y, vx, vy, heading] as tracked then


class Tracker:
    """Constant-velocity Kalman tracks of the other agents, one ``update(scene)`` per step.

    :param position_sigma: perception's position error [m] (per axis)
    :param velocity_sigma: its velocity error [m/s] (per component); at least ``VELOCITY_MODEL_ERROR`` is assumed
    :param heading_sigma: its heading error [rad]; 0 keeps the measured heading
    :param acceleration_sigma: the process noise, as a white acceleration [m/s^2]: how hard the
        agents are assumed to brake, speed up or turn between steps (a junction's turns reach 6)
    :param max_coast: steps an agent missed by perception is carried on its track before it is dropped
    """

    def __init__(self, position_sigma: float, velocity_sigma: float = 0.0, heading_sigma: float = 0.0,
                 acceleration_sigma: float = 6.0, max_coast: int = 5):  # fmt: skip
        for name, value in (("position_sigma", position_sigma), ("velocity_sigma", velocity_sigma),
                            ("heading_sigma", heading_sigma), ("acceleration_sigma", acceleration_sigma)):  # fmt: skip
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"{name} must be non-negative and finite, got {value}")
        if isinstance(max_coast, bool) or not isinstance(max_coast, int) or max_coast < 0:
            raise ValueError(f"max_coast must be an integer >= 0, got {max_coast!r}")
        self.exact_positions = position_sigma == 0
        self.measurement_var = np.array([max(position_sigma, MIN_SIGMA), max(velocity_sigma, VELOCITY_MODEL_ERROR)]) ** 2
        self.heading_sigma, self.acceleration_sigma, self.max_coast = heading_sigma, acceleration_sigma, max_coast
        self.coasted = 0  # agent-steps carried on their track while perception missed them
        self.reset()

    def reset(self) -> None:
        """Forget every track (a new episode)."""
        self._tracks: dict[int, _Track] = {}
        self._last: tuple[float, Scene] | None = None

    def update(self, scene: Scene) -> Scene:
        """The tracked Scene for this step's detections (the same Scene again for a repeated step)."""
        if not isinstance(scene, Scene):
            raise ValueError(f"scene must be a Scene, got {type(scene).__name__}")
        if self._last is not None:
            if scene.time == self._last[0]:
                return self._last[1]
            if scene.time < self._last[0]:  # time went back: a new episode
                self.reset()
        now = int(round(scene.time / scene.dt))
        columns = now - scene.history_steps + np.arange(scene.history_steps + 1)
        seen = set()
        for row, agent in enumerate(scene.agent_ids.tolist()):
            if agent == scene.ego_id:
                continue
            seen.add(agent)
            track = self._tracks.get(agent)
            for column, step in enumerate(columns.tolist()):
                if not scene.valid[row, column] or (track is not None and step <= max(track.states)):
                    continue  # unobserved, or already filtered at that step
                track = self._filter(agent, track, scene.history[row, column], scene.size[row], step, scene.dt)
        for agent in list(self._tracks):  # coast the missed, drop the long lost
            track = self._tracks[agent]
            if agent in seen and max(track.states) == now:
                continue
            if now - track.last_seen > self.max_coast:
                del self._tracks[agent]
                continue
            for step in range(max(track.states) + 1, now + 1):
                self._predict(track, scene.dt)
                track.states[step] = self._state(track)
            self.coasted += 1
        tracked = self._scene(scene, columns)
        self._last = (scene.time, tracked)
        return tracked

    def _filter(self, agent: int, track: _Track | None, measured: np.ndarray, size: np.ndarray, step: int, dt: float) -> _Track:
        """One predict + update of ``agent``'s track with the detection at ``step`` (a new track starts at it)."""
        z = np.array([[measured[0], measured[2]], [measured[1], measured[3]]])  # per axis [p, v]
        if track is None:
            start_cov = np.zeros((2, 2, 2)) if self.exact_positions else np.tile(np.diag(self.measurement_var), (2, 1, 1))
            track = _Track(z.copy(), start_cov, float(measured[4]), np.array(size, float), step, {})
            self._tracks[agent] = track
        else:
            for _ in range(step - max(track.states)):
                self._predict(track, dt)
            if self.exact_positions:  # nothing to smooth: the detection as it is (a filter would ring on its steps)
                track.mean, track.cov = z.copy(), np.zeros((2, 2, 2))
            else:
                gain = track.cov @ np.linalg.inv(track.cov + np.diag(self.measurement_var))  # H = I
                track.mean = track.mean + np.einsum("aij,aj->ai", gain, z - track.mean)
                track.cov = (np.eye(2) - gain) @ track.cov
            track.heading, track.size = float(measured[4]), np.array(size, float)
        track.last_seen = step
        track.states[step] = self._state(track)
        if len(track.states) > 64:  # only the scene's history window is ever read back
            for old in sorted(track.states)[:-32]:
                del track.states[old]
        return track

    def _predict(self, track: _Track, dt: float) -> None:
        transition = np.array([[1.0, dt], [0.0, 1.0]])
        noise = self.acceleration_sigma**2 * np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]])
        track.mean = track.mean @ transition.T
        track.cov = transition @ track.cov @ transition.T + noise

    def _state(self, track: _Track) -> np.ndarray:
        (x, vx), (y, vy) = track.mean
        heading = track.heading
        if self.heading_sigma > 0 and np.hypot(vx, vy) > MOVING:
            heading = float(np.arctan2(vy, vx))
        return np.array([x, y, vx, vy, heading])

    def _scene(self, scene: Scene, columns: np.ndarray) -> Scene:
        ego_row = scene.index_of(scene.ego_id)
        ids, histories, valids, sizes = [scene.ego_id], [scene.history[ego_row]], [scene.valid[ego_row]], [scene.size[ego_row]]
        covariances = [np.zeros((4, 4))]
        for agent, track in self._tracks.items():
            history = np.zeros((len(columns), 5))
            valid = np.array([step in track.states for step in columns.tolist()])
            for column in np.flatnonzero(valid):
                history[column] = track.states[int(columns[column])]
            ids.append(agent)
            histories.append(history)
            valids.append(valid)
            sizes.append(track.size)
            covariance = np.zeros((4, 4))
            for axis in range(2):  # per axis [p, v] -> [x, y, vx, vy]
                covariance[np.ix_([axis, axis + 2], [axis, axis + 2])] = 0.5 * (track.cov[axis] + track.cov[axis].T)
            covariances.append(covariance)
        return Scene(scene.time, scene.dt, np.array(ids), scene.ego_id, np.array(histories), np.array(valids), np.array(sizes),
                     scene.lanes, scene.lane_region, np.array(covariances))  # fmt: skip
