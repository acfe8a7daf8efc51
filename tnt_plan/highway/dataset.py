"""On-disk training windows from highway-env episodes (format in docs/data-format.md).

A data set is a folder of ``episode_NNNNN.npz`` files (uncompressed, one per episode) and a
``manifest.json``. Each episode file holds every vehicle's 10 Hz track, the lane centerlines its
vehicles drove past, and the list of windows ``(agent row, step)``: the agent is observed at
``step`` and for all ``FUTURE_STEPS`` after it. ``WindowDataset`` turns a window into a Scene
centred on that agent plus its true future, loading one episode file at a time.
"""

from __future__ import annotations

import io
import json
import zipfile
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from tnt_plan.highway.envs import DT
from tnt_plan.highway.recorder import LANE_RANGE
from tnt_plan.scene import FUTURE_STEPS, HISTORY_STEPS, Lane, Scene

FORMAT_VERSION = 4  # 2: lane_starts; 3: lane_coverage; 4: open lane ends sampled on (tnt_plan.highway.lanes)
FORMAT_2_LANE_COVERAGE = 100.0  # m: what format-2 files' lanes cover (their generator's LANE_RANGE)
EPISODE_KEYS = (
    "scenario", "episode", "seed", "traffic", "agent_ids", "ego_id", "states", "valid", "size",
    "lane_ids", "lane_widths", "lane_speed_limits", "lane_starts", "lane_coverage", "lane_offsets", "lane_points", "windows",
)  # fmt: skip


def episode_path(folder: Path, episode: int) -> Path:
    return Path(folder) / f"episode_{episode:05d}.npz"


def episode_bytes(*, scenario, episode, seed, traffic, agent_ids, ego_id, states, valid, size, lanes, lane_coverage, windows) -> bytes:
    """An episode file's contents.

    :param lane_coverage: ``lanes`` hold every lane point within this distance of every vehicle at every step [m]
    """
    offsets = np.cumsum([0] + [len(lane.centerline) for lane in lanes]).astype(np.int64)
    points = np.concatenate([lane.centerline for lane in lanes]) if lanes else np.zeros((0, 2))
    arrays = dict(
        scenario=np.array(scenario),
        episode=np.array(episode, dtype=np.int64),
        seed=np.array(seed, dtype=np.int64),
        traffic=np.array(json.dumps(traffic, sort_keys=True)),
        agent_ids=np.asarray(agent_ids, dtype=np.int64),
        ego_id=np.array(ego_id, dtype=np.int64),
        states=np.asarray(states, dtype=np.float32),
        valid=np.asarray(valid, dtype=bool),
        size=np.asarray(size, dtype=np.float32),
        lane_ids=np.array([lane.id for lane in lanes], dtype=str),
        lane_widths=np.array([lane.width for lane in lanes], dtype=np.float32),
        lane_speed_limits=np.array([lane.speed_limit or np.nan for lane in lanes], dtype=np.float32),
        lane_starts=np.array([lane.start for lane in lanes], dtype=np.float64),
        lane_coverage=np.array(lane_coverage, dtype=np.float64),
        lane_offsets=offsets,
        lane_points=points.astype(np.float32),
        windows=np.asarray(windows, dtype=np.int32).reshape(-1, 2),
    )
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    return buffer.getvalue()


def _read(path: Path, keys: tuple[str, ...]) -> dict:
    try:
        with np.load(path, allow_pickle=False) as data:
            present = set(data.files)
            arrays = {key: data[key] for key in keys if key in present}
    except (OSError, EOFError, ValueError, zipfile.BadZipFile) as error:
        raise ValueError(f"{path}: corrupt or unreadable episode file ({error})") from error
    missing = [key for key in keys if key not in arrays]
    if "lane_starts" in missing and "lane_ids" not in missing:
        raise ValueError(f"{path}: an episode file of format 1 (no lane_starts); regenerate the data set with tnt-plan generate")
    if missing == ["lane_coverage"]:  # format 2: its lanes covered 100 m, which windows then say (and TNT refuses)
        arrays["lane_coverage"] = np.array(FORMAT_2_LANE_COVERAGE)
        missing = []
    if missing:
        raise ValueError(f"{path}: not an episode file, missing {missing}")
    return arrays


def load_episode(path: Path) -> dict:
    """Read an episode file fully; ValueError if it is missing keys or unreadable."""
    return _read(path, EPISODE_KEYS)


