"""Drive one highway-env episode with the TNT-MPC planner and write a GIF of it.

    python examples/closed_loop.py                      # highway, shipped TNT weights
    python examples/closed_loop.py --scenario roundabout --seed 3 --out runs/roundabout.gif

The GIF shows the env's rendering, the ego's plan (blue) and the K forecasts of nearby vehicles
(orange, more opaque = more likely).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")  # no screen needed; "dummy" renders blank frames

from planner import Planner  # noqa: E402
from predictor import TNT  # noqa: E402
from tnt_plan.evaluate.closed_loop import SCENARIO_CONFIG, draw_frame, save_gif  # noqa: E402
from tnt_plan.highway import SCENARIOS, make_env  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="highway", choices=list(SCENARIOS))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="runs/closed_loop.gif")
    args = parser.parse_args()

    env = make_env(args.scenario, screen_width=900, screen_height=300, **SCENARIO_CONFIG[args.scenario])
    env.reset(seed=args.seed)
    planner = Planner(predictor=TNT())
    planner.reset()

    frames, speeds, solve_times, fallbacks = [], [], [], 0
    steps = int(round(env.unwrapped.config["duration"] * 10))
    started = time.perf_counter()
    for _ in range(steps):
        action = planner.act(env)  # records the scene, forecasts with TNT, solves one QP
        plan = planner.last_plan
        solve_times.append(plan.solve_time)
        fallbacks += plan.fallback
        frames.append(draw_frame(env, plan))
        _, _, terminated, truncated, _ = env.step(action)
        speeds.append(env.unwrapped.vehicle.speed)
        if terminated or truncated:
            break
    wall = time.perf_counter() - started
    ego = env.unwrapped.vehicle
    save_gif(frames, args.out)
    print(f"{args.scenario} seed {args.seed}: {len(speeds)} steps ({len(speeds) / 10:.1f} s simulated in {wall:.1f} s, frames included)")
    print(f"  collision: {ego.crashed}, on road: {ego.on_road}, mean speed {np.mean(speeds):.1f} m/s")
    print(f"  planning time (prediction excluded) median {1000 * np.median(solve_times):.1f} ms, fallbacks {fallbacks}")
    print(f"  video: {args.out}")


if __name__ == "__main__":
    main()
