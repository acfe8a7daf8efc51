"""Closed-loop episodes in highway-env: the MPC with a chosen predictor, or highway-env's own IDM ego.

``run_episode`` drives one episode and returns its metrics; ``iter_episodes`` runs many in parallel
processes. The same (scenario, seed) gives the same initial traffic for every policy. An episode writes data; its
video is drawn by the frame callback its task carries (``Frames``; ``tnt_plan.evaluate.report.episode_video.Video``).
"""

from __future__ import annotations

import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np
from tqdm import tqdm

from tnt_plan.forecast import ConstantVelocity, Static
from tnt_plan.engines import run_jobs
from tnt_plan.evaluate.loop.collisions import CollisionMonitor
from tnt_plan.evaluate.loop.interactions import InteractionLog
from tnt_plan.evaluate.loop.metrics import driving_metrics, time_to_collision
from tnt_plan.evaluate.loop.trace import StepLog, episode_trace
from tnt_plan.evaluate.loop.faults import Faults, FaultSettings
from tnt_plan.evaluate.loop.goals import GOALS, Goal, completed
from tnt_plan.highway import DT, EGO_ID, Driver, SceneRecorder, find_scenario, hand_ego_to_idm, make_env
from tnt_plan.highway.oracle import Oracle
from tnt_plan.scene import FUTURE_STEPS
from tnt_plan.tracking import Tracker

PREDICTORS = ("tnt", "cv", "oracle", "none")
POLICIES = ("mpc", "idm")
# Every policy reads the simulator's state, never the observation: the cheapest one highway-env has
# (one vehicle, no normalising) saves about a fifth of a dense highway step.
OBSERVATION = {"type": "Kinematics", "vehicles_count": 1, "normalize": False, "clip": False}
FORECAST_EVERY = 10  # steps between the forecasts scored open loop during an episode
FORECAST_RANGE = 50.0  # m; forecasts of agents this close to the ego are scored


class Frames(Protocol):
    """An episode's frame callback (``tnt_plan.evaluate.report.episode_video.Video`` draws a video): it draws each
    step's frame before the action is taken and saves them when the episode ends. The task carries it into the
    process that runs the episode, so it must pickle (a small frozen dataclass does)."""

    path: str  # recorded as the episode's "video"
    explain: str  # whose TNT target selection it draws ("none": nobody's, so TNT need not work it out)
    snapshot: str | None  # recorded as the episode's "snapshot"

    def draw(self, env, plan, *, predictor: str, fallbacks: int, agents: dict, tree: bool): ...

    def save(self, frames: list) -> None: ...


@dataclass(frozen=True)
class EpisodeTask:
    scenario: str
    seed: int
    policy: str = "mpc"
    predictor: str = "tnt"
    video: Frames | None = None  # draws and saves the episode's frames (None: no video)
    config: dict = field(default_factory=dict)  # highway-env overrides on top of the scenario's closed_loop settings
    steps: int | None = None  # stop after this many steps (default: the scenario's duration)
    faults: FaultSettings = field(default_factory=FaultSettings)  # what goes wrong in the planner's inputs
    tracker: bool = True  # noisy or missed detections reach the planner through a tracker (tnt_plan.tracking)
    planner: dict = field(default_factory=dict)  # the MPC's PlannerConfig as a dict (PlannerConfig.to_dict; {}: the default)


def tnt_weights_file(weights: str | Path | None) -> Path:
    """The TNT weights a run uses: ``weights``, or the shipped file."""
    from predictor.tnt import SHIPPED_WEIGHTS, weights_file

    return weights_file(weights if weights is not None else SHIPPED_WEIGHTS)


