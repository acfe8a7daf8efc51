"""Micro-benchmarks: ``predict`` latency on consecutive recorded highway scenes, against a baseline in the same run."""

from __future__ import annotations

import contextlib
import itertools
import time
from dataclasses import replace

import numpy as np
from tqdm import tqdm

from tnt_plan.forecast import ConstantVelocity
from tnt_plan.evaluate.timing import machine_summary, time_calls
from tnt_plan.highway import SceneRecorder, make_env


def dense_highway_scenes(seed: int = 0, vehicles: int = 80, start: int = 12, count: int = 1) -> list:
    """``count`` consecutive scenes (0.1 s apart, from step ``start``) of a dense 4-lane highway.

    Recorded as the planner records them (``SceneRecorder``), with vehicles out to 400 m where the
    planner keeps 150 m, so that a scene has enough agents. Timing a run of consecutive scenes
    rather than one scene again and again gives what changes between steps its real cost.
    """
    env = make_env("highway", seed=seed, lanes_count=4, vehicles_count=vehicles, vehicles_density=2.0)
    recorder = SceneRecorder(agent_range=400.0)
    recorder.reset(env)
    scenes = []
    for step in range(start + count):
        env.step(np.zeros(2, dtype=np.float32))
        recorder.record(env)
        if step >= start:
            scenes.append(recorder.scene())
    return scenes


def ego_plan_ahead(scene, steps: int = 30) -> np.ndarray:
    """(steps, 2) the ego going on at its velocity now: a plan for timing (its cost does not depend on what it says)."""
    now = scene.current(scene.ego_id)
    return now[:2] + now[2:4] * scene.dt * np.arange(1, steps + 1)[:, None]


def _second_episode(stop_at: float) -> None:
    """Forecast 16 agents again and again on torch with its own thread count until ``stop_at``
    (``time.time()``): the load of a second episode beside the one timed."""
    from predictor.tnt import TNT

    scene = dense_highway_scenes()[0]
    model = TNT(threads=None, runtime="torch")
    agents = [int(a) for a in scene.agent_ids if a != scene.ego_id][:16]
    while time.time() < stop_at:
        model.predict(scene, agents)


def predict_latency(model, agent_counts=(1, 8, 16, 32), repeats: int = 50, busy: int = 0, busy_limit: float = 600.0, reference=None,
                    progress: bool = True) -> dict:
    """Median and p95 of ``model.predict`` for each number of agents, and of constant velocity.

    The same model is also timed in the same run on the torch runtime, with one thread
    (``tnt_torch``: what ONNX Runtime gains) and with torch's own thread count
    (``tnt_torch_threads``: the setting a user gets without TNT's).

    :param reference: another TNT (e.g. the agent-centric encoder) timed in the same run, after ``model`` at each agent count

    :param busy: processes that run TNT beside the timed calls, as second episodes would (0: a
        quiet machine); each forecasts 16 agents in a loop on torch with its own thread count
    :param busy_limit: they stop by themselves after this many seconds at the latest
    :param progress: a bar over the agent counts
    """
    scenes = dense_highway_scenes(count=repeats + 3)
    others = [[int(a) for a in scene.agent_ids if a != scene.ego_id] for scene in scenes]
    if min(len(agents) for agents in others) < max(agent_counts):
        raise ValueError(f"a benchmark scene has only {min(len(a) for a in others)} agents, fewer than {max(agent_counts)}")
    if busy < 0:
        raise ValueError(f"busy must be >= 0, got {busy}")
    baseline = ConstantVelocity()
    result = _latency_header(model, scenes, others, busy)
    if model.config.conditioned:
        planned = [replace(scene, ego_plan=ego_plan_ahead(scene)) for scene in scenes]
        result["tnt_conditioned"] = {}
    with _second_episodes(busy, busy_limit):
        for count in tqdm(agent_counts, desc="agent counts timed", unit="count", disable=not progress):

            def steps(predictor):
                """One call per consecutive scene, its first ``count`` agents."""
                order = itertools.cycle(range(len(scenes)))
                return lambda: predictor.predict(scenes[(i := next(order))], others[i][:count])

            _time_model(result, model, count, steps, repeats)
            if model.config.conditioned:  # the same calls, told the ego's plan (what the planner asks)
                order = itertools.cycle(range(len(planned)))
                result["tnt_conditioned"][count] = time_calls(lambda: model.predict(planned[(i := next(order))], others[i][:count]), repeats)
            result["constant_velocity"][count] = time_calls(steps(baseline), repeats)
            if reference is not None:
                result["reference_encoder"] = reference.config.encoder
                result.setdefault("reference", {})[count] = time_calls(steps(reference), repeats)
    return result


