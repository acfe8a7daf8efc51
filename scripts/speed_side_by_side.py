"""Issue 32's speed targets, two source trees side by side in one run: the ratios, not absolute times.

    python scripts/speed_side_by_side.py --trees /tmp/base . --rounds 3 --json runs/speed.json

Each measurement runs in a fresh process per tree (``PYTHONPATH`` = that tree), the trees taking
turns for ``--rounds`` rounds, so that both see the same load on a shared machine. Nothing else
should run meanwhile. The measurements:

- ``busy``: ``plan_bench.busy_road_latency`` (this tree's scene, either tree's planner), warm as
  in a closed loop and cold as at an episode's first step: per round the medians of ``plan``, of
  its ``Plan.qp_time`` and of their ratio (the ratio's "ms" is the ratio itself);
- ``predict``: ``TNT().predict`` for the 16 vehicles nearest the ego on scenes recorded as the
  ``Driver`` records them (the scoreboard's highway, the ego coasting);
- ``act``: ``Driver(Planner(TNT())).act`` per step on the scoreboard's highway;
- ``idm``: highway-env's own IDM ego on the same seeds and steps, for the wall time per simulated
  second (``act`` + ``env.step`` against ``env.step`` alone).

Medians are over all samples of all rounds of a tree (``busy``: over the rounds' medians).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent.parent  # this tree: its BusyRoad is the scene both trees plan
SEEDS = (1000, 1001)
STEPS = 100  # per seed


def loop_config(scenario: str) -> dict:
    """The scoreboard's highway-env config of ``scenario`` (observation included), in this tree or in one from
    before the scenario registry and the evaluate subpackages (commit 7cd3e8c and earlier)."""
    try:
        from tnt_plan.evaluate.loop.closed_loop import OBSERVATION
        from tnt_plan.highway import find_scenario
    except ImportError:
        from tnt_plan.evaluate.closed_loop import OBSERVATION, SCENARIO_CONFIG

        return {"observation": OBSERVATION, **SCENARIO_CONFIG.get(scenario, {})}
    return {"observation": OBSERVATION, **find_scenario(scenario).closed_loop}


def _measure(what: str) -> dict:
    """One measurement in this process (the tree is whatever ``planner`` and ``predictor`` import from)."""
    os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")
    if what == "busy":
        return _measure_busy()
    config = loop_config("highway")
    if what == "predict":
        return _measure_predict(config)
    if what in ("act", "idm"):
        return _measure_driving(what, config)
    raise ValueError(f"unknown measurement {what!r}")


def _measure_busy() -> dict:
    """This tree's busy road planned by the imported tree's planner: one median per round (seconds, like the other
    measurements' samples)."""
    import importlib.util

    try:
        import tnt_plan.evaluate.timing  # noqa: F401 - the busy road's module needs it
    except ImportError:  # a tree from before it: this tree's, which needs only numpy
        timing = importlib.util.spec_from_file_location("tnt_plan.evaluate.timing", HERE / "tnt_plan" / "evaluate" / "timing.py")
        sys.modules["tnt_plan.evaluate.timing"] = module = importlib.util.module_from_spec(timing)
        timing.loader.exec_module(module)
    spec = importlib.util.spec_from_file_location("plan_bench_here", HERE / "tnt_plan" / "evaluate" / "bench" / "plan.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    result = bench.busy_road_latency(steps=200)
    return {f"{name}_{key}": [result[name][key]["median_ms"] / 1000] for name in ("warm", "cold") for key in ("plan", "qp_solve_in_plan")} | {
        f"{name}_plan_over_qp": [result[name]["plan_over_qp"] / 1000] for name in ("warm", "cold")}  # fmt: skip


def nearest(scene, count: int = 16) -> list[int]:
    """The ``count`` agents nearest the ego, nearest first."""
    ego = scene.current(scene.ego_id)
    distance = np.linalg.norm(scene.history[:, -1, :2] - ego[:2], axis=1)
    return [int(scene.agent_ids[i]) for i in np.argsort(distance) if scene.agent_ids[i] != scene.ego_id][:count]


def coasting_scenes(config: dict):
    """(seed, step, scene) of the coasting ego's highway, ``SEEDS`` x ``STEPS``, recorded as the ``Driver`` records them."""
    from tnt_plan.highway import SceneRecorder, make_env

    for seed in SEEDS:
        env = make_env("highway", seed=seed, **config)
        recorder = SceneRecorder()
        recorder.reset(env)
        for step in range(STEPS):
            env.step(np.zeros(2, dtype=np.float32))
            recorder.record(env)
            yield seed, step, recorder.scene()
        env.close()


def _measure_predict(config: dict) -> dict:
    """``TNT().predict`` of the 16 vehicles nearest the ego, per step of the coasting ego's highway (after 3 steps
    of warm-up)."""
    from predictor.tnt import TNT

    model, samples = TNT(), []
    for _, step, scene in coasting_scenes(config):
        agents = nearest(scene)
        start = time.perf_counter()
        model.predict(scene, agents)
        if step >= 3:
            samples.append(time.perf_counter() - start)
    return {"predict": samples}


def _measure_driving(what: str, config: dict) -> dict:
    """Per step, the time to act (``act``: ``Driver(Planner(TNT()))``; ``idm``: highway-env's IDM ego, a zero action)
    and of ``env.step``, and the steps simulated."""
    from tnt_plan.highway import Driver, hand_ego_to_idm, make_env

    driver = None
    if what == "act":
        from planner import Planner
        from predictor.tnt import TNT

        driver = Driver(Planner(TNT()))
    act, step_time, simulated = [], [], 0
    for seed in SEEDS:
        env = make_env("highway", seed=seed, **config)
        env.reset(seed=seed)
        if driver is None:
            hand_ego_to_idm(env)
        else:
            driver.reset()
        for _ in range(STEPS):
            start = time.perf_counter()
            action = np.zeros(2, dtype=np.float32) if driver is None else driver.act(env)
            act.append(time.perf_counter() - start)
            start = time.perf_counter()
            _, _, done, truncated, _ = env.step(action)
            step_time.append(time.perf_counter() - start)
            simulated += 1
            if done or truncated:
                break
        env.close()
    return {"act": act, "env_step": step_time, "simulated_steps": simulated}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trees", type=Path, nargs=2, required=True, help="the commit before and the new tree (source checkouts)")
    parser.add_argument("--rounds", type=int, default=3, help="turns each tree takes per measurement")
    parser.add_argument("--only", nargs="+", default=["busy", "predict", "act", "idm"], help="measurements to run")
    parser.add_argument("--json", type=Path, help="write every summary here")
    parser.add_argument("--measure", help=argparse.SUPPRESS)  # the child process's own measurement
    args = parser.parse_args(argv)
    if args.measure:
        print(json.dumps(_measure(args.measure)))
        return 0
    from tnt_plan.evaluate.timing import timing_summary  # the orchestrator's own tree
    trees = [tree.resolve() for tree in args.trees]
    samples = {str(tree): {} for tree in trees}
    for what in args.only:
        for round_ in range(args.rounds):
            for tree in trees if round_ % 2 == 0 else trees[::-1]:
                env = {**os.environ, "PYTHONPATH": str(tree), "SDL_VIDEODRIVER": "offscreen"}
                out = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--trees", *map(str, trees), "--measure", what],
                                     cwd=tree, env=env, capture_output=True, text=True, check=True)  # fmt: skip
                for key, values in json.loads(out.stdout.strip().splitlines()[-1]).items():
                    cell = samples[str(tree)].setdefault(f"{what}:{key}", [])
                    cell.extend(values if isinstance(values, list) else [values])
                print(f"{what} round {round_ + 1} {tree} done", file=sys.stderr, flush=True)
    summary = {}
    for tree, cells in samples.items():
        summary[tree] = {key: timing_summary(v) for key, v in cells.items() if not key.endswith("simulated_steps")}
        if "act:act" in cells and "idm:env_step" in cells:
            tnt_mpc = (np.sum(cells["act:act"]) + np.sum(cells["act:env_step"])) / np.sum(cells["act:simulated_steps"])
            idm = (np.sum(cells["idm:act"]) + np.sum(cells["idm:env_step"])) / np.sum(cells["idm:simulated_steps"])
            summary[tree]["wall_per_simulated_second"] = {"tnt_mpc_s": 10 * tnt_mpc, "idm_s": 10 * idm, "ratio": tnt_mpc / idm}
    before, after = (summary[str(tree)] for tree in trees)
    ratios = {key: after[key]["median_ms"] / before[key]["median_ms"] for key in after if key in before and isinstance(after[key], dict) and "median_ms" in after[key]}
    result = {"machine": f"{os.cpu_count()} cores", "load_average": list(os.getloadavg()), "trees": [str(t) for t in trees], "summary": summary,
              "new_over_before_median": ratios}  # fmt: skip
    print(json.dumps(result, indent=1))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