def make_predictor(name: str, weights: str | bytes | None = None, horizon: int = FUTURE_STEPS):
    """The predictor ``drive --predictor NAME`` names; the baselines forecast ``horizon`` steps, the planner's
    (TNT forecasts what it was trained for, and a planner that needs more refuses it)."""
    if name == "tnt":
        from predictor.tnt import TNT

        return TNT() if weights is None else TNT.load(weights)  # one torch thread while predicting (TNT's default)
    if name == "cv":
        return ConstantVelocity(horizon)
    if name == "oracle":
        return Oracle(horizon)
    if name == "none":
        return Static(horizon)
    raise ValueError(f"unknown predictor {name!r}; known: {', '.join(PREDICTORS)}")


def _open_loop_errors(forecasts: list[tuple[int, dict]], recorder: SceneRecorder) -> dict:
    """minADE/minFDE (K = all modes) of the forecasts made during the episode, against what happened."""
    from predictor.metrics import prediction_metrics

    predictions, truths = [], []
    for step, by_agent in forecasts:
        for agent, forecast in by_agent.items():
            future = recorder.future(agent, step, forecast.horizon)
            if future is not None:
                predictions.append(forecast.trajectories)
                truths.append(future)
    if not predictions:
        return {"forecasts_scored": 0, "min_ade": None, "min_fde": None}
    modes = max(len(p) for p in predictions)
    padded = np.array([np.concatenate([p, np.repeat(p[-1:], modes - len(p), axis=0)]) for p in predictions])
    metrics = prediction_metrics(padded, np.array(truths))
    return {"forecasts_scored": metrics["count"], "min_ade": metrics["min_ade"], "min_fde": metrics["min_fde"]}


def _driver(task: EpisodeTask, env, planner_config, faults: Faults, weights):
    """The MPC's Driver for the episode, its predictor and perception faulted as the task says, and the tracker
    between perception and the planner; (None, None) for the IDM ego, which drives itself."""
    from planner import Planner

    if task.policy == "idm":
        if task.faults.active:
            raise ValueError("faults act on the planner's inputs: the IDM ego has none")
        hand_ego_to_idm(env)
        return None, None
    predictor = make_predictor(task.predictor, weights, planner_config.horizon)
    if task.video is not None and task.video.explain != "none" and hasattr(predictor, "explain_targets"):
        predictor.explain_targets = True  # the frames draw TNT's target selection; a plain step does not pay for it
    if hasattr(predictor, "bind"):
        predictor.bind(env)
    if task.faults.latency or task.faults.predictor_failure:
        predictor = faults.predictor(predictor)
    perceive, tracker = (faults.perceive if task.faults.active else None), None
    f = task.faults
    if task.tracker and f.perception:
        # The tracker is told perception's error, as a real stack's is calibrated to its sensors.
        tracker = Tracker(position_sigma=f.position_noise, velocity_sigma=f.velocity_noise, heading_sigma=f.heading_noise)

        def perceive(scene):
            return tracker.update(faults.perceive(scene))

    driver = Driver(Planner(predictor=predictor, config=planner_config), perceive=perceive)
    faults.wrap_qp(driver.planner)
    return driver, tracker


@dataclass
class _PlanLog:
    """What an episode's plans say, step by step: their times, trees, fallbacks and prediction faults (by kind: the
    text before the first colon), and every ``FORECAST_EVERY``-th step's forecasts of the agents near the ego."""

    plan_times: list = field(default_factory=list)
    solve_times: list = field(default_factory=list)
    tree_steps: int = 0
    fallbacks: int = 0
    fallback_reasons: dict = field(default_factory=dict)
    prediction_faults: dict = field(default_factory=dict)
    forecasts: list = field(default_factory=list)

    def add(self, plan, act_time: float) -> None:
        self.plan_times.append(act_time)
        self.solve_times.append(plan.solve_time)
        self.tree_steps += plan.tree is not None
        self.fallbacks += int(plan.fallback)
        if plan.fallback:
            self.fallback_reasons[plan.status] = self.fallback_reasons.get(plan.status, 0) + 1
        if plan.prediction_fault:
            kind = plan.prediction_fault.split(":")[0]
            self.prediction_faults[kind] = self.prediction_faults.get(kind, 0) + 1


