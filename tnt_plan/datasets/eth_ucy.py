"""ETH/UCY pedestrian windows and leave-one-scene-out splits.

Each scene file is tab-separated ``frame_id, ped_id, x, y`` in world metres, annotated at 2.5 Hz
(``dt`` 0.4 s, frame_id up by 10 per step). The usual protocol predicts 12 steps (4.8 s) from 8
observed ones (3.2 s).

Choices:

- **Windows.** Every pedestrian with 20 consecutive annotated steps gives one window per start
  step (stride 1): 8 observed positions and the 12 that follow. Windows are ordered by time, then
  by pedestrian id. ``Windows.frame`` is the frame of the last observed step (the current instant).
- **Context.** A window's neighbours are the other pedestrians annotated at its last observed
  frame that were seen on at least ``min_neighbour_steps`` (2) of the 8 observed steps, so each
  has a velocity; a pedestrian who appears on the last observed frame only is left out.
  ``neighbour_radius`` (default: none) keeps only those that close to the target. Neighbours carry
  observed steps only, valid where they were annotated, never their future.
- **Two paths.** ``Windows`` holds plain arrays for bulk use (``obs`` (W, 8, 2), ``future``
  (W, 12, 2), neighbours in a ragged CSR layout); ``Windows.scene(w)`` builds the Scene of one
  window on demand: the target pedestrian is ``ego_id`` (row 0), the neighbours follow, history
  7 steps + now at dt 0.4 s, sizes 0.5 x 0.5 m, no lanes. ``scene.time`` is frame * 0.04 s.
- **Velocity** by finite difference over observed steps only: the backward difference (p[t] -
  p[t-1]) / dt, or the forward one (p[t+1] - p[t]) / dt on the first step of a run, where t + 1 is
  still an observed step. A future position never enters a Scene (Trajectron++ originally used one,
  which inflated its published figures). Heading is the velocity's direction, kept from the step
  before (0 at the start) while the pedestrian is slower than ``STILL_SPEED``.
- **Splits.** ``SPLITS`` names each scene's test files; training uses all eight files minus the
  test scene's (uni_examples and crowds_zara03 are training-only). Validation is split off every
  training file by time: windows lying entirely in the last ``val_fraction`` (default 20 %) of the
  file's frame range are validation, windows lying entirely before that cut are training, and the
  few that straddle the cut are dropped, so no position (target or neighbour) is in both.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tnt_plan.scene import Scene

DT = 0.4  # s between annotated steps
FRAME_STEP = 10  # frame_id increment per annotated step
OBS_STEPS = 8
FUTURE_STEPS = 12
WINDOW_STEPS = OBS_STEPS + FUTURE_STEPS
HISTORY_STEPS = OBS_STEPS - 1  # the Scene's H: past steps before the current one
PEDESTRIAN_SIZE = (0.5, 0.5)  # [length, width] in metres
STILL_SPEED = 0.05  # m/s; below this a pedestrian keeps its last heading

SCENE_FILES = (
    "biwi_eth", "biwi_hotel", "crowds_zara01", "crowds_zara02", "crowds_zara03",
    "students001", "students003", "uni_examples",
)  # fmt: skip
SPLITS = {
    "eth": ["biwi_eth"],
    "hotel": ["biwi_hotel"],
    "univ": ["students001", "students003"],
    "zara1": ["crowds_zara01"],
    "zara2": ["crowds_zara02"],
}


def split_files(split: str) -> tuple[list[str], list[str]]:
    """Training and test files of one leave-one-scene-out split.

    :param split: one of ``SPLITS`` (eth, hotel, univ, zara1, zara2)
    :return: (training file names, test file names), names without ".txt"
    """
    if split not in SPLITS:
        raise ValueError(f"unknown ETH/UCY split {split!r}; expected one of {sorted(SPLITS)}")
    test = list(SPLITS[split])
    return [name for name in SCENE_FILES if name not in test], test


def read_tracks(path: str | Path) -> np.ndarray:
    """Read one scene file.

    :param path: a tab-separated ``frame_id, ped_id, x, y`` file
    :return: (N, 4) float rows ``[frame, ped, x, y]`` sorted by frame, then pedestrian
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such ETH/UCY file")
    try:
        rows = np.loadtxt(path, delimiter="\t", ndmin=2)
    except ValueError as error:
        raise ValueError(f"{path}: expected tab-separated numbers frame_id, ped_id, x, y ({error})") from error
    if rows.shape[1] != 4 or len(rows) == 0:
        raise ValueError(f"{path}: expected rows of 4 columns frame_id, ped_id, x, y, got shape {rows.shape}")
    if not np.all(np.isfinite(rows)):
        raise ValueError(f"{path}: contains NaN or infinite values")
    if np.any(rows[:, :2] % 1 != 0):
        raise ValueError(f"{path}: frame_id and ped_id must be whole numbers")
    if np.any((rows[:, 0] - rows[:, 0].min()) % FRAME_STEP != 0):
        raise ValueError(f"{path}: frame_id must advance in steps of {FRAME_STEP}")
    if len(np.unique(rows[:, :2], axis=0)) != len(rows):
        raise ValueError(f"{path}: a pedestrian appears twice in one frame")
    return rows[np.lexsort((rows[:, 1], rows[:, 0]))]


