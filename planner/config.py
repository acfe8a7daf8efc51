"""The planner's settings: one frozen dataclass per part, composed into ``PlannerConfig``.

Each part of the planner receives only its own settings (keyword-only): the QP its ``CostWeights``
and ``SolverSettings``, the collision rows their ``CollisionSettings``, the lane choice its
``LaneChoiceSettings``. Units are SI; every field says why it has its default.
"""

from __future__ import annotations

import dataclasses
import difflib
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from statistics import NormalDist

import numpy as np

from planner.solvers import check_backend
from tnt_plan.scene import DT, FUTURE_STEPS


def _check(settings, positive=(), non_negative=(), probability=(), integer=()) -> None:
    """ValueError naming the first field of ``settings`` that is not finite and in its range."""
    name = type(settings).__name__
    for key in (*positive, *non_negative, *probability, *(key for key, _ in integer)):
        value = getattr(settings, key)
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
            raise ValueError(f"{name}.{key} must be a number, got {value!r}")
    for key in positive:
        value = getattr(settings, key)
        if not np.isfinite(value) or value <= 0:
            raise ValueError(f"{name}.{key} must be positive and finite, got {value}")
    for key in non_negative:
        value = getattr(settings, key)
        if not np.isfinite(value) or value < 0:
            raise ValueError(f"{name}.{key} must be non-negative and finite, got {value}")
    for key in probability:
        value = getattr(settings, key)
        if not 0 <= value <= 1:
            raise ValueError(f"{name}.{key} must be in [0, 1], got {value}")
    for key, low in integer:
        value = getattr(settings, key)
        if not isinstance(value, (int, np.integer)) or value < low:
            raise ValueError(f"{name}.{key} must be an integer >= {low}, got {value!r}")


@dataclass(frozen=True)
class CostWeights:
    """Weights of the QP's cost (each term is weight * residual^2 per step).

    :param lateral: offset from the reference lane's centre [1/m^2]
    :param heading: heading error against the lane direction [1/rad^2]
    :param speed: speed error against the reference speed [s^2/m^2]
    :param acceleration: acceleration [s^4/m^2]
    :param steering: steering angle [1/rad^2]
    :param lateral_acceleration: lateral acceleration beyond the path's own, v^2 (delta -
        delta_path) / L at the nominal speed [s^4/m^2]; makes steering away from the path cost
        more with speed, so lane changes stay smooth at 30 m/s while curves are still followed
    :param acceleration_rate: change of acceleration between steps [s^4/m^2]
    :param steering_rate: change of steering between steps [1/rad^2]
    :param terminal: factor on the lateral, heading and speed terms at the last step
    """

    lateral: float = 0.5
    heading: float = 4.0
    speed: float = 0.5
    acceleration: float = 0.05
    steering: float = 5.0
    lateral_acceleration: float = 0.2
    acceleration_rate: float = 0.5
    steering_rate: float = 200.0
    terminal: float = 3.0

    def __post_init__(self) -> None:
        _check(self, non_negative=[f.name for f in fields(self)])