@dataclass
class _EpisodeEnd:
    """How the episode stopped: highway-env's last terminated/truncated, and whether the ego ever crashed or left the
    road (each sticks once seen), and the step it first arrived at its scenario's goal (``GOALS``; None: not, or no goal)."""

    goal: Goal | None = None
    crashed: bool = False
    off_road: bool = False
    terminated: bool = False
    truncated: bool = False
    steps: int = 0
    arrived_step: int | None = None

    def update(self, env, terminated, truncated) -> bool:
        """Take in a step's outcome; True when the episode ends here."""
        self.terminated, self.truncated = terminated, truncated
        self.steps += 1
        vehicle = env.unwrapped.vehicle
        self.crashed = self.crashed or bool(vehicle.crashed)
        self.off_road = self.off_road or not bool(vehicle.on_road)
        # Arrived: at the goal before any collision or leaving the road (a crash on the step it gets there is no arrival).
        if self.goal is not None and self.arrived_step is None and not self.crashed and not self.off_road and self.goal.test(env):
            self.arrived_step = self.steps
        return terminated or truncated or self.crashed or self.off_road

    @property
    def arrived(self) -> bool | None:
        return None if self.goal is None else self.arrived_step is not None


@dataclass
class _Episode:
    """One episode's env and what drives and watches it; ``run`` steps it, ``report`` gives its metrics."""

    task: EpisodeTask
    env: object
    planner_config: object
    faults: Faults
    driver: object  # the MPC's Driver, or None for the IDM ego
    tracker: Tracker | None
    recorder: SceneRecorder
    monitor: CollisionMonitor
    interactions: InteractionLog  # what the tracks lack for the forced brakes: whom the ego led or had yield, crashes
    steps: int
    log: _PlanLog = field(default_factory=_PlanLog)
    step_log: StepLog = field(default_factory=StepLog)
    frames: list = field(default_factory=list)

    def run(self, progress: bool = False) -> _EpisodeEnd:
        """Step until the step limit, the end of the scenario, the first crash or leaving the road."""
        end = _EpisodeEnd(GOALS[self.task.scenario])
        for step in tqdm(range(self.steps), desc=f"{self.task.scenario} seed {self.task.seed}", unit="step", disable=not progress, leave=False):
            action = self._act(step)
            if self.task.video is not None:
                self.frames.append(self._frame())
            _, _, terminated, truncated, _ = self.env.step(action)
            self.step_log.add(self.env, self.driver.last_plan if self.driver else None)
            if self.driver is None:
                self.recorder.record(self.env)
            self.monitor.update(self.env)
            self.interactions.update(self.env)
            if end.update(self.env, terminated, truncated):
                break
        return end

    def _act(self, step: int) -> np.ndarray:
        """The ego's action (the IDM ego drives itself: a zero action), logging the plan and, every
        ``FORECAST_EVERY``-th step, the forecasts of the agents near the ego, to score them open loop."""
        if self.driver is None:
            return np.zeros(2, dtype=np.float32)
        tick = time.perf_counter()
        action = self.driver.act(self.env)
        self.log.add(self.driver.last_plan, time.perf_counter() - tick)
        plan = self.driver.last_plan
        if step % FORECAST_EVERY == 0 and self.task.predictor != "oracle":  # the oracle's forecasts are the truth
            ego, vehicle = self.env.unwrapped.vehicle.position, self.recorder.vehicle
            near = {a: f for a, f in plan.forecasts.items() if np.linalg.norm(vehicle(a).position - ego) <= FORECAST_RANGE}
            self.log.forecasts.append((self.recorder.step, near))
        return action

    def _frame(self):
        """The video frame of this step: the scene planned on and its plan, before the action is taken."""
        label = "IDM ego" if self.driver is None else self.task.predictor
        plan = self.driver.last_plan if self.driver else None
        return self.task.video.draw(self.env, plan, predictor=label, fallbacks=self.log.fallbacks,
                                    agents=self.recorder.vehicles_on_road(self.env), tree=self.planner_config.max_branches > 1)  # fmt: skip

    def report(self, end: _EpisodeEnd, wall: float) -> dict:
        """The episode's result: the task, the collision (if any), driving metrics, plan statistics and faults."""
        recorder, log, driven = self.recorder, self.log, self.driver is not None
        ids, states, valid, size = recorder.tracks()
        others = ids != EGO_ID
        collision = self._collision(ids) if end.crashed else None
        timed_out = end.truncated or recorder.step >= self.steps  # the step limit ends an episode as the time limit does
        at_fault = bool(collision and collision.at_fault)
        interactions = self.interactions.masks([recorder.vehicle(int(a)) for a in ids[others]], states.shape[1])
        ego, tracks, seen, sizes = states[~others][0], states[others], valid[others], (size[~others][0], size[others])
        ttc = time_to_collision(ego, sizes[0], tracks, sizes[1], seen, at_fault_collision=at_fault)  # the metrics' and the trace's
        return {
            **_task_record(self.task),
            "max_branches": self.planner_config.max_branches,
            "risk": self.planner_config.tree.risk,
            "condition_forecasts": self.planner_config.condition_forecasts,
            "steps": recorder.step,
            "collision": end.crashed,
            "collision_at_fault": at_fault,
            "collision_kind": collision.kind if collision else None,
            "collision_with": list(collision.others) if collision else None,
            "background_collision": self.monitor.background_collision,
            "background_crashed_vehicles": self.monitor.background_crashed_vehicles,
            "off_road": end.off_road,
            "completed": completed(self.task.scenario, crashed=end.crashed, off_road=end.off_road, timed_out=timed_out, arrived=end.arrived),
            "arrived": end.arrived,
            "time_to_arrive": None if end.arrived_step is None else round(end.arrived_step * DT, 6),  # s from the start
            **driving_metrics(ego, tracks, seen, DT, sizes=sizes, at_fault_collision=at_fault, agent_ids=ids[others], ttc=ttc, **interactions),
            **_plan_statistics(log),
            "fault_counts": {**self.faults.counts, "coasted": self.tracker.coasted} if self.tracker else self.faults.counts,
            "real_time_factor": recorder.step * DT / wall if wall > 0 else None,
            "prediction": _open_loop_errors(log.forecasts, recorder) if driven else None,
            "trace": episode_trace(self.step_log, ego, tracks, seen, sizes, DT, ttc),
        }

    def _collision(self, ids):
        """The crash's classification, naming vehicles by the recorder's ids. The loop stops at the first crash,
        so the env still holds that step."""
        agent_of = {id(self.recorder.vehicle(int(agent))): int(agent) for agent in ids}
        return self.monitor.classify(self.env, lambda v: agent_of.get(id(v)))


