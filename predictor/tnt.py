"""``TNT``: the predictor people use. Loads shipped weights, forecasts a Scene in one batched pass."""

from __future__ import annotations

import io
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from predictor.config import TNTConfig
from predictor.features import SceneFeaturizer
from predictor.geometry import to_world_frames
from predictor.inference import Inference, infer, to_tensors
from predictor.metrics import probability_bins
from predictor.runtime import OnnxNetwork
from predictor.models.tnt_net import TNTNet
from tnt_plan.forecast import AgentForecast, TargetSelection
from tnt_plan.io import write_atomic
from tnt_plan.scene import Scene

WEIGHTS_DIR = Path(__file__).parent / "weights"
PATH_WEIGHTS = WEIGHTS_DIR / "tnt_highway_path.pt"  # directions and path residuals, ranked by phi x p_target (make weights-path)
# The default since issue 30: the path weights, branch coverage, calibrated probabilities and position errors.
SHIPPED_WEIGHTS = PATH_WEIGHTS
PREVIOUS_WEIGHTS = WEIGHTS_DIR / "tnt_highway.pt"  # the default before: positions only, the paper's phi ranking, plain NMS
REFERENCE_WEIGHTS = WEIGHTS_DIR / "tnt_highway_agent.pt"  # the paper's agent-centric encoder, same recipe (make weights-reference)
NOISE_WEIGHTS = WEIGHTS_DIR / "tnt_highway_noise0.5.pt"  # trained with 0.5 m of history noise (make weights-noise)
HEADING_WEIGHTS = WEIGHTS_DIR / "tnt_highway_heading.pt"  # stage 1 reads the candidates' lane directions (make weights-heading)
# The path recipe trained on today's traffic and conditioned on one agent's plan: it reads Scene.ego_plan (make weights-interactive)
INTERACTIVE_WEIGHTS = WEIGHTS_DIR / "tnt_highway_interactive.pt"
FILE_FORMAT = "tnt-plan/tnt-weights"
FILE_VERSION = 2  # 2: TNTConfig.encoder, reach, plateau schedule
_SHIPPED = object()
RUNTIMES = ("onnx", "torch")


def _load_failure(source: Path | io.BytesIO) -> str:
    """Why a weights file did not load, in a few words."""
    if isinstance(source, io.BytesIO):
        source.seek(0)
    if not zipfile.is_zipfile(source):
        return "not a torch archive (truncated, damaged or another kind of file)"
    return "a torch archive that does not hold plain tensors and values (damaged, or saved by other code)"