def episode_lanes(data: dict) -> list[Lane]:
    offsets = data["lane_offsets"]
    points = data["lane_points"].astype(float)
    limits, starts = data["lane_speed_limits"], data["lane_starts"]
    return [
        Lane(str(identifier), points[offsets[i] : offsets[i + 1]], float(width), float(limits[i]) if np.isfinite(limits[i]) else None, float(starts[i]))
        for i, (identifier, width) in enumerate(zip(data["lane_ids"], data["lane_widths"]))
    ]


@dataclass(frozen=True)
class Window:
    """One training sample: a Scene centred on ``agent_id`` (its ego_id) and that agent's true future.

    ``condition`` is another agent of the scene with its true future, what a conditioned predictor reads as that
    agent's plan: one drawn from the others with a full future (the same for a window whoever reads it), or None.
    """

    scene: Scene
    agent_id: int
    future: np.ndarray  # (FUTURE_STEPS, 2) world positions at dt ... FUTURE_STEPS dt
    scenario: str
    condition: tuple[int, np.ndarray] | None = None  # (agent id, (FUTURE_STEPS, 2) its world positions)


def episode_files(folder: Path) -> list[Path]:
    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"data folder {folder} does not exist")
    files = sorted(folder.glob("episode_*.npz"))
    if not files:
        raise ValueError(f"data folder {folder} holds no episode_*.npz files")
    return files


class WindowDataset:
    """Random access to the windows of one or more data folders, one episode file in memory at a time.

    :param folders: data folders written by ``tnt-plan generate``
    :param agent_range: other agents within this distance of the centre agent are its context [m]
    :param lane_range: lane points within this distance of the centre agent are kept [m]; the default is
        what TNT reads around an agent (``TNTConfig().scene_radius``)
    """

    def __init__(self, *folders: str | Path, agent_range: float = 60.0, lane_range: float = LANE_RANGE, cache_episodes: int = 4):
        if not folders:
            raise ValueError("WindowDataset needs at least one data folder")
        self.folders = tuple(Path(folder) for folder in folders)
        self.files = [path for folder in folders for path in episode_files(folder)]
        self.agent_range = agent_range
        self.lane_range = lane_range
        self._windows = [_read(path, ("windows",))["windows"] for path in self.files]
        self._starts = np.concatenate([[0], np.cumsum([len(w) for w in self._windows])]).astype(np.int64)
        self._load = lru_cache(maxsize=cache_episodes)(self._load_uncached)

    @classmethod
    def for_predictor(cls, folder: str | Path, config) -> WindowDataset:
        """One folder's windows cut as a predictor with this config reads them (its ``agent_range`` and ``scene_radius``)."""
        return cls(folder, agent_range=config.agent_range, lane_range=config.scene_radius)

    def __len__(self) -> int:
        return int(self._starts[-1])

    def _load_uncached(self, file_number: int) -> tuple[dict, list[Lane]]:
        data = load_episode(self.files[file_number])
        return data, episode_lanes(data)

    def indices(self, stride: int = 1) -> np.ndarray:
        """Global indices of the windows whose step is a multiple of ``stride`` (consecutive windows overlap heavily)."""
        if stride < 1:
            raise ValueError(f"stride must be >= 1, got {stride}")
        return np.concatenate([start + np.flatnonzero(w[:, 1] % stride == 0) for start, w in zip(self._starts, self._windows)])

    def select(self, stride: int, max_windows: int | None, seed: int = 0) -> np.ndarray:
        """Windows whose step is a multiple of ``stride``, at most ``max_windows`` of them (a seeded subset)."""
        indices = self.indices(stride)
        if max_windows is not None and len(indices) > max_windows:
            indices = np.sort(np.random.default_rng(seed).choice(indices, max_windows, replace=False))
        return indices

    def locate(self, index: int) -> tuple[int, int]:
        """(file number, window row) of global window ``index``."""
        if not 0 <= index < len(self):
            raise IndexError(f"window index {index} out of range for {len(self)} windows")
        file_number = int(np.searchsorted(self._starts, index, side="right") - 1)
        return file_number, int(index - self._starts[file_number])

    def __getitem__(self, index: int) -> Window:
        file_number, row = self.locate(int(index))
        data, lanes = self._load(file_number)
        agent_row, step = (int(v) for v in data["windows"][row])
        return window_from_episode(data, lanes, agent_row, step, self.agent_range, self.lane_range)

    def __iter__(self):
        for index in range(len(self)):
            yield self[index]