def _task_record(task: EpisodeTask) -> dict:
    """The task as an episode records it, in the keys and order reports have always had (they replay byte for byte):
    the video as its path, whose targets it explains ("nearest" without one, the default it had) and its snapshot. The
    planner's config is the report's (one per cell), not every episode's; its tree settings follow the record."""
    video = task.video
    return {"scenario": task.scenario, "seed": task.seed, "policy": task.policy, "predictor": task.predictor,
            "video": None if video is None else video.path, "config": task.config, "steps": task.steps,
            "explain": "nearest" if video is None else video.explain, "snapshot": None if video is None else video.snapshot,
            "faults": asdict(task.faults), "tracker": task.tracker}  # fmt: skip


def _plan_statistics(log: _PlanLog) -> dict:
    """Planner (``act``) and solve time median/p99 (None without plans), tree steps, fallbacks and prediction faults."""
    return {
        "planner_time_median": float(np.median(log.plan_times)) if log.plan_times else None,
        "planner_time_p99": float(np.percentile(log.plan_times, 99)) if log.plan_times else None,
        "plan_time_median": float(np.median(log.solve_times)) if log.solve_times else None,
        "plan_time_p99": float(np.percentile(log.solve_times, 99)) if log.solve_times else None,
        "tree_steps": log.tree_steps,
        "fallbacks": log.fallbacks,
        "fallback_reasons": log.fallback_reasons,
        "prediction_faults": log.prediction_faults,
    }