def weights_file(path: str | Path) -> Path:
    """``path`` as a weights file to read; ValueError if it is a folder or missing."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"weights {path} is a folder, not a weights file")
    if not path.is_file():
        raise ValueError(f"weights file {path} does not exist")
    return path


def read_weights(path: str | Path | bytes) -> tuple[TNTConfig, dict, PositionErrors | None]:
    """Config, state dict and position errors (if the file has them) from a weights file (or its bytes, as a Ray task
    gets them from the object store); ValueError if it is missing, corrupt or not ours."""
    if isinstance(path, bytes):
        source, path = io.BytesIO(path), "(bytes)"
    else:
        path = source = weights_file(path)
    try:
        payload = torch.load(source, map_location="cpu", weights_only=True)
    except Exception as error:  # torch's safe unpickler fails on random bytes with any error (IndexError, KeyError, ...)
        # torch's own message advises weights_only=False, which is unsafe and no help for a damaged file
        raise ValueError(f"weights file {path} is corrupt or not a tnt-plan weights file: {_load_failure(source)}") from error
    if not isinstance(payload, dict) or payload.get("format") != FILE_FORMAT:
        raise ValueError(f"weights file {path} is not a tnt-plan TNT weights file")
    config = payload.get("config")
    if payload.get("version") == 1 and isinstance(config, dict):
        config = _version_1_config(config)
    elif payload.get("version") != FILE_VERSION:
        raise ValueError(f"weights file {path} has version {payload.get('version')}, expected {FILE_VERSION}")
    if isinstance(config, dict):
        # Files from before the cosine schedule were trained on the plateau rule, and from before each optional input without it.
        old = {
            "lr_schedule": "plateau", "candidate_heading": False, "candidate_path": False, "score_target_probability": False,
            "selection": "nms", "mode_temperature": 1.0,
        }  # fmt: skip
        config = {**old, **config}
    if "state_dict" not in payload:
        raise ValueError(f"weights file {path} holds no state_dict")
    try:
        config = TNTConfig.from_dict(config)
    except (TypeError, ValueError) as error:
        raise ValueError(f"weights file {path} has an invalid config ({error})") from error
    errors = payload.get("position_errors")
    try:
        errors = None if errors is None else PositionErrors.from_dict(errors, config.future_steps)
    except (TypeError, KeyError, ValueError) as error:
        raise ValueError(f"weights file {path} has invalid position errors ({error})") from error
    return config, payload["state_dict"], errors


@dataclass(frozen=True)
class PositionErrors:
    """How far the truth lay from the mode it took, by that mode's probability: what ``AgentForecast.position_std`` says.

    Measured on validation scenes (``tnt-plan calibrate``): per bin of the closest mode's probability and per horizon
    step, the 90 % quantile of its |along| and |across| error over 1.645, the sigma of a Gaussian with that quantile.
    """

    edges: np.ndarray  # (B + 1,) probability bin edges, 0 to 1
    std: np.ndarray  # (B, T, 2) [along, across] sigma, m
    command: str = ""  # what measured it

    def __post_init__(self) -> None:
        edges, std = np.asarray(self.edges, dtype=float), np.asarray(self.std, dtype=float)
        if edges.ndim != 1 or len(edges) < 2 or edges[0] != 0 or edges[-1] != 1 or (np.diff(edges) <= 0).any():
            raise ValueError(f"edges must rise from 0 to 1, got {edges}")
        if std.ndim != 3 or std.shape[0] != len(edges) - 1 or std.shape[2] != 2 or not np.isfinite(std).all() or (std < 0).any():
            raise ValueError(f"std must be ({len(edges) - 1}, T, 2), finite and non-negative, got shape {std.shape}")
        object.__setattr__(self, "edges", edges)
        object.__setattr__(self, "std", std)

    def of(self, probabilities: np.ndarray) -> np.ndarray:
        """(..., T, 2) the sigma of modes with ``probabilities`` (...)."""
        return self.std[probability_bins(probabilities, self.edges)]

    def to_dict(self) -> dict:
        return {"edges": self.edges.tolist(), "std": self.std.tolist(), "command": self.command}

    @classmethod
    def from_dict(cls, data: dict, steps: int) -> PositionErrors:
        errors = cls(np.asarray(data["edges"]), np.asarray(data["std"]), str(data.get("command", "")))
        if errors.std.shape[1] != steps:
            raise ValueError(f"std has {errors.std.shape[1]} steps, the model forecasts {steps}")
        return errors


def _version_1_config(config: dict) -> dict:
    """A version-1 file's config as version 2 reads it: the agent-centric encoder, separate target heads, candidates out to lane_range.

    One thing differs from version 1: lane segments reaching within ``lane_range`` are now read whole
    (features.py, Context), where version 1 dropped their points beyond it. Weights trained on
    lanes (the earlier highway ones) see slightly more lane than in training; ETH/UCY's have none.
    """
    config = {k: v for k, v in config.items() if k != "lr_decay_every"}  # a training-only field, since replaced
    config.setdefault("encoder", "agent")
    config.setdefault("target_head", "separate")
    config.setdefault("reach_margin", config.get("lane_range", TNTConfig.lane_range))
    return config


class TNT:
    """Target-driveN Trajectory prediction with a VectorNet encoder.

    :param weights: a weights file (or its bytes), None for an untrained model (initialised from seed 0), or (default)
        the shipped weights
    :param config: the model config; for a weights file it must equal the file's config (or be None)
    :param threads: the intra-op threads while predicting (ONNX Runtime's session, or torch's,
        restored afterwards); None leaves the runtime's own default. One, because a planning
        step's batch gains nothing from a second thread, and spin-waiting threads slow ``predict``
        twentyfold when other processes keep the cores busy (docs/results/latency_busy.json)
    :param runtime: what runs the network in ``predict``: "onnx" (ONNX Runtime, ``predictor.runtime``;
        the graph is exported on first use) or "torch". Training and ``run_inference`` use torch.
    :param explain_targets: whether ``predict`` says what each agent's modes were chosen from
        (``AgentForecast.target_selection``, for the video); off, a planning step does not pay for it
    """

    def __init__(self, weights: str | Path | bytes | None = _SHIPPED, config: TNTConfig | None = None, threads: int | None = 1, runtime: str = "onnx",
                 explain_targets: bool = False):  # type: ignore[assignment]  # fmt: skip
        if threads is not None and (int(threads) != threads or threads < 1):
            raise ValueError(f"threads must be a positive integer or None, got {threads!r}")
        if runtime not in RUNTIMES:
            raise ValueError(f"unknown runtime {runtime!r}; known: {', '.join(RUNTIMES)}")
        self.threads, self.runtime, self.explain_targets = threads, runtime, bool(explain_targets)
        self._session = None
        self.position_errors: PositionErrors | None = None  # fills AgentForecast.position_std where set
        if weights is _SHIPPED:
            weights = SHIPPED_WEIGHTS
        if weights is None:
            self.config = config or TNTConfig()
            with torch.random.fork_rng():  # a reproducible initialisation that leaves the caller's RNG alone
                torch.manual_seed(0)
                self.net = TNTNet(self.config)
        else:
            file_config, state, self.position_errors = read_weights(weights)
            if config is not None and config != file_config:
                differences = {k: (v, file_config.to_dict()[k]) for k, v in config.to_dict().items() if file_config.to_dict()[k] != v}
                raise ValueError(f"weights file {weights} was trained with another config; differences (given, file): {differences}")
            self.config = file_config
            self.net = TNTNet(self.config)
            try:
                self.net.load_state_dict(state)
            except RuntimeError as error:
                raise ValueError(f"weights file {weights} does not fit the model of its config ({error})") from error
        self.net.eval()
        self.featurizer = SceneFeaturizer(self.config)

    @classmethod
    def load(cls, path: str | Path | bytes, threads: int | None = 1, runtime: str = "onnx") -> TNT:
        return cls(weights=path, threads=threads, runtime=runtime)

    @property
    def horizon(self) -> int:
        """Steps of every forecast (``TNTConfig.future_steps``): a planner with a longer horizon refuses this model."""
        return self.config.future_steps

    @property
    def dt(self) -> float:
        """Seconds between forecast steps (``TNTConfig.dt``)."""
        return self.config.dt

    def to_bytes(self) -> bytes:
        """What ``save`` writes: ``TNT(weights=model.to_bytes())`` is the same model."""
        payload = {"format": FILE_FORMAT, "version": FILE_VERSION, "config": self.config.to_dict(), "state_dict": self.net.state_dict()}
        if self.position_errors is not None:
            payload["position_errors"] = self.position_errors.to_dict()
        buffer = io.BytesIO()
        torch.save(payload, buffer)
        return buffer.getvalue()

    def save(self, path: str | Path) -> None:
        data = self.to_bytes()
        write_atomic(path, lambda handle: handle.write(data))

    def infer(self, scene: Scene, agent_ids: Sequence[int], stages: bool = True) -> tuple[Inference, np.ndarray, np.ndarray]:
        """All stage outputs in each agent's frame, plus the frames' origins and headings. A conditioned model
        (``TNTConfig.conditioned``) reads the scene's ``ego_plan``; any other ignores it. ``stages``: False, only what
        the forecasts need (``inference.infer``'s)."""
        condition = None if scene.ego_plan is None else (scene.ego_id, scene.ego_plan)
        samples = self.featurizer(scene, agent_ids, condition)
        if self.net.training:  # a caller trained it; eval() walks every module, so only when needed
            self.net.eval()
        batch = samples.pad(np.arange(len(samples)))
        if self.runtime == "onnx":  # numpy in, numpy out: no torch tensors on the way
            return infer(self.net, batch, self.config, self._onnx(), stages), samples.origins, samples.headings
        batch = to_tensors(batch)
        previous = torch.get_num_threads()
        if self.threads is not None and previous != self.threads:
            torch.set_num_threads(self.threads)
        try:
            result = infer(self.net, batch, self.config, stages=stages)
        finally:
            torch.set_num_threads(previous)
        return result, samples.origins, samples.headings

    def _onnx(self) -> OnnxNetwork:
        """The ONNX Runtime session of the current weights (exported again if they changed)."""
        session = self._session
        if session is None or session.weights_changed(self.net):
            self._session = OnnxNetwork(self.net, self.config.num_targets, self.threads)
        return self._session

    def position_std(self, probabilities: np.ndarray) -> np.ndarray | None:
        """(..., T, 2) ``AgentForecast.position_std`` of modes with ``probabilities`` (...), None without position errors."""
        return None if self.position_errors is None else self.position_errors.of(probabilities)

    def predict(self, scene: Scene, agent_ids: Sequence[int] | None = None) -> dict[int, AgentForecast]:
        """K world-frame trajectories per agent (default: every agent but the ego), in one batched pass."""
        return self.predict_with_context(scene, agent_ids)[0]

    def predict_with_context(self, scene: Scene, agent_ids: Sequence[int] | None = None) -> tuple[dict[int, AgentForecast], dict[int, int]]:
        """``predict``'s forecasts, and per agent the road context within its reach (``branches.road_context``, whose
        temperature its probabilities took: ``TNTConfig.temperatures``), which calibration fits apart."""
        if not isinstance(scene, Scene):
            raise ValueError(f"predict expects a Scene, got {type(scene).__name__}")
        if agent_ids is None:
            agent_ids = [int(a) for a in scene.agent_ids if a != scene.ego_id]
        agent_ids = [int(a) for a in agent_ids]
        if len(set(agent_ids)) != len(agent_ids):
            raise ValueError(f"agent_ids contains duplicates: {agent_ids}")
        if not agent_ids:
            return {}, {}
        result, origins, headings = self.infer(scene, agent_ids, stages=self.explain_targets)
        trajectories, probabilities = result.final()
        std = self.position_std(probabilities)
        # All samples' frames at once: per agent, these small transforms cost more than the network.
        trajectories = to_world_frames(trajectories, origins, headings)
        selections = self._target_selections(result, origins, headings) if self.explain_targets else [None] * len(agent_ids)
        # Checked once, not per agent; the arrays are this call's own, so they are the forecasts' read-only copies.
        made = AgentForecast.stacked(agent_ids, trajectories, probabilities, self.config.dt, std, selections, copy=False)
        forecasts = dict(zip(agent_ids, made))
        return forecasts, dict(zip(agent_ids, result.context.tolist()))

    @staticmethod
    def _target_selections(result: Inference, origins: np.ndarray, headings: np.ndarray) -> list[TargetSelection]:
        """Per agent, the candidates and targets its modes were chosen from, in the world frame (``explain_targets``)."""
        candidates = to_world_frames(result.candidates, origins, headings)
        targets = to_world_frames(result.targets, origins, headings)
        return [
            TargetSelection(  # np.compress: a few times faster than boolean indexing of these rows
                candidates=np.compress(kept, candidates[i], axis=0), candidate_probabilities=result.candidate_probabilities[i][kept],
                targets=np.compress(valid, targets[i], axis=0), target_probabilities=result.target_probabilities[i][valid],
            )  # fmt: skip
            for i, (kept, valid) in enumerate(zip(result.candidate_mask, result.valid))
        ]
