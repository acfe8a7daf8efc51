"""Agent frames: rotations, and points between the world frame and agent frames (origin at the agent, x along its heading)."""

from __future__ import annotations

import numpy as np


def rotation(heading: float) -> np.ndarray:
    """World -> agent frame rotation: ``local = (world - origin) @ rotation(h).T``."""
    return rotations(np.asarray(heading, dtype=float))


def rotations(headings: np.ndarray) -> np.ndarray:
    """``rotation`` of every heading: (..., 2, 2)."""
    c, s = np.cos(headings), np.sin(headings)
    out = np.empty((*np.shape(c), 2, 2), dtype=np.result_type(c))  # filled in place: nested stacks cost more than the trig
    out[..., 0, 0], out[..., 0, 1], out[..., 1, 0], out[..., 1, 1] = c, s, -s, c
    return out


def columns(*arrays: np.ndarray) -> np.ndarray:
    """``np.stack(arrays, axis=-1)`` of arrays of one shape, filled in place (np.stack's checks cost more than the copy
    on the small arrays of a planning step)."""
    out = np.empty((*np.shape(arrays[0]), len(arrays)), dtype=np.result_type(*arrays))
    for i, array in enumerate(arrays):
        out[..., i] = array
    return out


def norms(vectors: np.ndarray) -> np.ndarray:
    """``np.linalg.norm(vectors, axis=-1)`` of 2-vectors (..., 2), the same floats: the root of the two squares' sum,
    without norm's own checks and copies."""
    x, y = vectors[..., 0], vectors[..., 1]
    return np.sqrt(x * x + y * y)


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
    return columns(c * x - s * y + origins[:, 0].reshape(shape), s * x + c * y + origins[:, 1].reshape(shape))


def to_frames(points: np.ndarray, origin: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """Points (..., P, 2) in the frames (origin (..., 2), rot (..., 2, 2)) broadcast over the leading axes."""
    d = points - origin[..., None, :]
    # Written out: numpy's matmul over many 2 x 2 blocks is several times slower.
    x = rot[..., 0, 0, None] * d[..., 0] + rot[..., 0, 1, None] * d[..., 1]
    y = rot[..., 1, 0, None] * d[..., 0] + rot[..., 1, 1, None] * d[..., 1]
    return columns(x, y)