def _env_config(task: EpisodeTask) -> dict:
    """highway-env's config: the planner-free observation, the scenario's closed-loop settings, the task's overrides
    and, for a video, the scenario's screen."""
    config = {"observation": OBSERVATION, **find_scenario(task.scenario).closed_loop, **task.config}
    if task.video is not None:
        os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")  # pygame-ce's "dummy" driver renders blank frames
        config = {**find_scenario(task.scenario).screen, **config}
    return config


def _step_limit(task: EpisodeTask, env, config: dict) -> int:
    """The scenario's duration in steps, or the task's ``steps`` where fewer."""
    steps = int(round(config.get("duration", env.unwrapped.config["duration"]) / DT))
    if task.steps is not None:
        if task.steps < 1:
            raise ValueError(f"steps must be >= 1, got {task.steps}")
        steps = min(steps, task.steps)
    return steps


def run_episode(task: EpisodeTask, weights: str | bytes | None = None, progress: bool = False) -> dict:
    """Drive one episode; never raises for a planner failure (the planner falls back and says so).

    :param progress: show a bar of its steps (a single episode run by hand; ``drive`` shows one of episodes)
    """
    from planner import PlannerConfig

    if task.policy not in POLICIES:
        raise ValueError(f"unknown policy {task.policy!r}; known: {', '.join(POLICIES)}")
    planner_config = PlannerConfig.from_dict(task.planner)  # a bad config fails before the env is made
    config = _env_config(task)
    env = make_env(task.scenario, **config)
    env.reset(seed=task.seed)
    faults = Faults(task.faults, task.seed)
    driver, tracker = _driver(task, env, planner_config, faults, weights)
    # The driver records what it plans on; the IDM ego has no driver, so the episode records itself.
    recorder = driver.recorder if driver is not None else SceneRecorder()
    if driver is None:
        recorder.reset(env)
    monitor = CollisionMonitor(env)  # after the IDM hand-over: it follows the ego in place now
    interactions = InteractionLog(env)  # the same
    episode = _Episode(task, env, planner_config, faults, driver, tracker, recorder, monitor, interactions, _step_limit(task, env, config))
    started = time.perf_counter()
    end = episode.run(progress)
    wall = time.perf_counter() - started
    if driver is not None:  # the driver records at its next act: the frame after the last step
        recorder.record(env)
    result = episode.report(end, wall)
    env.close()
    if task.video is not None and episode.frames:
        task.video.save(episode.frames)
    return result


def iter_episodes(
    tasks: list[EpisodeTask], workers: int = 1, weights: str | None = None, progress: bool = True, engine: str = "local", address: str | None = None
):
    """Yield each episode's result as soon as it ends (any order), with a progress bar.

    The episodes run in ``workers`` local processes, or as Ray tasks (``engine="ray"``, see
    ``tnt_plan.engines``), which get the TNT weights' bytes from Ray's object store.
    """
    shared = weights
    if engine == "ray" and any(t.policy == "mpc" and t.predictor == "tnt" for t in tasks):
        shared = tnt_weights_file(weights).read_bytes()  # the same model on every node
    with tqdm(total=len(tasks), desc="episodes", unit="episode", disable=not progress) as bar:
        for result in run_jobs(run_episode, tasks, shared, engine=engine, workers=workers, address=address):
            bar.update(1)
            yield result