@dataclass(frozen=True)
class CollisionSettings:
    """Which forecast modes become collision rows, and how hard each row is.

    :param margin: clearance kept between the ego's and an agent's rectangles, exact positions [m]
    :param risk_level: the chance a row may leave that the agent, taking its mode, lies within the base
        margin of the ego: each row's margin grows by kappa sigma, sigma the mode's position uncertainty
        along the row's normal at that step (``ForecastModes.covariance``) and kappa the standard normal's
        (1 - risk_level) quantile, 1.64 at 5 % as in Nair et al.'s multimodal SMPC; 0.5 (kappa 0) ignores it
    :param max_uncertainty_margin: the most kappa sigma adds to a row [m]. An unlikely mode's 3 s error reaches 3 m,
        and cars centred in adjacent 4 m lanes are 2 m apart. On development seeds 0-29 of the roundabout, 1 m
        had the ego speed into the ring to clear a ring car's widened rows and leave the road in 2 of 30
        episodes; 0.5 m in none
    :param gate: rows are built only where the rectangles are closer than this at the
        linearisation point [m]; farther ones cannot bind within one step's correction
    :param rows_per_step: R, the most collision rows per step (closest first)
    :param merge_angle: an agent's rows at one step with normals within this bin [rad] merge into
        the tightest, carrying their summed probability (0: no merging) ...
    :param merge_tolerance: ... when their room is within this of the tightest's [m]: the tightest row then implies
        them to within it, so their summed mass is the row's, its hardness included; a mode farther off keeps a row,
        a mass and a hardness of its own. None: every row of the bin merges, as before issue 42, the default. At 0.5
        m the rows of a car closing in on a roundabout entry stayed soft where merged they were hard, and the ego
        sped up to the ring instead of braking (roundabout development seed 13: off the road and into the ring car)
    :param follower_factor: weight factor (and never hard) for agents that start behind the ego
        heading its way: the ego does not swerve for traffic closing in from behind ...
    :param follower_angle: ... within this of the ego's heading [rad]: a car in the ego's lane or the next, not one
        crossing behind it
    :param mode_epsilon: each agent's least likely modes are dropped while at most this mass goes
    :param min_probability: modes at or below this probability are always dropped (p = 0 never counts)
    :param hard_probability: modes at least this likely get hard rows
    :param soft_weight: weight on a soft row's squared slack per unit probability [1/m^2]
    :param hard_weight: weight on a hard row's squared slack [1/m^2]
    :param min_travel: a mode that moves less than this per step keeps the previous step's heading [m per step]:
        0.5 m/s at 0.1 s steps; slower (a stopped car) its direction of travel is mostly forecast noise
    :param active_multiplier: a row counts as active (``CollisionConstraints.active``) when its multiplier exceeds
        this ... [cost per m]: zero but for the solver's round-off
    :param active_residual: ... or when it holds with less room than this [m]: a millimetre, the solver's ``eps_abs``,
        within which a binding row may come back with a multiplier of about zero
    """

    margin: float = 0.3
    risk_level: float = 0.05
    max_uncertainty_margin: float = 0.5
    gate: float = 8.0
    rows_per_step: int = 12
    merge_angle: float = float(np.deg2rad(15.0))
    merge_tolerance: float | None = None
    follower_factor: float = 0.1
    follower_angle: float = float(np.pi / 4)
    mode_epsilon: float = 0.2
    min_probability: float = 0.0
    hard_probability: float = 0.5
    soft_weight: float = 50.0
    hard_weight: float = 1.0e3
    min_travel: float = 0.05
    active_multiplier: float = 1e-6
    active_residual: float = 1e-3

    def __post_init__(self) -> None:
        _check(self, positive=("gate", "soft_weight", "hard_weight"),
               non_negative=("margin", "max_uncertainty_margin", "merge_angle", "follower_factor", "min_travel", "active_multiplier",
                             "active_residual"),
               probability=("min_probability", "hard_probability"), integer=[("rows_per_step", 0)])  # fmt: skip
        if self.merge_tolerance is not None:
            _check(self, positive=("merge_tolerance",))
        if not 0 <= self.mode_epsilon < 1:
            raise ValueError(f"CollisionSettings.mode_epsilon must be in [0, 1), got {self.mode_epsilon}")
        if not (isinstance(self.risk_level, (int, float)) and 0 < self.risk_level <= 0.5):
            raise ValueError(f"CollisionSettings.risk_level must be in (0, 0.5], got {self.risk_level!r}")

    @property
    def kappa(self) -> float:
        """Standard deviations of position uncertainty added to each row's margin (0 at ``risk_level`` 0.5)."""
        return float(NormalDist().inv_cdf(1.0 - self.risk_level))


