"""Agent frames: rotations, and points between the world frame and agent frames (origin at the agent, x along its heading)."""

from __future__ import annotations

import numpy as np


def rotation(heading: float) -> np.ndarray:
    """World -> agent frame rotation: ``local = (world - origin) @ rotation(h).T``."""
    return rotations(np.asarray(heading, dtype=float))


def rotations(headings: np.ndarray) -> np.ndarray:
    """``rotation`` of every heading: (..., 2, 2)."""
    c, s = np.cos(headings), np.sin(headings)
    return np.stack([np.stack([c, s], axis=-1), np.stack([-s, c], axis=-1)], axis=-2)


def to_agent_frame(points: np.ndarray, origin: np.ndarray, heading: float) -> np.ndarray:
    return (np.asarray(points) - origin) @ rotation(heading).T


def to_world_frame(points: np.ndarray, origin: np.ndarray, heading: float) -> np.ndarray:
    return to_world_frames(np.asarray(points, dtype=float)[None], np.asarray(origin, dtype=float)[None], np.array([heading], dtype=float))[0]


def to_world_frames(points: np.ndarray, origins: np.ndarray, headings: np.ndarray) -> np.ndarray:
    """``to_world_frame`` of each sample: points (S, ..., 2) from the frames (origins (S, 2), headings (S,))."""
    points = np.asarray(points)
    shape = (len(points),) + (1,) * (points.ndim - 2)
    c, s = np.cos(headings).reshape(shape), np.sin(headings).reshape(shape)
    x, y = points[..., 0], points[..., 1]
    return np.stack([c * x - s * y + origins[:, 0].reshape(shape), s * x + c * y + origins[:, 1].reshape(shape)], axis=-1)


def to_frames(points: np.ndarray, origin: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """Points (..., P, 2) in the frames (origin (..., 2), rot (..., 2, 2)) broadcast over the leading axes."""
    d = points - origin[..., None, :]
    # Written out: numpy's matmul over many 2 x 2 blocks is several times slower.
    x = rot[..., 0, 0, None] * d[..., 0] + rot[..., 0, 1, None] * d[..., 1]
    y = rot[..., 1, 0, None] * d[..., 0] + rot[..., 1, 1, None] * d[..., 1]
    return np.stack([x, y], axis=-1)
