"""Closed-loop driving metrics from recorded tracks (the prediction metrics are ``predictor.metrics``).

All inputs are world-frame states ``[x, y, vx, vy, heading]`` at a fixed ``dt``. Gap and
time-to-collision look at the vehicles in the ego's own lane band: within ``LANE_BAND`` of the ego's
heading line, so a car passing in the next lane is not a near miss.
"""

from __future__ import annotations

import numpy as np

from tnt_plan.scene import arc_length

LANE_BAND = 2.0  # m, half-width of the band ahead of and behind the ego that counts as its lane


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


def _bumpers(lengths: tuple[float, np.ndarray], count: int) -> np.ndarray:
    """Centre-to-centre distance at which each other vehicle touches the ego, (A, 1): half of both lengths."""
    ego_length, other_lengths = lengths
    other_lengths = np.broadcast_to(np.asarray(other_lengths, dtype=float), (count,))
    return (0.5 * (ego_length + other_lengths))[:, None]


def min_gap(ego: np.ndarray, others: np.ndarray, valid: np.ndarray, lengths: tuple[float, np.ndarray]) -> float:
    """Smallest bumper-to-bumper distance to a vehicle in the ego's lane band [m]; inf if none.

    :param lengths: the ego's length and the others' (A,) [m] (``Scene.size``, the recorder's sizes)
    """
    if others.size == 0:
        return float("inf")
    longitudinal, band = _in_lane_band(ego, others, valid)
    gaps = np.abs(longitudinal) - _bumpers(lengths, len(others))
    return float(np.min(gaps[band])) if band.any() else float("inf")


def min_time_to_collision(ego: np.ndarray, others: np.ndarray, valid: np.ndarray, lengths: tuple[float, np.ndarray]) -> float:
    """Smallest gap / closing speed to a vehicle in the ego's lane band, ahead or behind [s]; inf if none closes.

    :param lengths: the ego's length and the others' (A,) [m]
    """
    if others.size == 0:
        return float("inf")
    longitudinal, band = _in_lane_band(ego, others, valid)
    c, s = np.cos(ego[:, 4]), np.sin(ego[:, 4])
    relative_speed = c * (others[:, :, 2] - ego[None, :, 2]) + s * (others[:, :, 3] - ego[None, :, 3])
    closing = -np.sign(longitudinal) * relative_speed  # > 0 when the gap shrinks
    gap = np.maximum(np.abs(longitudinal) - _bumpers(lengths, len(others)), 0.0)
    mask = band & (closing > 1e-6)
    return float(np.min(gap[mask] / closing[mask])) if mask.any() else float("inf")


def driving_metrics(ego: np.ndarray, others: np.ndarray, valid: np.ndarray, dt: float, *, lengths: tuple[float, np.ndarray]) -> dict:
    """Speed, distance, comfort and safety margins of one episode's ego track.

    :param lengths: the ego's length and the others' (A,) [m], for the gaps
    """
    if ego.ndim != 2 or ego.shape[1] != 5 or len(ego) == 0:
        raise ValueError(f"ego states must have shape (T, 5) with T >= 1, got {ego.shape}")
    if others.shape[1:] != ego.shape or valid.shape != others.shape[:2]:
        raise ValueError(f"others {others.shape} and valid {valid.shape} do not match the ego's {ego.shape}")
    return {
        "mean_speed": float(speeds(ego).mean()),
        "distance": distance_travelled(ego),
        "rms_jerk": rms_jerk(ego, dt),
        "max_lateral_acceleration": max_lateral_acceleration(ego, dt),
        "min_ttc": min_time_to_collision(ego, others, valid, lengths),
        "min_gap": min_gap(ego, others, valid, lengths),
    }
