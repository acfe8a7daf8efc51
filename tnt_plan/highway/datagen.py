"""Generate training windows from highway-env traffic driven by IDM/MOBIL, ego included.

Each episode draws its own traffic (density, lane count, vehicle mix, speeds) from
``numpy.random.default_rng([seed, episode])``, so a seed gives the same data whatever the number of
workers, and episode files already on disk are skipped: a rerun resumes.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from tnt_plan.engines import check_engine, run_jobs
from tnt_plan.highway.dataset import (
    FORMAT_VERSION, FUTURE_STEPS, HISTORY_STEPS, episode_bytes, episode_path, full_future_windows, load_episode,
)  # fmt: skip
from tnt_plan.highway.envs import DT, SCENARIOS, find_scenario, hand_ego_to_idm, make_env
from tnt_plan.highway.recorder import EGO_ID, LANE_RANGE, SceneRecorder
from tnt_plan.io import write_atomic, write_json

DRIVER_TYPES = {
    "highway_env.vehicle.behavior.IDMVehicle": 0.6,
    "highway_env.vehicle.behavior.AggressiveVehicle": 0.2,
    "highway_env.vehicle.behavior.DefensiveVehicle": 0.2,
}
MAX_SPEED = 40.0  # m/s, highway-env's Vehicle.MAX_SPEED


# Fast traffic: in this share of highway and exit episodes the lanes allow FAST_SPEED_LIMIT and some
# drivers want to go faster than highway-env's 30 m/s limit, so training also sees agents up to 40 m/s.
FAST_EPISODES = 0.3
FAST_SPEED_LIMIT = MAX_SPEED

def sample_traffic(scenario: str, rng: np.random.Generator, ranges: dict | None = None, default: bool = False) -> dict:
    """highway-env config overrides for one episode, plus the speed spread of its drivers.

    :param ranges: for the scenarios with ``Scenario.data_ranges`` (highway, exit), overrides of them:
        ``lanes_count`` (choices), ``vehicles_count`` and ``vehicles_density`` ([low, high])
    :param default: highway-env's own traffic instead (its config and driver, no speed spread, no fast drivers),
        with only the ``ranges`` given drawn on top: traffic that no training or validation episode drew
    """
    settings = find_scenario(scenario)
    if ranges and settings.data_ranges is None:
        ranged = [name for name, s in SCENARIOS.items() if s.data_ranges is not None]
        raise ValueError(f"traffic ranges apply to {', '.join(ranged)} only, not {scenario!r}")
    if default:
        traffic = {"duration": settings.data_duration, "speed_spread": 0.0}
        for name, bounds in (ranges or {}).items():
            traffic[name] = int(rng.choice(bounds)) if name == "lanes_count" else type(bounds[0])(rng.uniform(*bounds))
        return traffic
    types = list(DRIVER_TYPES)
    traffic = {
        "other_vehicles_type": str(rng.choice(types, p=list(DRIVER_TYPES.values()))),
        "duration": settings.data_duration,
        "speed_spread": float(rng.uniform(0.0, 0.15)),
    }
    if settings.data_ranges is not None:
        bounds = {**settings.data_ranges, **(ranges or {})}
        traffic.update(
            lanes_count=int(rng.choice(bounds["lanes_count"])),
            vehicles_count=int(rng.integers(bounds["vehicles_count"][0], bounds["vehicles_count"][1] + 1)),
            vehicles_density=float(rng.uniform(*bounds["vehicles_density"])),
        )
        if rng.random() < FAST_EPISODES:
            traffic.update(speed_limit=FAST_SPEED_LIMIT, fast_share=float(rng.uniform(0.2, 0.7)))
    if scenario == "intersection":
        traffic.update(spawn_probability=float(rng.uniform(0.3, 0.9)), initial_vehicle_count=int(rng.integers(6, 14)))
    return traffic


def start_episode(scenario: str, seed: int, episode: int, duration: float | None = None, ranges: dict | None = None, default: bool = False):
    """The env of one IDM/MOBIL episode (ego included), reset, with its traffic drawn from ``[seed, episode]``.

    :param duration: seconds to simulate; default the scenario's ``data_duration``
    :param ranges, default: traffic ranges and highway-env's own traffic, see ``sample_traffic``
    :return: the env and its traffic (``sample_traffic``'s dict, ``duration`` set)
    """
    rng = np.random.default_rng([seed, episode])
    traffic = sample_traffic(scenario, rng, ranges, default)
    if duration is not None:
        traffic["duration"] = duration
    config = {k: v for k, v in traffic.items() if k not in ("speed_spread", "speed_limit", "fast_share")}
    env = make_env(scenario, **config)
    env.reset(seed=int(rng.integers(2**31 - 1)))
    hand_ego_to_idm(env)
    road = env.unwrapped.road
    if "speed_limit" in traffic:
        for lane in road.network.lanes_list():
            lane.speed_limit = traffic["speed_limit"]
    for vehicle in road.vehicles:
        if hasattr(vehicle, "target_speed"):
            vehicle.target_speed *= 1.0 + rng.uniform(-1.0, 1.0) * traffic["speed_spread"]
            if "fast_share" in traffic and rng.random() < traffic["fast_share"]:
                vehicle.target_speed = float(rng.uniform(30.0, traffic["speed_limit"]))
    return env, traffic


def simulate_episode(scenario: str, seed: int, episode: int, duration: float | None = None, ranges: dict | None = None) -> dict:
    """Simulate one IDM/MOBIL episode (``start_episode``) and return what an episode file holds."""
    env, traffic = start_episode(scenario, seed, episode, duration, ranges)
    recorder = SceneRecorder(HISTORY_STEPS)
    recorder.reset(env)
    steps = int(round(traffic["duration"] / DT))
    for _ in range(steps):
        # The IDM ego ignores the action, but the info returns it: one array for every step would share it
        # between steps' infos, which gymnasium's env checker warns of.
        env.step(np.zeros(2, dtype=np.float32))
        recorder.record(env)
        if env.unwrapped.vehicle.crashed:
            break
    agent_ids, states, valid, size = recorder.tracks()
    # Sample the lanes every vehicle drove past, once a second, out to LANE_RANGE plus what it can
    # drive in that second, so each window's lanes are complete within LANE_RANGE of its agent.
    stride = int(round(1.0 / DT))
    for row in range(len(agent_ids)):
        for step in np.flatnonzero(valid[row])[::stride]:
            recorder.lane_map.lanes_near(states[row, step, :2], LANE_RANGE + stride * DT * MAX_SPEED)
    env.close()
    return dict(
        scenario=scenario, episode=episode, seed=seed, traffic=traffic, agent_ids=agent_ids, ego_id=EGO_ID,
        states=states, valid=valid, size=size, lanes=recorder.lane_map.sampled_lanes(), lane_coverage=LANE_RANGE,
        windows=full_future_windows(valid),
    )  # fmt: skip


@dataclass(frozen=True)
class _Job:
    scenario: str
    seed: int
    episode: int
    duration: float | None
    ranges: dict | None


def _run_job(job: _Job, _shared=None) -> tuple[int, int, bytes]:
    """One episode file's contents: the process that asked for it writes it (a Ray task may run on
    a node that does not see the output folder)."""
    episode = simulate_episode(job.scenario, job.seed, job.episode, job.duration, job.ranges)
    return job.episode, len(episode["windows"]), episode_bytes(**episode)


def _existing_windows(path: Path) -> int | None:
    """Window count of a complete episode file, or None if it is absent, unreadable or of an older
    format whose lanes cover less than LANE_RANGE (it is then generated again)."""
    if not path.exists():
        return None
    try:
        episode = load_episode(path)
    except ValueError:
        return None
    return len(episode["windows"]) if float(episode["lane_coverage"]) >= LANE_RANGE else None


def _check_folder(manifest_path: Path, wanted: dict) -> None:
    """ValueError unless the folder's manifest (if any) is of the same data (``wanted``) and format: a resumed folder
    never mixes two runs' episodes."""
    if not manifest_path.exists():
        return
    out = manifest_path.parent
    try:
        previous = json.loads(manifest_path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise ValueError(f"{manifest_path} is corrupt ({error}); delete it (the episode files are checked one by one)") from None
    if not isinstance(previous, dict):
        raise ValueError(f"{manifest_path} is corrupt: it holds a {type(previous).__name__}, not an object; delete it")
    held = {key: previous.get(key) for key in wanted}
    if held != wanted:
        raise ValueError(f"{out} holds data for {held}; use another folder for {wanted}")
    if previous.get("format_version") != FORMAT_VERSION:
        raise ValueError(f"{out} holds episode files of format {previous.get('format_version')}, not {FORMAT_VERSION}; regenerate it in another folder")


def _check_arguments(scenario: str, episodes: int, workers: int, engine: str, address: str | None, ranges: dict | None) -> None:
    """ValueError for any bad argument of ``generate``, before it creates the folder or simulates anything."""
    find_scenario(scenario)
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    check_engine(engine, address)
    sample_traffic(scenario, np.random.default_rng(0), ranges)  # reject bad ranges before any work


def _prepare_folder(out: Path, wanted: dict) -> Path:
    """Create ``out`` (or check that it holds the ``wanted`` data) and clear what interrupted writes left; its manifest path."""
    out.mkdir(parents=True, exist_ok=True)
    manifest_path = out / "manifest.json"
    _check_folder(manifest_path, wanted)
    for stale in out.glob("*.tmp"):
        stale.unlink()  # left by an interrupted write; never trusted
    return manifest_path


def _plan_episodes(
    out: Path, scenario: str, seed: int, episodes: int, duration: float | None, ranges: dict | None,
) -> tuple[dict[int, int], list[_Job]]:  # fmt: skip
    """The window counts of the episode files already complete in ``out``, and a job for each of the others: a rerun
    resumes."""
    windows = {}
    todo = []
    for episode in range(episodes):
        count = _existing_windows(episode_path(out, episode))
        if count is None:
            todo.append(_Job(scenario, seed, episode, duration, ranges))
        else:
            windows[episode] = count
    return windows, todo


def _write_episodes(
    out: Path, todo: list[_Job], windows: dict[int, int], episodes: int, desc: str, progress: bool,
    engine: str, workers: int, address: str | None,
) -> int:  # fmt: skip
    """Run ``todo`` and write each episode file as it comes, in this process; ``windows`` gets each file's count.

    :return: the windows of the files written
    """
    bar = tqdm(total=episodes, initial=len(windows), desc=desc, unit="episode", disable=not progress)
    new_windows = 0
    try:
        for episode, count, data in run_jobs(_run_job, todo, engine=engine, workers=workers, address=address):
            write_atomic(episode_path(out, episode), lambda handle: handle.write(data))
            windows[episode] = count
            new_windows += count
            bar.update(1)
            bar.set_postfix(windows=sum(windows.values()))
    finally:
        bar.close()
    return new_windows


def _manifest(
    scenario: str, seed: int, duration: float | None, ranges: dict | None, episodes: int, windows: dict[int, int],
) -> dict:  # fmt: skip
    """What ``manifest.json`` says of the data: the folder's arguments, its format and its window counts."""
    return {
        "format_version": FORMAT_VERSION,
        "scenario": scenario,
        "seed": seed,
        "duration": duration,
        "ranges": ranges,
        "episodes": episodes,
        "windows": int(sum(windows.values())),
        "windows_per_episode": {str(k): v for k, v in sorted(windows.items())},
        "history_steps": HISTORY_STEPS,
        "future_steps": FUTURE_STEPS,
        "dt": DT,
    }


def generate(
    scenario: str,
    episodes: int,
    seed: int,
    out: str | Path,
    workers: int = 1,
    progress: bool = True,
    duration: float | None = None,
    ranges: dict | None = None,
    engine: str = "local",
    address: str | None = None,
) -> dict:
    """Write ``episodes`` episode files and a manifest to ``out``; resume where files exist.

    The episodes are simulated in ``workers`` processes or as Ray tasks (``tnt_plan.engines``);
    this process writes every file.

    ``manifest.json`` describes the data (scenario, seed, episodes, windows); ``generation.json``
    how the last run went (episodes it wrote, seconds, windows per second, workers).

    :param ranges: traffic ranges for highway and exit, see ``sample_traffic``
    :return: the manifest and the run's figures in one dict
    """
    _check_arguments(scenario, episodes, workers, engine, address, ranges)
    out = Path(out)
    manifest_path = _prepare_folder(out, {"scenario": scenario, "seed": seed, "duration": duration, "ranges": ranges})
    windows, todo = _plan_episodes(out, scenario, seed, episodes, duration, ranges)
    start = time.perf_counter()
    new_windows = _write_episodes(out, todo, windows, episodes, f"generate {scenario}", progress, engine, workers, address)
    elapsed = time.perf_counter() - start
    manifest = _manifest(scenario, seed, duration, ranges, episodes, windows)
    # How this run went (the last one, if it resumed another) is not part of the data: its own file,
    # so the manifest is the same bytes however many runs it took.
    run = {
        "generated_episodes": len(todo),
        "generation_seconds": round(elapsed, 3),
        "windows_per_second": round(new_windows / elapsed, 1) if todo and elapsed > 0 else None,
        "workers": workers,
        "engine": engine,
    }
    write_json(out / "generation.json", run)
    write_json(manifest_path, manifest)
    return {**manifest, **run}
