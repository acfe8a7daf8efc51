"""``Samples``: the features of S (scene, agent) samples, and their padding into one batch."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from predictor.branches import NO_PATH
from predictor.geometry import norms


@dataclass
class Samples:
    """Features of S (scene, agent) samples. Sample i's context is ``context[context_offsets[i]:context_offsets[i + 1]]``,
    rows of ``polylines`` (shared between samples of one scene for the ``"scene"`` encoder), its predicted agent first."""

    polylines: np.ndarray  # (N, V, F)
    vector_mask: np.ndarray  # (N, V) bool
    context: np.ndarray  # (E,) rows of polylines
    context_offsets: np.ndarray  # (S + 1,)
    poses: np.ndarray  # (E, 4) each context polyline's frame in the sample agent's frame: x, y / position_scale, cos, sin; zero for "agent"
    candidates: np.ndarray  # (Nc, 2) agent frame, metres
    candidate_directions: np.ndarray  # (Nc, 2) agent frame unit vector of the candidate's lane there; zero for a grid cell
    candidate_paths: np.ndarray  # (Nc,) int64, the candidate's path in the agent's road tree (predictor.branches), 0 for none
    candidate_offsets: np.ndarray  # (S + 1,)
    origins: np.ndarray  # (S, 2) world position of each predicted agent
    headings: np.ndarray  # (S,)
    velocities: np.ndarray  # (S, 2) agent-frame velocity now, for the constant-velocity reference

    def __len__(self) -> int:
        return len(self.origins)

    @staticmethod
    def concatenate(parts: list[Samples]) -> Samples:
        if not parts:
            raise ValueError("no samples to concatenate")

        def offsets(name: str) -> np.ndarray:
            sizes = np.concatenate([np.diff(getattr(p, name)) for p in parts])
            return np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)

        shift = np.cumsum([0] + [len(p.polylines) for p in parts[:-1]])
        return Samples(
            polylines=np.concatenate([p.polylines for p in parts]),
            vector_mask=np.concatenate([p.vector_mask for p in parts]),
            context=np.concatenate([p.context + s for p, s in zip(parts, shift)]).astype(np.int64),
            context_offsets=offsets("context_offsets"),
            poses=np.concatenate([p.poses for p in parts]),
            candidates=np.concatenate([p.candidates for p in parts]),
            candidate_directions=np.concatenate([p.candidate_directions for p in parts]),
            candidate_paths=np.concatenate([p.candidate_paths for p in parts]),
            candidate_offsets=offsets("candidate_offsets"),
            origins=np.concatenate([p.origins for p in parts]),
            headings=np.concatenate([p.headings for p in parts]),
            velocities=np.concatenate([p.velocities for p in parts]),
        )

    def pad(self, indices: np.ndarray) -> dict[str, np.ndarray]:
        """Padded arrays for the samples ``indices``: a batch, with masks, ready for the network.

        ``polylines`` holds each polyline the batch uses once; ``context`` (B, P) indexes it.
        """
        indices = np.asarray(indices)
        e_lo, e_hi = self.context_offsets[indices], self.context_offsets[indices + 1]
        c_lo, c_hi = self.candidate_offsets[indices], self.candidate_offsets[indices + 1]
        num_e, num_c = int((e_hi - e_lo).max()), int((c_hi - c_lo).max())
        e_index = e_lo[:, None] + np.arange(num_e)[None, :]
        e_valid = e_index < e_hi[:, None]
        e_index = np.where(e_valid, e_index, e_lo[:, None])
        rows, context = unique_inverse(self.context[e_index], len(self.polylines))
        e_lo, e_hi, c_lo, c_hi = e_lo.tolist(), e_hi.tolist(), c_lo.tolist(), c_hi.tolist()
        c_valid = np.arange(num_c)[None, :] < np.subtract(c_hi, c_lo)[:, None]
        poses = _padded(self.poses, e_lo, e_hi, num_e).astype(np.float32, copy=False)
        candidates = _padded(self.candidates, c_lo, c_hi, num_c).astype(np.float32, copy=False)
        directions = _padded(self.candidate_directions, c_lo, c_hi, num_c).astype(np.float32, copy=False)
        paths = _padded(self.candidate_paths, c_lo, c_hi, num_c, fill=NO_PATH)
        return dict(
            polylines=np.take(self.polylines, rows, axis=0).astype(np.float32, copy=False),
            vector_mask=np.take(self.vector_mask, rows, axis=0),
            context=context.reshape(e_index.shape).astype(np.int64),
            context_mask=e_valid,
            poses=poses,
            candidates=candidates,
            candidate_directions=directions,
            candidate_mask=c_valid,
            candidate_paths=paths,
            speeds=norms(self.velocities[indices]).astype(np.float32),
        )


def unique_inverse(values: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """``np.unique(values, return_inverse=True)`` of integers in [0, size), by a mask instead of a sort."""
    used = np.zeros(size, dtype=bool)
    used[values] = True
    return np.flatnonzero(used), (np.cumsum(used) - 1)[values]


def _padded(values: np.ndarray, lo: list[int], hi: list[int], width: int, fill=0) -> np.ndarray:
    """Rows ``lo[i]:hi[i]`` of ``values`` as row i of a (B, width, ...) array, ``fill`` after them.
    Slice by slice: a few copies per sample beat gathering and masking every padded element."""
    out = np.full((len(lo), width, *values.shape[1:]), fill, dtype=values.dtype)
    for row, (start, stop) in enumerate(zip(lo, hi)):
        out[row, : stop - start] = values[start:stop]
    return out