@dataclass(frozen=True)
class LaneGraphSettings:
    """How a scene's lanes are read as a graph (``planner.lanes.LaneGraph``): which lane the ego is in, which lanes are
    beside it, which lane follows which, and how far the drivable strip reaches.

    :param aligned: cos of the largest heading difference for a lane to count as going the ego's way (45 degrees)
    :param parallel: cos of the largest heading difference for a neighbour lane or a road-bound lane (25 degrees)
    :param abeam: a lane point this close along the query's direction counts as beside it [m]: half the 1 m spacing and a
        quarter more
    :param join_distance: a lane starting this close to another's end can follow it [m]: a roundabout entry's gap
    :param gapless: a successor starting this close continues the lane, and beats one across a gap [m]
    :param off_route: added to the distance of a lane off the route when locating the ego [m]: a junction's lanes overlap,
        and a lane off the route wins only when it is clearly closer
    :param max_chain: lanes in one reference path at most: a loop guard (12 short roundabout arcs still reach 100 m)
    :param road_search: lanes beside the reference points are looked for this far around them [m]
    :param max_lanes_beside: the drivable strip grows by at most this many lanes on each side
    :param touch: a lane whose edge is this close to the strip's edge touches it [m]
    """

    aligned: float = 0.7
    parallel: float = 0.9
    abeam: float = 0.75
    join_distance: float = 8.0
    gapless: float = 1.0
    off_route: float = 2.0
    max_chain: int = 12
    road_search: float = 15.0
    max_lanes_beside: int = 8
    touch: float = 0.5

    def __post_init__(self) -> None:
        _check(self, positive=("abeam", "join_distance", "gapless", "road_search"), non_negative=("off_route", "touch"),
               integer=[("max_chain", 1), ("max_lanes_beside", 0)])  # fmt: skip
        for name in ("aligned", "parallel"):
            if not -1.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"LaneGraphSettings.{name} must be a cosine in [-1, 1], got {getattr(self, name)}")


@dataclass(frozen=True)
class TrackerSettings:
    """The pure-pursuit tracker (``planner.tracker``): the first linearisation point and the fallback.

    :param min_lookahead: pure pursuit looks the speed times 1 s ahead, at least this far ... [m]
    :param max_lookahead: ... and at most this far [m]
    :param speed_time_constant: it closes a speed error at (error / this), within the comfort acceleration [s]
    """

    min_lookahead: float = 4.0
    max_lookahead: float = 15.0
    speed_time_constant: float = 1.0

    def __post_init__(self) -> None:
        _check(self, positive=("min_lookahead", "max_lookahead", "speed_time_constant"))