def describe_folder(folder: str | Path, show: int = 5) -> str:
    """What a data folder holds (``tnt-plan inspect``): its episodes, vehicles, steps and windows, then ``show``
    windows drawn with seed 0, each as the scene a predictor reads and how far its agent moves."""
    from collections import Counter

    dataset = WindowDataset(folder)
    agents, steps, scenarios = 0, 0, Counter()
    for path in dataset.files:
        episode = load_episode(path)
        agents += len(episode["agent_ids"])
        steps += episode["states"].shape[1]
        scenarios[str(episode["scenario"])] += 1
    lines = [f"{folder}: {len(dataset.files)} episodes ({dict(scenarios)}), {agents} vehicles, {steps} recorded steps, {len(dataset)} windows"]
    rng = np.random.default_rng(0)
    shown = rng.choice(len(dataset), size=min(show, len(dataset)), replace=False) if len(dataset) else []
    for index in shown:
        window = dataset[int(index)]
        scene = window.scene
        state = scene.current(window.agent_id)
        travelled = np.linalg.norm(window.future[-1] - state[:2])
        lines.append(
            f"  window {int(index)} [{window.scenario}] agent {window.agent_id} at t={scene.time:.1f}s: "
            f"{scene.num_agents} agents, {int(scene.valid[scene.index_of(window.agent_id)].sum())}/{scene.history.shape[1]} history steps, "
            f"{len(scene.lanes)} lanes ({sum(len(l.centerline) for l in scene.lanes)} points), "
            f"speed {np.hypot(*state[2:4]):.1f} m/s, moves {travelled:.1f} m in {len(window.future) * scene.dt:.1f} s"
        )
    return "\n".join(lines)


def window_from_episode(data: dict, lanes: list[Lane], agent_row: int, step: int, agent_range: float, lane_range: float) -> Window:
    """Cut the window of ``agent_row`` at ``step`` out of a loaded episode."""
    states, valid = data["states"], data["valid"]
    lo = step - HISTORY_STEPS
    pad = max(0, -lo)
    history = states[:, max(lo, 0) : step + 1].astype(float)
    history_valid = valid[:, max(lo, 0) : step + 1]
    if pad:
        history = np.concatenate([np.zeros((len(states), pad, 5)), history], axis=1)
        history_valid = np.concatenate([np.zeros((len(states), pad), dtype=bool), history_valid], axis=1)
    centre = states[agent_row, step, :2].astype(float)
    near = valid[:, step] & (np.linalg.norm(states[:, step, :2] - centre, axis=1) <= agent_range)
    near[agent_row] = True
    rows = np.flatnonzero(near)
    kept_lanes = [cropped for lane in lanes if (cropped := lane.crop(centre, lane_range)) is not None and len(cropped.centerline) >= 2]
    covered = min(lane_range, float(data["lane_coverage"]))  # no more than the file holds
    agent_id = int(data["agent_ids"][agent_row])
    scene = Scene(
        time=step * DT,
        dt=DT,
        agent_ids=data["agent_ids"][rows],
        ego_id=agent_id,
        history=history[rows],
        valid=history_valid[rows],
        size=data["size"][rows].astype(float),
        lanes=kept_lanes,
        lane_region=(centre, covered),
    )
    future = states[agent_row, step + 1 : step + 1 + FUTURE_STEPS, :2].astype(float)
    others = rows[(rows != agent_row) & valid[rows, step + 1 : step + 1 + FUTURE_STEPS].all(axis=1)]
    condition = None
    if len(others):
        other = int(np.random.default_rng([int(data.get("episode", 0)), agent_row, step]).choice(others))
        condition = (int(data["agent_ids"][other]), states[other, step + 1 : step + 1 + FUTURE_STEPS, :2].astype(float))
    return Window(scene=scene, agent_id=agent_id, future=future, scenario=str(data["scenario"]), condition=condition)


def full_future_windows(valid: np.ndarray, future_steps: int = FUTURE_STEPS) -> np.ndarray:
    """Every (agent row, step) observed at step and for all ``future_steps`` after it."""
    num_steps = valid.shape[1]
    if num_steps <= future_steps:
        return np.zeros((0, 2), dtype=np.int32)
    # run[a, t] = valid[a, t] and valid[a, t + 1 .. t + future_steps], via a cumulative sum.
    counts = np.concatenate([np.zeros((len(valid), 1), dtype=np.int64), np.cumsum(valid, axis=1)], axis=1)
    span = counts[:, future_steps + 1 :] - counts[:, : num_steps - future_steps]
    rows, steps = np.nonzero(span == future_steps + 1)
    return np.stack([rows, steps], axis=1).astype(np.int32)
