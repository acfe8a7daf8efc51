"""TNT hyper-parameters. Paper defaults where the paper gives one; each other choice says why."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

import numpy as np

from tnt_plan.scene import DT, FUTURE_STEPS, HISTORY_STEPS


@dataclass(frozen=True)
class TNTConfig:
    # Time: docs/design.md's 10 + 1 history steps and 30 future steps at 0.1 s (tnt_plan.scene).
    history_steps: int = HISTORY_STEPS
    future_steps: int = FUTURE_STEPS
    dt: float = DT

    # VectorNet context encoder (paper: 3 subgraph layers, 64 hidden units, one global attention layer).
    # "agent": the paper's, every polyline in the predicted agent's frame, encoded per agent; "scene":
    # each polyline encoded once per scene in its own frame and related to each agent by its relative
    # pose (HiVT, HPTR), so the cost of an extra agent is its attention, not a re-encoded road.
    encoder: str = "scene"
    hidden: int = 64
    subgraph_layers: int = 3
    agent_range: float = 60.0  # m; other agents within this distance of the predicted one are context
    lane_range: float = 130.0  # m; lane segments with a point within this distance are context; covers 3 s at 40 m/s (highway-env's top speed)
    lane_behind: float = 30.0  # m; lane polylines wholly further behind the agent are dropped (they cannot be reached in 3 s)
    lane_vector_length: float = 2.0  # m; context vectors only need the lane's shape, so coarser than targets
    polyline_vectors: int = 10  # vectors per lane polyline (VectorNet splits lanes into segments)
    position_scale: float = 10.0  # m; network inputs and trajectory outputs are in units of 10 m
    speed_scale: float = 10.0  # m/s

    # Stage 1: targets (paper: about one candidate per metre, N up to ~1000, keep M = 50).
    target_mode: str = "lane"  # "lane": lane centerlines, grid as fallback; "grid": always the grid
    target_spacing: float = 1.0  # m
    max_candidates: int = 1000
    candidate_behind: float = 10.0  # m; lane points further behind the agent are not targets (vehicles do not reverse)
    # Lane candidates lie within the distance the agent can reach: speed * horizon + reach_acceleration * horizon^2 / 2
    # + reach_margin, at most lane_range. A slow agent's candidates then stay 1 m apart at a junction full of lanes.
    reach_acceleration: float = 5.0  # m/s^2
    reach_margin: float = 10.0  # m
    grid_size: float = 20.0  # m, side of the square grid
    grid_cell: float = 0.5  # m
    grid_centre: str = "constant_velocity"  # "agent" (paper, pedestrians) or "constant_velocity" endpoint
    num_targets: int = 50  # M
    target_head: str = "shared"  # "separate": the paper's two MLPs for score and offset; "shared": one MLP for both (models/tnt_net.py)
    # True: stage 1 also reads each lane candidate's direction (cos, sin of the lane's heading in the agent frame;
    # zero for a grid cell). On a ring the heading tells how far round a candidate lies, which an MLP of x and y
    # resolves poorly: trained so, the roundabout's test minFDE_6 halved, but the highway's rose by 15 % (docs/results/eval_heading/),
    # so the paper's position alone stays the default.
    candidate_heading: bool = False
    # True (needs candidate_heading): stage 1 also reads how far along its path each lane candidate lies beyond what
    # the agent covers at its current speed: the length of the circular arc from the agent, tangent to its heading, to
    # the candidate, tangent to the lane there (models/tnt_net.py, path_residual), minus speed x horizon. On a ring that
    # arc is exact; an MLP of x, y and the heading would have to learn it. Trained so, minFDE_6 fell, but the merge
    # (a lane change is no single arc) and the highway's miss rate got worse (docs/results/eval_path/), so it is off.
    candidate_path: bool = False

    # Stage 3: scoring and selection (paper: alpha = 0.01, K = 6).
    num_modes: int = 6  # K
    # alpha, with D in m^2. 1 m^2 validated better (0.881 against 0.935 m) but drove worse on the
    # highway, so the paper's 0.01 stays (docs/results/eval_alpha1/, drive_alpha1/).
    score_temperature: float = 0.01
    # m^2 of D: a trajectory is kept if D > 9 m^2 (3 m apart at some step) from all kept. The paper gives
    # no value; 9 was chosen on the validation split among 0-25 (docs/results/nms_sweep_val.json): at 4 the six modes
    # crowd round the likeliest lane and miss the roundabout's other exits.
    nms_threshold: float = 9.0
    # a: stage 3 ranks and weighs the M trajectories by phi x p_target^a, renormalised (p_target: stage 1's
    # probability of the target each ends at). The paper's phi alone is a = 0. With sharp stage-1 heatmaps
    # (candidate_path) a = 1 validated far better at the roundabout and the intersection
    # (docs/results/nms_sweep_val_target_weight_path.json).
    target_weight: float = 0.0
    # True: stage 3 also reads log p_target of each trajectory's target (stage 1's probability, no gradient), so
    # the scorer learns how far to trust stage 1 instead of a fixed a. Trained so with candidate_path, the merge
    # came back but the highway got worse (docs/results/nms_sweep_val_path_score.json), so the paper's g(s_F, x) of the trajectory and the
    # context alone stays the default.
    score_target_probability: bool = False
    # "branch": before a second mode goes to one branch of the lane graph, every branch holding at least
    # branch_mass of stage 1's probability gets one (selection.py); "nms": the paper's greedy NMS alone. NMS keeps
    # modes 3 m apart, which six speeds along one roundabout exit also are, so a planner was sure of one exit of three.
    selection: str = "branch"
    # The stage-1 mass a branch needs to be covered. 0.05 (chosen on the validation seeds among 0.02-0.2,
    # docs/results/branch_sweep_val.json): a way out that stage 1 gives one chance in twenty is one a planner must see.
    branch_mass: float = 0.05
    # m/s^2, or None: where no mode travels about as little as braking at this deceleration from the agent's speed, the
    # best-scored trajectory that does replaces the lowest-scored mode that is not its branch's only one (selection.py,
    # A slow mode). Branch coverage spreads the modes over roads, not speeds, and most junction misses were cars
    # slower than every mode: braking for others.
    slow_deceleration: float | None = None
    # T: the K mode probabilities are p^(1/T), renormalised (temperature scaling, Guo et al. 2017), in every road context
    # where context_temperatures is None; ``tnt-plan calibrate`` sets it to the pooled validation optimum of the Brier
    # score (reported, and unused once the contexts have their own). 1: the scores as trained (over-confident but on the
    # highway: docs/results/calibration_val.json).
    mode_temperature: float = 1.0
    # T per road context within the sample's reach (branches.ROAD_CONTEXTS: open road, roads meet, fork); None: every
    # context takes mode_temperature. One T cannot serve all: at T = 3.36 the open road's likeliest mode was stated at
    # 0.75 and within 2 m 92 % of the time, while the junctions were over-confident.
    context_temperatures: tuple[float, float, float] | None = None

    # Training (paper: 0.1 / 1.0 / 0.1, Adam, lr 1e-3, batch 128, ~50 epochs).
    loss_weights: tuple[float, float, float] = (0.1, 1.0, 0.1)
    learning_rate: float = 1e-3
    batch_size: int = 128
    epochs: int = 50
    # The paper gives no schedule. "cosine": the rate falls along half a cosine from learning_rate to
    # lr_min_factor times it over the run's epochs, batch by batch; validation at 1e-3 jumps by 0.1-0.2 m
    # between epochs, and a plateau rule keyed on it kept the rate high for most of a 55 min budget
    # (docs/figures/learning_curve_plateau.png). "plateau": multiply the rate by lr_decay when validation minFDE_K has not
    # improved for more than lr_patience epochs (the weights before issue 11's second training).
    lr_schedule: str = "cosine"
    lr_min_factor: float = 0.01
    lr_decay: float = 0.3
    lr_patience: int = 1
    early_stop: int = 3  # stop when validation minFDE_K has not improved for this many epochs
    # Robustness (RobustTraj, CoRL 2022): sigma [m] of Gaussian noise on every observed past position of
    # the training windows (data.perturb_history), drawn once per window; validation stays clean. Off in the paper.
    history_noise: float = 0.0
    # Conditional behaviour prediction (Tolstaya et al., ICRA 2021): True, the context also holds one agent's intended
    # future as a polyline of its own (features.py, Condition): the ego's plan in use (Scene.ego_plan), in training a
    # nearby agent's true future, any agent's, so that the network learns how drivers answer one another, not the ego
    # alone. condition_dropout: the share of training samples whose plan is left out (drawn per batch), so that a
    # scene without a plan is forecast as by a model trained without any.
    conditioned: bool = False
    condition_dropout: float = 0.5

    def __post_init__(self) -> None:
        if self.encoder not in ("agent", "scene"):
            raise ValueError(f"encoder must be 'agent' or 'scene', got {self.encoder!r}")
        if self.target_head not in ("shared", "separate"):
            raise ValueError(f"target_head must be 'shared' or 'separate', got {self.target_head!r}")
        if self.lr_schedule not in ("cosine", "plateau"):
            raise ValueError(f"lr_schedule must be 'cosine' or 'plateau', got {self.lr_schedule!r}")
        if not 0.0 <= self.lr_min_factor <= 1.0:
            raise ValueError(f"lr_min_factor must be in [0, 1], got {self.lr_min_factor}")
        if self.selection not in ("branch", "nms"):
            raise ValueError(f"selection must be 'branch' or 'nms', got {self.selection!r}")
        if not 0.0 < self.branch_mass <= 1.0:
            raise ValueError(f"branch_mass must be in (0, 1], got {self.branch_mass}")
        if self.slow_deceleration is not None and (not np.isfinite(self.slow_deceleration) or self.slow_deceleration <= 0):
            raise ValueError(f"slow_deceleration must be positive and finite, or None, got {self.slow_deceleration}")
        if not np.isfinite(self.mode_temperature) or self.mode_temperature <= 0:
            raise ValueError(f"mode_temperature must be positive and finite, got {self.mode_temperature}")
        if self.context_temperatures is not None:
            object.__setattr__(self, "context_temperatures", tuple(float(x) for x in self.context_temperatures))  # hashable, as from a file
            t = np.asarray(self.context_temperatures, dtype=float)
            if t.shape != (3,) or not np.isfinite(t).all() or (t <= 0).any():
                raise ValueError(f"context_temperatures must be 3 positive finite values (open road, roads meet, fork) or None, got {self.context_temperatures}")
        if self.target_mode not in ("lane", "grid"):
            raise ValueError(f"target_mode must be 'lane' or 'grid', got {self.target_mode!r}")
        if self.grid_centre not in ("agent", "constant_velocity"):
            raise ValueError(f"grid_centre must be 'agent' or 'constant_velocity', got {self.grid_centre!r}")
        for name in ("history_steps", "future_steps", "hidden", "subgraph_layers", "polyline_vectors", "max_candidates", "num_targets", "num_modes"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not np.isfinite(self.history_noise) or self.history_noise < 0:
            raise ValueError(f"history_noise must be non-negative and finite, got {self.history_noise}")
        for name in ("lr_patience", "reach_acceleration", "reach_margin"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not np.isfinite(self.target_weight) or self.target_weight < 0:
            raise ValueError(f"target_weight must be non-negative and finite, got {self.target_weight}")
        if self.conditioned and self.encoder != "scene":
            raise ValueError("conditioned needs the scene encoder: the plan polyline is shared like every other")
        if not 0.0 <= self.condition_dropout <= 1.0:
            raise ValueError(f"condition_dropout must be in [0, 1], got {self.condition_dropout}")
        if self.candidate_path and not self.candidate_heading:
            raise ValueError("candidate_path needs candidate_heading: the arc to a candidate is set by its lane direction")
        if self.early_stop < 1:
            raise ValueError(f"early_stop must be >= 1, got {self.early_stop}")
        for name in ("dt", "agent_range", "lane_range", "lane_vector_length", "target_spacing", "grid_size", "grid_cell", "score_temperature"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")

        if (self.grid_size / self.grid_cell) ** 2 < self.num_modes:
            raise ValueError(f"the grid of {self.grid_size} m at {self.grid_cell} m has fewer cells than num_modes={self.num_modes}")

    @property
    def horizon(self) -> float:
        return self.future_steps * self.dt

    @property
    def temperatures(self) -> tuple[float, float, float]:
        """The mode temperature of each road context (``context_temperatures``, else ``mode_temperature`` for all)."""
        return (self.mode_temperature,) * 3 if self.context_temperatures is None else tuple(self.context_temperatures)

    @property
    def scene_radius(self) -> float:
        """Around each predicted agent, the distance within which a scene must hold every lane point (features.py, Context)."""
        return self.lane_range + self.polyline_vectors * self.lane_vector_length

    def reach(self, speed: float) -> float:
        """Radius of an agent's lane candidates at ``speed`` [m/s]."""
        t = self.horizon
        return min(self.lane_range, speed * t + 0.5 * self.reach_acceleration * t * t + self.reach_margin)

    def reaches(self, speeds: np.ndarray) -> np.ndarray:
        """(S,) ``reach`` of each of ``speeds`` (S,), all at once: the same sums in the same order, so the same floats."""
        t = self.horizon
        radius = np.asarray(speeds, dtype=float) * t + 0.5 * self.reach_acceleration * t * t + self.reach_margin
        return np.where(radius < self.lane_range, radius, float(self.lane_range))  # min(lane_range, radius), as reach

    def to_dict(self) -> dict:
        data = asdict(self)
        data["loss_weights"] = list(self.loss_weights)
        if self.context_temperatures is not None:
            data["context_temperatures"] = list(self.context_temperatures)
        return data

    @classmethod
    def from_dict(cls, data: dict) -> TNTConfig:
        known = {f.name for f in fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"unknown TNTConfig fields: {sorted(unknown)}")
        data = dict(data)
        if "loss_weights" in data:
            data["loss_weights"] = tuple(data["loss_weights"])
        return cls(**data)
