"""Training sets: featurised (scene, agent, future) samples, cached on disk.

``build_training_set`` takes any iterable of ``(scene, agent_id, future)`` with ``future`` (T, 2) in the
world frame (highway-env episodes, ETH/UCY, ...), or ``(scene, agent_id, future, condition)`` with another agent's
true future as its plan (``SceneFeaturizer``'s ``condition``), read by a conditioned config. ``windows_training_set`` builds and caches one data
folder's set from a window dataset (``tnt_plan.highway.dataset.WindowDataset``: ``folders``, ``files``,
``select`` and ``dataset[i]`` with ``.scene``, ``.agent_id``, ``.future``, ``.scenario``); it is named by
what it reads, not imported, since the predictor imports only the vocabulary.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, fields, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from predictor.config import TNTConfig
from predictor.features import SceneFeaturizer, plan_in_context
from predictor.geometry import rotation
from predictor.samples import Samples
from tnt_plan.io import write_atomic
from tnt_plan.scene import Scene

# The config fields that change features; a cache made with other values is not reused.
FEATURE_FIELDS = (
    "encoder", "history_steps", "future_steps", "dt", "agent_range", "lane_range", "lane_behind", "lane_vector_length", "polyline_vectors",
    "position_scale", "speed_scale", "target_mode", "target_spacing", "max_candidates", "candidate_behind",
    "reach_acceleration", "reach_margin",
    "grid_size", "grid_cell", "grid_centre", "conditioned",
)  # fmt: skip
# 2: lanes anchored to Lane.start; 3: shared polylines (context, poses), whole segments, reach; 4: candidate directions;
# 5: candidate paths (predictor.branches); 6: plan polylines (conditioned)
CACHE_VERSION = 6
NOISE_SEED = 13  # the history noise of a window is drawn from (this, window index)


@dataclass
class TrainingSet:
    """Samples plus their futures in the agent frame and a label per sample (scenario name)."""

    samples: Samples
    futures: np.ndarray  # (S, T, 2) agent frame
    labels: np.ndarray  # (S,) str

    def __len__(self) -> int:
        return len(self.futures)

    def batch(self, indices: np.ndarray, drop_plans: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """The padded batch of ``indices``; ``drop_plans`` (B,) bool leaves those samples' plan polylines out of their
        context (``TNTConfig.condition_dropout``)."""
        arrays = self.samples.pad(indices)
        arrays["future"] = self.futures[indices].astype(np.float32)
        return arrays if drop_plans is None else without_plans(arrays, drop_plans)

    def save(self, path: Path) -> None:
        arrays = {f.name: getattr(self.samples, f.name) for f in fields(Samples)}
        arrays["polylines"] = arrays["polylines"].astype(np.float16)  # halves the cache; features are O(1)
        write_atomic(path, lambda handle: np.savez(handle, futures=self.futures, labels=self.labels, **arrays))

    @staticmethod
    def load(path: Path) -> TrainingSet:
        try:
            with np.load(path, allow_pickle=False) as data:
                samples = Samples(**{f.name: data[f.name] for f in fields(Samples)})
                return TrainingSet(samples, data["futures"], data["labels"])
        except (OSError, KeyError, ValueError) as error:
            raise ValueError(f"{path}: corrupt or incomplete training set cache ({error})") from error

    @staticmethod
    def concatenate(parts: list[TrainingSet]) -> TrainingSet:
        return TrainingSet(
            Samples.concatenate([p.samples for p in parts]),
            np.concatenate([p.futures for p in parts]),
            np.concatenate([p.labels for p in parts]),
        )


def without_plans(arrays: dict[str, np.ndarray], drop: np.ndarray | bool) -> dict[str, np.ndarray]:
    """``Samples.pad``'s arrays with the plan polylines of the samples ``drop`` ((B,) bool, or one bool for all) masked
    out of their context: those samples are forecast as if no one's plan were known."""
    drop = np.broadcast_to(np.asarray(drop, dtype=bool), arrays["context_mask"].shape[:1])
    arrays["context_mask"] = arrays["context_mask"] & ~(plan_in_context(arrays["polylines"], arrays["context"]) & drop[:, None])
    return arrays


def perturb_history(scene: Scene, sigma: float, rng: np.random.Generator) -> Scene:
    """``scene`` with N(0, sigma^2) added to every observed past x and y of every agent (now and the future untouched).

    Every agent, the scene's ego too: a training window's ego is the agent it predicts, whose
    observed past is as noisy in use as the others'. The current positions stay: they set each
    agent's frame and the lanes a window holds around it (``Scene.lane_region``).
    """
    if sigma == 0:
        return scene
    noise = rng.normal(scale=sigma, size=(scene.history.shape[0], scene.history.shape[1] - 1, 2))
    history = scene.history.copy()
    history[:, :-1, :2] += np.where(scene.valid[:, :-1, None], noise, 0.0)
    return replace(scene, history=history)