def observed_states(positions: np.ndarray, valid: np.ndarray, dt: float = DT) -> np.ndarray:
    """``[x, y, vx, vy, heading]`` from observed positions alone.

    :param positions: (A, S, 2) positions; entries where ``valid`` is False are ignored
    :param valid: (A, S) bool, True where observed
    :param dt: time between steps [s]
    :return: (A, S, 5) states, zero where not valid
    """
    positions = np.asarray(positions, dtype=float)
    valid = np.asarray(valid, dtype=bool)
    if positions.ndim != 3 or positions.shape[2] != 2 or valid.shape != positions.shape[:2]:
        raise ValueError(f"positions must be (A, S, 2) and valid (A, S), got {positions.shape} and {valid.shape}")
    step_velocity = np.diff(positions, axis=1) / dt  # (A, S-1, 2): from step s to s+1
    both = valid[:, 1:] & valid[:, :-1]
    velocity = np.zeros_like(positions)
    # Backward difference where the step before was observed ...
    velocity[:, 1:] = np.where(both[..., None], step_velocity, 0.0)
    # ... else forward difference to the next observed step (the first step of a run).
    first_of_run = both & ~np.concatenate([np.zeros((len(valid), 1), bool), both[:, :-1]], axis=1)
    velocity[:, :-1] = np.where(first_of_run[..., None], step_velocity, velocity[:, :-1])

    heading = np.zeros(positions.shape[:2])
    speed = np.linalg.norm(velocity, axis=2)
    direction = np.arctan2(velocity[..., 1], velocity[..., 0])
    previous = np.zeros(len(positions))
    for step in range(positions.shape[1]):
        moving = valid[:, step] & (speed[:, step] > STILL_SPEED)
        heading[:, step] = np.where(moving, direction[:, step], previous)
        previous = heading[:, step]
    states = np.concatenate([positions, velocity, heading[..., None]], axis=2)
    return np.where(valid[..., None], states, 0.0)


