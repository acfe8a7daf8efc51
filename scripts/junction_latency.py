"""``TNT().predict`` time on junction scenes, where branch coverage has work to do (``bench latency`` times a highway).

    python scripts/junction_latency.py --scenario roundabout intersection --json runs/junction_latency.json

Records consecutive scenes of each scenario as the planner records them (``SceneRecorder``, highway-env's IDM
ego, seed 0), then times one ``predict`` per scene of the up to 16 vehicles nearest the ego, after 3 warm-up calls.
Run it from two checkouts (``PYTHONPATH=CHECKOUT``) one after the other to compare them on the same scenes.
"""

from __future__ import annotations

import argparse
import platform
import time
from dataclasses import replace

import numpy as np

from predictor.tnt import TNT
from tnt_plan.highway import EGO_ID, SceneRecorder
from tnt_plan.highway.datagen import start_episode
from tnt_plan.io import write_json


def scenes(scenario: str, count: int) -> list:
    env, _ = start_episode(scenario, 0, 0)
    recorder = SceneRecorder()
    recorder.reset(env)
    out = []
    for _ in range(count):
        env.step(np.zeros(2, dtype=np.float32))
        recorder.record(env)
        out.append(recorder.scene())
    env.close()
    return out


def nearest(scene, agents: int) -> list[int]:
    ego = scene.current(EGO_ID)[:2]
    others = [int(a) for a in scene.agent_ids if a != EGO_ID]
    return sorted(others, key=lambda a: float(np.linalg.norm(scene.current(a)[:2] - ego)))[:agents]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", nargs="+", default=["roundabout", "intersection"])
    parser.add_argument("--scenes", type=int, default=60)
    parser.add_argument("--agents", type=int, default=16)
    parser.add_argument("--weights", help="a weights file (default: the shipped weights)")
    parser.add_argument("--selection", choices=["branch", "nms"], help="override the file's stage-3 selection")
    parser.add_argument("--json")
    args = parser.parse_args()
    model = TNT() if args.weights is None else TNT.load(args.weights)
    if args.selection:
        model.config = replace(model.config, selection=args.selection)
    result = {"machine": f"{platform.machine()}, {platform.node()}", "scenarios": {}}
    for scenario in args.scenario:
        recorded = [s for s in scenes(scenario, args.scenes) if len(s.agent_ids) > 1]
        for scene in recorded[:3]:
            model.predict(scene, nearest(scene, args.agents))
        times, counts = [], []
        for scene in recorded:
            agents = nearest(scene, args.agents)
            start = time.perf_counter()
            model.predict(scene, agents)
            times.append(1e3 * (time.perf_counter() - start))
            counts.append(len(agents))
        entry = {"calls": len(times), "mean_agents": float(np.mean(counts)), "median_ms": float(np.median(times)), "p95_ms": float(np.percentile(times, 95))}
        result["scenarios"][scenario] = entry
        print(f"{scenario:<13} {entry['calls']} calls, {entry['mean_agents']:.1f} agents: median {entry['median_ms']:.2f} ms, p95 {entry['p95_ms']:.2f} ms")
    if args.json:
        write_json(args.json, result)


if __name__ == "__main__":
    main()