@dataclass(frozen=True)
class LaneChoiceSettings:
    """How the lane to follow is chosen (``planner.lane_choice``); costs are in m/s of speed lost.

    :param change_cost: a lane change must gain more than this [m/s]
    :param route_cost: cost per lane change still needed to follow the route [m/s]
    :param dead_end_cost: cost of a lane that ends ahead with no successor [m/s]
    :param dead_end_distance: lane ends within this distance count as dead ends [m]
    :param dwell_time: minimum time between lane changes [s]
    :param headway: time gap kept to the car ahead and needed behind for a lane change [s]
    :param min_gap: bumper gap kept at standstill [m]
    :param check_probability: modes at least this likely must leave the gap for a lane change free, and
        hold the ego at a junction's entry while they may cross beyond it
    :param yield_deceleration: the ego yields to crossing traffic only if it can stop at this
        rate, and a car ahead in a target lane must stay ahead of the ego braking at it: a firm
        but not an emergency stop [m/s^2]
    :param sample_every: the forecasts are read this often [s]: a car crossing at 8 m/s spends about half a second
        on the ego's path, so 0.2 s sees it there
    :param crossing_speed: a mode moving faster than this ... [m/s]
    :param crossing_angle: ... and more than this off the path's direction crosses it [rad]
    :param route_speed_floor: waiting beside a gap the route needs, the ego keeps at least this share of its lane's
        speed: it adapts to the blocked lane's traffic but does not crawl for it
    :param limiting: a mode that takes more than this off a lane's speed changes the ego's plan, and the scenario
        tree may branch on its agent [m/s]
    :param path_ahead: the reference path reaches this far beyond what the horizon covers at the current speed ... [m]
    :param min_path_ahead: ... and at least this far [m]
    :param path_behind: the reference path starts this far behind the ego, so that a chord into the target (a
        roundabout entry) stays in it [m]
    :param consecutive: a choice this recent is the last step's, kept for hysteresis [s]
    """

    change_cost: float = 2.0
    route_cost: float = 30.0
    dead_end_cost: float = 10.0
    dead_end_distance: float = 60.0
    dwell_time: float = 2.0
    headway: float = 1.0
    min_gap: float = 2.0
    check_probability: float = 0.1
    yield_deceleration: float = 3.0
    sample_every: float = 0.2
    crossing_speed: float = 1.0
    crossing_angle: float = float(np.pi / 4)
    route_speed_floor: float = 0.5
    limiting: float = 0.5
    path_ahead: float = 30.0
    min_path_ahead: float = 50.0
    path_behind: float = 10.0
    consecutive: float = 0.5

    def __post_init__(self) -> None:
        _check(self, positive=("headway", "yield_deceleration", "sample_every", "min_path_ahead", "consecutive"),
               probability=("check_probability", "route_speed_floor"),
               non_negative=("change_cost", "route_cost", "dead_end_cost", "dead_end_distance", "dwell_time", "min_gap",
                             "crossing_speed", "crossing_angle", "limiting", "path_ahead", "path_behind"))  # fmt: skip


@dataclass(frozen=True)
class JunctionSettings:
    """The go / yield decision at a junction (``planner.junction``).

    :param time_margin: the ego goes first only if it clears a crossing mode's path this long before the mode
        arrives, and lets a mode go first only if it leaves this long before the ego arrives [s]; the collision rows
        keep the distance itself. On intersection development seeds 0-39, 1 s gave 5.2 m/s and 0.5 s 5.35 m/s,
        with no more collisions
    :param hysteresis: a yielding ego needs this much more margin to go [s], so that the decision does not flip
        while the forecast's arrival times move by a step or two
    :param go_acceleration: the acceleration the ego is assumed to clear a junction at [m/s^2]: the firm rate
        it yields at (``LaneChoiceSettings.yield_deceleration``), between the speed reference's comfortable 2
        and the ego's 5 (2 gave 5.2 m/s on the same seeds, 3 gave 5.3, no more collisions)
    :param gap: clearance kept between the ego and a crossing car along the ego's path [m]
    :param release: a decision outlives a conflict the forecasts drop for this long [s]
    :param length: a crossing mode conflicts within this distance past the entry [m]: the junction, not the next one
    :param entry_lookahead: a junction's entry also looks this far past the forecasts, each mode carried on at its
        last velocity [s]: a left turn from standstill takes about 5 s, the forecasts reach 3
    :param approach_deceleration: a yielding ego approaches its stop no faster than braking at this rate stops it
        there [m/s^2]; below ``yield_deceleration``, a decision to go leaves the ego a stretch in which it can still
        stop for a conflict that a later forecast shows. On intersection development seeds 0-59 at risk 0.3 (rows
        merged within 0.5 m), 2 gave 0 collisions in 60 at 5.35 m/s, 3 gave 2 (1 at fault) at 5.65 m/s
    :param stop_slack: an ego within this past its stop can still yield there [m]: the QP holds a stop to about a
        centimetre, and an ego stopped at its line that counted as past it would have to go, into the traffic it waits for
    :param risk: the ego goes while no crossing agent puts more than this of its probability on modes that fail
        both tests: a chance constraint per agent (Nair et al. 2022); 0: every conflicting mode must pass. Chosen on
        intersection development seeds 0-59 (docs/planner.md, sections 4 and 7): with the stop line and the rows as
        shipped, 0.3 arrived in 52 % of 60 episodes at 5.24 m/s (1 collision, not at fault), 0 in 35 % at 4.1 m/s,
        and 0.5 as 0.3 (52 %, 5.27 m/s, none); with earlier variants 0.5 gave 5 collisions at fault, 0.3 none. Modes within the budget keep their collision rows, soft below ``CollisionSettings.hard_probability``

    Shared with the lane choice, and so in ``LaneChoiceSettings``: which modes count (``check_probability``), which
    samples cross the path (``crossing_speed``, ``crossing_angle``) and the firm braking a yield needs
    (``yield_deceleration``).
    """

    time_margin: float = 0.5
    hysteresis: float = 0.5
    go_acceleration: float = 3.0
    gap: float = 1.0
    release: float = 0.5
    length: float = 60.0
    entry_lookahead: float = 2.0
    approach_deceleration: float = 2.0
    stop_slack: float = 0.5
    risk: float = 0.3

    def __post_init__(self) -> None:
        _check(self, positive=("go_acceleration", "release", "length", "approach_deceleration"),
               non_negative=("time_margin", "hysteresis", "gap", "entry_lookahead", "stop_slack"), probability=("risk",))  # fmt: skip