@dataclass(frozen=True)
class Windows:
    """Observed/future windows as arrays, with each window's neighbours in CSR layout.

    Window ``w``'s neighbours are rows ``neighbour_start[w]:neighbour_start[w + 1]`` of
    ``neighbour_id``, ``neighbour_obs`` and ``neighbour_valid``, on the same 8 observed steps.
    """

    files: tuple[str, ...]  # scene file names; file_index points into this
    file_index: np.ndarray  # (W,) int
    ped_id: np.ndarray  # (W,) int, the target pedestrian
    frame: np.ndarray  # (W,) int, frame of the last observed step
    obs: np.ndarray  # (W, 8, 2) observed positions
    future: np.ndarray  # (W, 12, 2) the positions that follow
    neighbour_start: np.ndarray  # (W + 1,) int
    neighbour_id: np.ndarray  # (N,) int
    neighbour_obs: np.ndarray  # (N, 8, 2), zero where not valid
    neighbour_valid: np.ndarray  # (N, 8) bool

    def __len__(self) -> int:
        return len(self.ped_id)

    def neighbours(self, window: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Ids (n,), observed positions (n, 8, 2) and valid mask (n, 8) of one window's neighbours."""
        rows = slice(self.neighbour_start[window], self.neighbour_start[window + 1])
        return self.neighbour_id[rows], self.neighbour_obs[rows], self.neighbour_valid[rows]

    def scene(self, window: int) -> Scene:
        """The Scene at the window's last observed step; the target pedestrian is ``ego_id``.

        :param window: window index
        :return: the target (row 0) and its neighbours, history 7 steps + now at dt 0.4 s, no lanes
        """
        if not 0 <= window < len(self):
            raise ValueError(f"window {window} out of range 0..{len(self) - 1}")
        ids, neighbour_obs, neighbour_valid = self.neighbours(window)
        positions = np.concatenate([self.obs[window][None], neighbour_obs])
        valid = np.concatenate([np.ones((1, OBS_STEPS), bool), neighbour_valid])
        return Scene(
            time=float(self.frame[window]) * DT / FRAME_STEP,
            dt=DT,
            agent_ids=np.concatenate([[self.ped_id[window]], ids]).astype(np.int64),
            ego_id=int(self.ped_id[window]),
            history=observed_states(positions, valid),
            valid=valid,
            size=np.tile(PEDESTRIAN_SIZE, (len(positions), 1)),
            lanes=[],
        )

    def subset(self, indices: np.ndarray) -> Windows:
        """The windows at ``indices`` (an index array or a boolean mask), neighbours included."""
        indices = np.arange(len(self))[np.asarray(indices)]
        counts = self.neighbour_start[indices + 1] - self.neighbour_start[indices]
        start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        rows = np.repeat(self.neighbour_start[indices] - start[:-1], counts) + np.arange(start[-1])
        return Windows(
            self.files, self.file_index[indices], self.ped_id[indices], self.frame[indices], self.obs[indices],
            self.future[indices], start, self.neighbour_id[rows], self.neighbour_obs[rows], self.neighbour_valid[rows],
        )  # fmt: skip

    @staticmethod
    def concatenate(parts: Sequence[Windows]) -> Windows:
        """All windows of ``parts`` in order; file names are merged."""
        if not parts:
            raise ValueError("concatenate needs at least one Windows")
        files = list(dict.fromkeys(name for part in parts for name in part.files))
        offsets = np.cumsum([0] + [len(part.neighbour_id) for part in parts[:-1]])
        file_maps = [np.array([files.index(name) for name in part.files], dtype=np.int64) for part in parts]
        neighbour_starts = [part.neighbour_start[1:] + offset for part, offset in zip(parts, offsets)]
        return Windows(
            files=tuple(files),
            file_index=np.concatenate([file_map[part.file_index] for file_map, part in zip(file_maps, parts)]),
            ped_id=np.concatenate([part.ped_id for part in parts]),
            frame=np.concatenate([part.frame for part in parts]),
            obs=np.concatenate([part.obs for part in parts]),
            future=np.concatenate([part.future for part in parts]),
            neighbour_start=np.concatenate([[0]] + neighbour_starts).astype(np.int64),
            neighbour_id=np.concatenate([part.neighbour_id for part in parts]),
            neighbour_obs=np.concatenate([part.neighbour_obs for part in parts]),
            neighbour_valid=np.concatenate([part.neighbour_valid for part in parts]),
        )


def windows_from_tracks(
    tracks: np.ndarray, name: str, neighbour_radius: float | None = None, min_neighbour_steps: int = 2
) -> Windows:
    """Every 8 + 12 window of one scene.

    :param tracks: (N, 4) rows ``[frame, ped, x, y]`` as ``read_tracks`` returns
    :param name: the scene file's name, stored in ``Windows.files``
    :param neighbour_radius: keep neighbours within this distance of the target now [m]; None keeps all
    :param min_neighbour_steps: a neighbour must be observed on at least this many of the 8 steps
    :return: the windows, ordered by time, then pedestrian id
    """
    if neighbour_radius is not None and neighbour_radius <= 0:
        raise ValueError(f"neighbour_radius must be positive or None, got {neighbour_radius}")
    if not 1 <= min_neighbour_steps <= OBS_STEPS:
        raise ValueError(f"min_neighbour_steps must be in 1..{OBS_STEPS}, got {min_neighbour_steps}")
    # Dense (pedestrian, step) grid: tracks are short and scenes small, so this is cheap.
    peds, ped_row = np.unique(tracks[:, 1].astype(np.int64), return_inverse=True)
    first_frame = int(tracks[:, 0].min())
    step = ((tracks[:, 0] - first_frame) // FRAME_STEP).astype(np.int64)
    num_steps = int(step.max()) + 1
    positions = np.zeros((len(peds), num_steps, 2))
    present = np.zeros((len(peds), num_steps), dtype=bool)
    positions[ped_row, step] = tracks[:, 2:4]
    present[ped_row, step] = True

    # counts[p, s] = steps present among s .. s + k - 1, from a running sum.
    running = np.concatenate([np.zeros((len(peds), 1), np.int64), np.cumsum(present, axis=1)], axis=1)
    full = running[:, WINDOW_STEPS:] - running[:, :-WINDOW_STEPS] == WINDOW_STEPS  # (P, num_steps - 19)
    starts, targets = np.nonzero(full.T)  # ordered by start step, then pedestrian
    observed_count = running[:, OBS_STEPS:] - running[:, :-OBS_STEPS]  # steps present in the 8 ending at s + 7

    neighbour_rows, neighbour_counts = [], []
    for start, target in zip(starts, targets):
        now = start + OBS_STEPS - 1
        candidates = present[:, now] & (observed_count[:, start] >= min_neighbour_steps)
        candidates[target] = False
        if neighbour_radius is not None:
            candidates &= np.linalg.norm(positions[:, now] - positions[target, now], axis=1) <= neighbour_radius
        rows = np.flatnonzero(candidates)
        neighbour_rows.append(rows)
        neighbour_counts.append(len(rows))
    obs_steps = starts[:, None] + np.arange(OBS_STEPS)
    future_steps = starts[:, None] + OBS_STEPS + np.arange(FUTURE_STEPS)
    neighbour_row = np.concatenate(neighbour_rows or [np.zeros(0, np.int64)]).astype(np.int64)
    neighbour_steps = np.repeat(obs_steps, neighbour_counts, axis=0)
    neighbour_valid = present[neighbour_row[:, None], neighbour_steps]
    return Windows(
        files=(name,),
        file_index=np.zeros(len(starts), dtype=np.int64),
        ped_id=peds[targets],
        frame=first_frame + (starts + OBS_STEPS - 1) * FRAME_STEP,
        obs=positions[targets[:, None], obs_steps],
        future=positions[targets[:, None], future_steps],
        neighbour_start=np.concatenate([[0], np.cumsum(neighbour_counts)]).astype(np.int64),
        neighbour_id=peds[neighbour_row],
        neighbour_obs=np.where(neighbour_valid[..., None], positions[neighbour_row[:, None], neighbour_steps], 0.0),
        neighbour_valid=neighbour_valid,
    )


def load_windows(data_dir: str | Path, files: Sequence[str], **options) -> Windows:
    """Windows of several scene files, concatenated in the given order.

    :param data_dir: the folder of ``<name>.txt`` files
    :param files: scene file names without ".txt"
    :param options: ``neighbour_radius``, ``min_neighbour_steps`` (see ``windows_from_tracks``)
    :return: the windows
    """
    if not files:
        raise ValueError("no ETH/UCY files given")
    data_dir = Path(data_dir)
    return Windows.concatenate([windows_from_tracks(read_tracks(data_dir / f"{name}.txt"), name, **options) for name in files])


def split_by_time(windows: Windows, val_fraction: float) -> tuple[Windows, Windows]:
    """Split one file's windows at a frame: before it training, after it validation.

    :param windows: windows of a single file
    :param val_fraction: share of the file's frame range, at its end, that goes to validation
    :return: (training windows, validation windows); windows across the cut are dropped
    """
    if not 0 <= val_fraction < 1:
        raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction}")
    if len(windows) == 0 or val_fraction == 0:
        return windows, windows.subset(np.zeros(len(windows), bool))
    first_obs = windows.frame - (OBS_STEPS - 1) * FRAME_STEP
    last_future = windows.frame + FUTURE_STEPS * FRAME_STEP
    first, last = first_obs.min(), last_future.max()
    cut = first + round((1 - val_fraction) * (last - first) / FRAME_STEP) * FRAME_STEP
    return windows.subset(last_future < cut), windows.subset(first_obs >= cut)


def train_val_windows(data_dir: str | Path, split: str, val_fraction: float = 0.2, **options) -> tuple[Windows, Windows]:
    """Training and validation windows of a split, validation cut off each training file by time.

    :param data_dir: the folder of ``<name>.txt`` files
    :param split: one of ``SPLITS``
    :param val_fraction: share of each training file's frame range, at its end, used for validation
    :param options: ``neighbour_radius``, ``min_neighbour_steps`` (see ``windows_from_tracks``)
    :return: (training windows, validation windows)
    """
    train_files, _ = split_files(split)
    parts = [split_by_time(load_windows(data_dir, [name], **options), val_fraction) for name in train_files]
    return Windows.concatenate([train for train, _ in parts]), Windows.concatenate([val for _, val in parts])


def test_windows(data_dir: str | Path, split: str, **options) -> Windows:
    """Every window of a split's test files.

    :param data_dir: the folder of ``<name>.txt`` files
    :param split: one of ``SPLITS``
    :param options: ``neighbour_radius``, ``min_neighbour_steps`` (see ``windows_from_tracks``)
    :return: the test windows
    """
    _, test_files = split_files(split)
    return load_windows(data_dir, test_files, **options)