def _latency_header(model, scenes: list, others: list[list[int]], busy: int) -> dict:
    """``predict_latency``'s result before any timing: the machine, the settings and the scenes, and an empty dict
    per series."""
    import torch

    return {
        "machine": machine_summary(),
        "tnt_threads": model.threads,
        "torch_threads": torch.get_num_threads(),
        "busy_processes": busy,
        "scene_agents": min(len(agents) for agents in others),
        "scene_lanes": len(scenes[0].lanes),
        "scenes": len(scenes),
        "encoder": model.config.encoder,
        "runtime": model.runtime,
        "tnt": {},
        "tnt_torch": {},
        "tnt_torch_threads": {},
        "constant_velocity": {},
    }


def _time_model(result: dict, model, count: int, steps, repeats: int) -> None:
    """Time ``model`` on its own runtime, then on torch with one thread and with torch's own thread count; the model's
    runtime and threads are restored whatever happens."""
    own_threads = model.threads
    result["tnt"][count] = time_calls(steps(model), repeats)
    own_runtime, model.runtime = model.runtime, "torch"
    try:
        result["tnt_torch"][count] = time_calls(steps(model), repeats)
        model.threads = None
        result["tnt_torch_threads"][count] = time_calls(steps(model), repeats)
    finally:
        model.threads, model.runtime = own_threads, own_runtime


@contextlib.contextmanager
def _second_episodes(busy: int, busy_limit: float):
    """``busy`` processes forecasting beside the timed calls (``_second_episode``) while the block runs; they are
    stopped when it ends."""
    import multiprocessing

    context = multiprocessing.get_context("spawn")
    episodes = [context.Process(target=_second_episode, args=(time.time() + busy_limit,), daemon=True) for _ in range(busy)]
    for episode in episodes:
        episode.start()
    if episodes:
        time.sleep(5.0)  # until they are forecasting
    try:
        yield
    finally:
        for episode in episodes:
            episode.terminate()
            episode.join()


def format_latency(result: dict) -> str:
    """``predict_latency``'s result as the lines ``tnt-plan bench latency`` prints."""
    load = f", {result['busy_processes']} other processes running TNT" if result["busy_processes"] else ""
    lines = [f"predict latency on {result['scenes']} consecutive highway scenes of {result['scene_agents']}+ agents ({result['machine']}{load}):"]
    for count, tnt in result["tnt"].items():
        on_torch, torch_threads, cv = result["tnt_torch"][count], result["tnt_torch_threads"][count], result["constant_velocity"][count]
        reference = result.get("reference", {}).get(count)
        conditioned = result.get("tnt_conditioned", {}).get(count)
        lines.append(
            f"  {count:3d} agents: TNT ({result['runtime']}) median {tnt['median_ms']:.2f} ms, p95 {tnt['p95_ms']:.2f} ms;"
            f" on torch median {on_torch['median_ms']:.2f} ms, with torch's {result['torch_threads']} threads {torch_threads['median_ms']:.2f} ms;"
            f" constant velocity median {cv['median_ms']:.3f} ms"
            + (f"; reference ({result['reference_encoder']} encoder) median {reference['median_ms']:.2f} ms" if reference else "")
            + (f"; given the ego's plan median {conditioned['median_ms']:.2f} ms ({100 * (conditioned['median_ms'] / tnt['median_ms'] - 1):+.0f} %)"
               if conditioned else "")
        )
    return "\n".join(lines)