@dataclass(frozen=True)
class TreeSettings:
    """How the scenario tree (``PlannerConfig.max_branches`` > 1) is built; see ``planner.tree``.

    :param conflict_distance: a mode is in the ego's way when it comes closer than this to the
        linearisation point (rectangle distance) [m]; the collision margin plus a metre, so a
        mode the last plan only just clears still counts
    :param split_distance: two modes are told apart once their positions are this far apart [m]:
        an eighth of a lane and 2.5 times the smallest position noise of the fault sweep (0.2 m);
        highway-env's exact perception shows a car's half-metre drift within a step or two
    :param min_shared_steps: the branches share at least this many controls (0.3 s), however early
        the futures part: the ego needs a few steps of observation to tell them apart
    :param risk: CVaR level alpha of the branch costs in [0, 1): 0 weighs the branches by their
        probabilities (the expected cost); larger values shift the weight to the costliest
        branches, up to alpha -> 1, the worst branch alone
    :param min_branch_steps: a branch must have this many steps to itself (1 s): a later split cannot change the plan
    :param same_way: only traffic heading the ego's way within this branches the plan [rad] (``planner.tree``)
    """

    conflict_distance: float = 1.3
    split_distance: float = 0.5
    min_shared_steps: int = 3
    risk: float = 0.0
    min_branch_steps: int = 10
    same_way: float = float(np.pi / 4)

    def __post_init__(self) -> None:
        _check(self, positive=("split_distance", "same_way"), non_negative=("conflict_distance",),
               integer=[("min_shared_steps", 1), ("min_branch_steps", 1)])  # fmt: skip
        if not (isinstance(self.risk, (int, float)) and 0 <= self.risk < 1):
            raise ValueError(f"TreeSettings.risk must be in [0, 1), got {self.risk!r}")


@dataclass(frozen=True)
class BoundSettings:
    """How the QP's bounds are computed around the linearisation point (``planner.step_data``; docs/planner.md, section 2).

    :param road_bound_every: the road bounds are evaluated every this many steps and interpolated between [steps]:
        the drivable strip changes slowly along the path, and each evaluation searches the lane graph
    :param admit: the road and heading bounds are widened to admit the linearisation point by this much [m or rad],
        so that they never conflict with it and only the (soft) collision rows can
    :param heading_now_margin: the heading bound always admits the heading error the ego has now, plus this [rad]:
        a plan that starts outside the bound must not be infeasible at its first step
    :param min_friction_speed: the friction bound on steering is computed at no less than this speed [m/s]: at
        standstill v^2 is 0 and the curvature it allows unbounded
    """

    road_bound_every: int = 5
    admit: float = 0.01
    heading_now_margin: float = 0.05
    min_friction_speed: float = 0.1

    def __post_init__(self) -> None:
        _check(self, positive=("min_friction_speed",), non_negative=("admit", "heading_now_margin"), integer=[("road_bound_every", 1)])


