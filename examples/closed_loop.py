"""Drive one highway-env episode with the TNT-MPC planner and write a video of it.

    python examples/closed_loop.py                      # highway, shipped TNT weights, runs/closed_loop.gif
    python examples/closed_loop.py --scenario roundabout --seed 3 --out runs/roundabout.mp4
    python examples/closed_loop.py --steps 30 --explain all --snapshot runs/last_frame.png

The video shows the env's rendering, the ego's plan (blue), the K forecasts of nearby vehicles
(orange, more opaque = more likely) and, for one vehicle (the nearest by default), TNT's stage-1
target candidates shaded by score, the M targets it kept and its K trajectories with their
probabilities. A heads-up line gives the time, ego speed, predictor, plan status and fallbacks.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import imageio.v3 as iio
import numpy as np

os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")  # no screen needed; "dummy" renders blank frames

from planner import Planner  # noqa: E402
from predictor import TNT  # noqa: E402
from tnt_plan.evaluate.closed_loop import SCENARIO_CONFIG  # noqa: E402
from tnt_plan.evaluate.video import VIDEO_FORMATS, check_explain, draw_frame, save_video, screen_config  # noqa: E402
from tnt_plan.highway import DT, SCENARIOS, Driver, make_env  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="highway", choices=list(SCENARIOS))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, help="stop after this many steps (default: the scenario's duration)")
    parser.add_argument("--out", type=Path, default=Path("runs/closed_loop.gif"), help="video file, .gif or .mp4")
    parser.add_argument("--explain", default="nearest", help="whose TNT targets to draw: nearest, all, none or an agent id")
    parser.add_argument("--snapshot", type=Path, help="also write the last frame here as a PNG")
    args = parser.parse_args()
    if args.out.suffix.lower() not in VIDEO_FORMATS:
        parser.error(f"--out must end in {' or '.join(VIDEO_FORMATS)}, got {args.out}")
    if args.steps is not None and args.steps < 1:
        parser.error(f"--steps must be >= 1, got {args.steps}")
    try:
        check_explain(args.explain)
    except ValueError as error:
        parser.error(str(error))

    env = make_env(args.scenario, **screen_config(args.scenario), **SCENARIO_CONFIG[args.scenario])
    env.reset(seed=args.seed)
    driver = Driver(Planner(predictor=TNT()))  # highway-env's side of the planner: env -> Scene, plan -> action

    frames, speeds, plan_times, fallbacks = [], [], [], 0
    steps = int(round(env.unwrapped.config["duration"] / DT))
    if args.steps is not None:
        steps = min(steps, args.steps)
    started = time.perf_counter()
    for _ in range(steps):
        action = driver.act(env)  # records the scene, forecasts with TNT, solves one QP
        plan = driver.last_plan
        plan_times.append(plan.solve_time)
        fallbacks += plan.fallback
        frames.append(draw_frame(env, plan, predictor="TNT", fallbacks=fallbacks, explain=args.explain))
        _, _, terminated, truncated, _ = env.step(action)
        speeds.append(env.unwrapped.vehicle.speed)
        if terminated or truncated:
            break
    wall = time.perf_counter() - started
    ego = env.unwrapped.vehicle
    save_video(frames, args.out)
    if args.snapshot:
        args.snapshot.parent.mkdir(parents=True, exist_ok=True)
        iio.imwrite(args.snapshot, frames[-1])
    print(f"{args.scenario} seed {args.seed}: {len(speeds)} steps ({len(speeds) * DT:.1f} s simulated in {wall:.1f} s, frames included)")
    print(f"  collision: {ego.crashed}, on road: {ego.on_road}, mean speed {np.mean(speeds):.1f} m/s")
    print(f"  planning time (prediction excluded) median {1000 * np.median(plan_times):.1f} ms, fallbacks {fallbacks}")
    print(f"  video: {args.out} ({len(frames)} frames of {frames[0].shape[1]} x {frames[0].shape[0]})")


if __name__ == "__main__":
    main()
