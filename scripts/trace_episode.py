"""Print one closed-loop episode step by step: the ego, its two nearest vehicles, the plan's first control and lane,
the speed the lane choice allowed, the junction decision and the widest collision margin.

    python scripts/trace_episode.py roundabout 1046 --from 6.0           # TNT-MPC, the scoreboard's traffic
    python scripts/trace_episode.py highway 1070 --predictor cv --from 0
    python scripts/trace_episode.py highway 1041 --weights predictor/weights/tnt_highway_path.pt

For finding out why an episode of the scoreboard ends the way it does (BENCHMARKS.md cites it).
"""

from __future__ import annotations

import argparse
import os

import numpy as np

os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")

from planner import Planner  # noqa: E402
from tnt_plan.evaluate.loop.closed_loop import OBSERVATION, make_predictor  # noqa: E402
from tnt_plan.highway import DT, SCENARIOS, Driver, find_scenario, make_env  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenario", choices=list(SCENARIOS))
    parser.add_argument("seed", type=int)
    parser.add_argument("--predictor", default="tnt", choices=["tnt", "cv", "oracle", "none"])
    parser.add_argument("--weights", help="TNT weights file (default: the shipped weights)")
    parser.add_argument("--from", dest="start", type=float, default=0.0, help="print from this time on [s]")
    args = parser.parse_args()
    env = make_env(args.scenario, observation=OBSERVATION, **find_scenario(args.scenario).closed_loop)
    env.reset(seed=args.seed)
    predictor = make_predictor(args.predictor, args.weights)
    if hasattr(predictor, "bind"):
        predictor.bind(env)
    driver = Driver(Planner(predictor=predictor))
    steps = int(round(env.unwrapped.config["duration"] / DT))
    for step in range(steps):
        action = driver.act(env)
        plan, ego = driver.last_plan, env.unwrapped.vehicle
        if step * DT >= args.start - 1e-9:
            others = sorted((v for v in env.unwrapped.road.vehicles if v is not ego), key=lambda v: np.linalg.norm(v.position - ego.position))[:2]
            near = " ".join(f"[d={np.linalg.norm(v.position - ego.position):.1f} at {v.position.round(1)} v={v.speed:.1f} h={v.heading:.2f} {v.lane_index[:2]}]" for v in others)
            rows = plan.constraints
            margin = f"{rows.margin.max():.2f}" if rows.count else "-"
            print(f"t={step * DT:.1f} ego {ego.position.round(1)} v={ego.speed:.2f} h={ego.heading:.2f} {ego.lane_index} "
                  f"u={plan.controls[0].round(2)} {plan.status} follows {plan.lane_id} allowed={plan.speed_allowed:.1f} "
                  f"junction={plan.junction or '-'} rows={rows.count} max_margin={margin} | {near}")  # fmt: skip
        _, _, terminated, truncated, _ = env.step(action)
        if ego.crashed:
            print(f"collision at {step * DT:.1f} s")
            break
        if terminated or truncated:
            break


if __name__ == "__main__":
    main()