@dataclass(frozen=True)
class SolverSettings:
    """The QP solver and its stopping rule.

    :param backend: "osqp" (the osqp package with warm starts, measured fastest), "casadi"
        (casadi.conic osqp) or "qpsolvers:NAME" for an installed qpsolvers solver (see
        ``planner.solvers.available_backends``)
    :param eps_abs: absolute tolerance (OSQP's; see ``planner.solvers`` for the other solvers)
    :param eps_rel: relative tolerance
    :param max_iter: iteration limit; a QP that needs more falls back (docs/planner.md)
    """

    backend: str = "osqp"
    eps_abs: float = 1e-3
    eps_rel: float = 1e-3
    max_iter: int = 4000

    def __post_init__(self) -> None:
        _check(self, positive=("eps_abs", "eps_rel"), integer=[("max_iter", 1)])
        try:
            check_backend(self.backend)
        except ValueError as error:
            raise ValueError(f"SolverSettings.backend: {error}") from None


@dataclass(frozen=True)
class PlannerConfig:
    """Planner parameters (SI units). Defaults match highway-env's vehicles and ContinuousAction.

    :param horizon: N, planning steps (docs/design.md: 30 steps of 0.1 s, the forecasts' horizon)
    :param dt: step [s]; scenes and forecasts must use the same
    :param forecast_range: only agents this close to the ego are forecast and constrained [m]; at 3 s
        and highway-env's speed differences, farther ones cannot reach the ego's plan
    :param prediction_budget: forecasts that take longer than this are replaced by the fallback
        predictor's [s] (None: no limit; a control step is 0.1 s)
    :param reach_acceleration: where set, only the agents in range that could be where the ego's last plan (shifted to
        now) puts it, when it is there, are forecast: from their speed now, accelerating at up to this [m/s^2], within
        the two vehicles' half lengths and ``collision.margin``. The others get no forecast and no rows that step. None
        (the default): every agent in range; so too on a step without a last plan
    :param predict_every: the predictor is asked every this many steps; between, its last forecasts are shifted to
        now (``AgentForecast.shifted``). A step whose agents in range were not all forecast then, after a
        predictor's fault, or after a plan with a junction decision (``Plan.junction``) asks it anew. 1: every step
    :param condition_forecasts: the predictor is told what the ego intends: the scene it gets carries the last
        plan shifted to now as ``Scene.ego_plan`` (a scene that has one already keeps it). A predictor that
        conditions on it (TNT trained with ``TNTConfig.conditioned``) forecasts the others given the ego's plan;
        others ignore it. False asks for unconditioned forecasts of the same model, to compare the two closed loop
    :param substeps: Euler steps of the model per step (the env's simulation / policy frequency)
    :param desired_speed: speed wanted where the lane's speed limit and traffic allow [m/s]
    :param max_speed: upper speed bound (highway-env's Vehicle.MAX_SPEED) [m/s]
    :param min_acceleration: braking bound (``tnt_plan.highway.make_env``'s ego: -6, as hard as
        highway-env's own drivers brake) [m/s^2]
    :param max_acceleration: acceleration bound (highway-env: 5) [m/s^2]
    :param max_steering: steering bound (highway-env: pi/4) [rad]
    :param max_lateral_acceleration: steering is bounded so that v^2 / R stays below this: about
        0.8 g, the tyre-road friction limit on dry asphalt (highway-env itself has none) [m/s^2]
    :param curve_acceleration: lateral acceleration allowed in curves; lowers the speed reference [m/s^2]
    :param comfort_acceleration: rate at which the speed reference and the tracking guess move
        towards the speed the lane allows [m/s^2]; harder braking comes from the collision rows
    :param max_heading_error: bound on the heading error against the lane direction (relaxed to
        the current error when that is larger) [rad]
    :param slowing: where the lane wants the ego this much slower than it drives ... [m/s]
    :param holding: ... and the last plan loses less than this in ``holding_time``, the linearisation point starts from
        slowing down (the tracker), not from that plan: its rows would be linearised passing in front [m/s]
    :param holding_time: [s] (a second: long enough for a plan that means to slow down to show it)
    :param curve_lookahead_time: the curvature this far ahead caps the speed reference [s of travel] ...
    :param min_curve_lookahead_speed: ... at no less than this speed [m/s]
    :param weights: the QP's cost weights
    :param collision: which modes become collision rows and how hard they are
    :param lanes: the lane choice's costs, times and gaps
    :param lane_graph: how the scene's lanes are read as a graph
    :param tracker: the pure-pursuit tracker
    :param junction: the go / yield decision at junctions
    :param solver: the QP solver and its tolerances
    :param max_branches: the most branches of the scenario tree (``planner.tree``): 1 plans one
        trajectory against every kept mode at once; N > 1 shares the first controls and branches
        on the modes of the agents that disagree most about the ego's way
    :param tree: how the tree is built
    :param bounds: how the QP's road, heading and steering bounds are computed
    """

    horizon: int = FUTURE_STEPS
    dt: float = DT
    forecast_range: float = 60.0
    prediction_budget: float | None = None
    reach_acceleration: float | None = None
    predict_every: int = 1
    condition_forecasts: bool = True
    substeps: int = 1
    desired_speed: float = 30.0
    max_speed: float = 40.0
    min_acceleration: float = -6.0
    max_acceleration: float = 5.0
    max_steering: float = float(np.pi / 4)
    max_lateral_acceleration: float = 8.0
    curve_acceleration: float = 4.0
    comfort_acceleration: float = 2.0
    max_heading_error: float = 0.6
    slowing: float = 2.0
    holding: float = 0.5
    holding_time: float = 1.0
    curve_lookahead_time: float = 1.5
    min_curve_lookahead_speed: float = 5.0
    weights: CostWeights = field(default_factory=CostWeights)
    collision: CollisionSettings = field(default_factory=CollisionSettings)
    lanes: LaneChoiceSettings = field(default_factory=LaneChoiceSettings)
    lane_graph: LaneGraphSettings = field(default_factory=LaneGraphSettings)
    tracker: TrackerSettings = field(default_factory=TrackerSettings)
    junction: JunctionSettings = field(default_factory=JunctionSettings)
    solver: SolverSettings = field(default_factory=SolverSettings)
    max_branches: int = 1
    tree: TreeSettings = field(default_factory=TreeSettings)
    bounds: BoundSettings = field(default_factory=BoundSettings)

    def __post_init__(self) -> None:
        _check(self, positive=("dt", "forecast_range", "desired_speed", "max_speed", "max_acceleration", "max_steering",
                               "max_lateral_acceleration", "curve_acceleration", "comfort_acceleration", "max_heading_error",
                               "curve_lookahead_time", "min_curve_lookahead_speed"),
               non_negative=("slowing", "holding", "holding_time"),
               integer=[("horizon", 1), ("substeps", 1), ("max_branches", 1), ("predict_every", 1)])  # fmt: skip
        if self.prediction_budget is not None:
            _check(self, positive=("prediction_budget",))
        if self.reach_acceleration is not None:
            _check(self, positive=("reach_acceleration",))
        if not isinstance(self.condition_forecasts, (bool, np.bool_)):
            raise ValueError(f"PlannerConfig.condition_forecasts must be true or false, got {self.condition_forecasts!r}")
        object.__setattr__(self, "condition_forecasts", bool(self.condition_forecasts))  # a numpy bool would not go to JSON
        if not (np.isfinite(self.min_acceleration) and self.min_acceleration < 0):
            raise ValueError(f"PlannerConfig.min_acceleration must be negative, got {self.min_acceleration}")
        for name, kind in (("weights", CostWeights), ("collision", CollisionSettings), ("lanes", LaneChoiceSettings), ("junction", JunctionSettings), ("solver", SolverSettings),
                           ("tree", TreeSettings), ("lane_graph", LaneGraphSettings), ("tracker", TrackerSettings), ("bounds", BoundSettings)):
            if not isinstance(getattr(self, name), kind):
                raise ValueError(f"PlannerConfig.{name} must be a {kind.__name__}, got {type(getattr(self, name)).__name__}")

    # -- as data: a report records the whole config, and a run can be given one ----------------------

    def to_dict(self) -> dict:
        """Every field, nested settings as nested dicts (JSON- and TOML-ready but for a None ``prediction_budget``)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping) -> PlannerConfig:
        """The config with the fields ``data`` gives (nested settings as nested mappings; the rest stay default).

        :raises ValueError: a key that is no field (named with its path and the closest fields), or a value out of range
        """
        return _from_dict(cls, data, "")

    @classmethod
    def from_toml(cls, path: str | Path) -> PlannerConfig:
        """The config a TOML file gives: top-level fields, and one table per settings part (``[lanes]``, ``[collision]``, ...)."""
        path = Path(path)
        if not path.is_file():
            raise ValueError(f"planner config file {path} does not exist")
        try:
            data = tomllib.loads(path.read_text())
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as error:
            raise ValueError(f"planner config file {path} is not TOML: {error}") from None
        return cls.from_dict(data)

    def with_overrides(self, assignments: Sequence[str]) -> PlannerConfig:
        """This config with ``path.to.field=value`` assignments applied in order (``lanes.headway=1.5``,
        ``solver.backend=casadi``, ``prediction_budget=none``). A value is read as TOML (a number, true / false, a
        quoted string), else as a bare string; ``none`` is None."""
        data = self.to_dict()
        for assignment in assignments:
            name, sep, text = str(assignment).partition("=")
            if not sep or not name.strip():
                raise ValueError(f"a planner setting must be given as path.to.field=value, got {assignment!r}")
            keys = name.strip().split(".")
            target = data
            for depth, key in enumerate(keys[:-1]):
                if not isinstance(target.get(key), dict):
                    _unknown(".".join(keys[: depth + 1]), key, [k for k, v in target.items() if isinstance(v, dict)])
                target = target[key]
            if isinstance(target.get(keys[-1]), dict):
                raise ValueError(f"planner setting {name.strip()!r} is a table of settings: set one of its fields ({', '.join(target[keys[-1]])})")
            if keys[-1] not in target:
                _unknown(name.strip(), keys[-1], [k for k, v in target.items() if not isinstance(v, dict)])
            target[keys[-1]] = _value(text.strip())
        return type(self).from_dict(data)


def _unknown(path: str, key: str, known: Sequence[str]):
    close = difflib.get_close_matches(key, list(known), n=3)
    hint = f" (did you mean {', '.join(close)}?)" if close else ""
    raise ValueError(f"unknown planner setting {path!r}{hint}; known here: {', '.join(known)}")


def _value(text: str):
    if text.lower() in ("none", "null"):
        return None
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _from_dict(kind: type, data: Mapping, prefix: str):
    if not isinstance(data, Mapping):
        raise ValueError(f"planner setting {prefix.rstrip('.') or 'the config'} must be a table of fields, got {data!r}")
    by_name = {f.name: f for f in fields(kind)}
    values = {}
    for key, value in data.items():
        if key not in by_name:
            _unknown(prefix + key, key, list(by_name))
        default = by_name[key].default_factory() if by_name[key].default_factory is not dataclasses.MISSING else None
        values[key] = _from_dict(type(default), value, f"{prefix}{key}.") if dataclasses.is_dataclass(default) else value
    return kind(**values)