def build_training_set(windows: Iterable, config: TNTConfig, label: str = "", total: int | None = None, progress: bool = True) -> TrainingSet:
    """Featurise ``(scene, agent_id, future)`` windows one at a time."""
    featurizer = SceneFeaturizer(config)
    parts, futures = [], []
    for scene, agent_id, future, *condition in tqdm(windows, total=total, desc=f"features {label}".strip(), unit="window", disable=not progress):
        future = np.asarray(future, dtype=float)
        if future.shape != (config.future_steps, 2):
            raise ValueError(f"future must have shape ({config.future_steps}, 2), got {future.shape}")
        sample = featurizer(scene, [agent_id], condition[0] if condition else None)
        futures.append((future - sample.origins[0]) @ rotation(sample.headings[0]).T)
        parts.append(sample)
    if not parts:
        raise ValueError(f"no windows to build the training set {label!r} from")
    return TrainingSet(Samples.concatenate(parts), np.array(futures, dtype=np.float32), np.array([label] * len(parts)))


def cache_key(config: TNTConfig, **extra) -> str:
    """Short hash of the feature settings and the window selection, used in cache file names."""
    described = {name: getattr(config, name) for name in FEATURE_FIELDS} | extra | {"version": CACHE_VERSION}
    return hashlib.sha1(json.dumps(described, sort_keys=True, default=str).encode()).hexdigest()[:10]


def cached_training_set(path: Path, build) -> TrainingSet:
    """Load ``path`` if a complete cache is there, otherwise ``build()`` and save it atomically."""
    path = Path(path)
    if path.exists():
        try:
            return TrainingSet.load(path)
        except ValueError:
            path.unlink()  # an unreadable cache is rebuilt, never trusted
    build().save(path)
    return TrainingSet.load(path)  # as a rerun reads it (float16 polylines): the first run and a rerun score the same


def noisy_windows(dataset, indices: np.ndarray, noise: float) -> Iterator[tuple[Scene, object]]:
    """(scene, window) of the selected windows, each history perturbed by ``noise`` [m] (the same draw for a
    window whoever reads it: training, eval-pred and its baselines)."""
    for index in indices:
        window = dataset[int(index)]
        yield perturb_history(window.scene, noise, np.random.default_rng([NOISE_SEED, int(index)])), window


def windows_training_set(dataset, config: TNTConfig, stride: int, max_windows: int | None = None, progress: bool = True, noise: float = 0.0) -> TrainingSet:
    """The featurised windows of one data folder's dataset, cached in that folder.

    :param dataset: one folder's windows, cut as ``config`` reads them (``WindowDataset.for_predictor``)
    :param noise: sigma [m] of the position noise on the windows' histories (``perturb_history``):
        ``config.history_noise`` for training with augmentation, a test level for evaluation
    """
    if len(dataset.folders) != 1:
        raise ValueError(f"a training set is cached per data folder; got {len(dataset.folders)} folders")
    if (dataset.agent_range, dataset.lane_range) != (config.agent_range, config.scene_radius):
        raise ValueError(
            f"the windows are cut at agent_range {dataset.agent_range} m, lane_range {dataset.lane_range} m; the model reads "
            f"{config.agent_range} m and {config.scene_radius} m (WindowDataset.for_predictor)"
        )
    folder = dataset.folders[0]
    indices = dataset.select(stride, max_windows)
    extra = {"noise": noise} if noise else {}  # clean sets keep their cache names
    key = cache_key(config, stride=stride, max_windows=max_windows, files=len(dataset.files), windows=len(dataset), **extra)
    label = str(dataset[int(indices[0])].scenario) if len(indices) else folder.name

    def windows():
        for scene, window in noisy_windows(dataset, indices, noise):
            yield scene, window.agent_id, window.future, window.condition

    return cached_training_set(
        folder / f"tnt_features_{key}.npz", lambda: build_training_set(windows(), config, label=label, total=len(indices), progress=progress)
    )


def training_set(datasets: Iterable, config: TNTConfig, stride: int, max_windows: int | None = None, progress: bool = True, noise: float = 0.0) -> TrainingSet:
    """``windows_training_set`` of each folder's dataset, concatenated."""
    return TrainingSet.concatenate([windows_training_set(d, config, stride, max_windows, progress, noise) for d in datasets])
