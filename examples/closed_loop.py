"""Drive one highway-env episode with the TNT-MPC planner and write a video of it.

    python examples/closed_loop.py                      # highway, shipped TNT weights, runs/closed_loop.gif
    python examples/closed_loop.py --scenario roundabout --seed 3 --out runs/roundabout.mp4
    python examples/closed_loop.py --steps 30 --explain all --snapshot runs/last_frame.png
    python examples/closed_loop.py --scenario intersection --seed 2 --max-branches 4 --explain none --out runs/tree.gif

The episode is ``tnt_plan.evaluate.loop.closed_loop.run_episode``, the loop ``tnt-plan drive`` runs:
each step, ``tnt_plan.highway.Driver(Planner(predictor=TNT())).act(env)`` records the scene,
forecasts with TNT and solves one QP. The video shows the env's rendering, the ego's plan
(blue), the K forecasts of nearby vehicles (orange, more opaque = more likely) and, for one
vehicle (the nearest by default), TNT's stage-1 target candidates shaded by score, the M targets it
kept and its K trajectories with their probabilities. A heads-up line gives the time, ego speed,
predictor, plan status and fallbacks. With ``--max-branches`` above 1 the planner is the scenario
tree (``planner.tree``): the shared prefix is drawn thick, each branch in its own colour with a dot
each second, its probability, and the modes it answers.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")  # no screen needed; "dummy" renders blank frames

from tnt_plan.evaluate.loop.closed_loop import EpisodeTask, run_episode  # noqa: E402
from tnt_plan.evaluate.report.episode_video import Video  # noqa: E402
from tnt_plan.evaluate.report.video import VIDEO_FORMATS, check_explain  # noqa: E402
from tnt_plan.highway import DT, SCENARIOS  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="highway", choices=list(SCENARIOS))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, help="stop after this many steps (default: the scenario's duration)")
    parser.add_argument("--out", type=Path, default=Path("runs/closed_loop.gif"), help="video file, .gif or .mp4")
    parser.add_argument("--explain", default="nearest", help="whose TNT targets to draw: nearest, all, none or an agent id")
    parser.add_argument("--snapshot", type=Path, help="also write the last frame here as a PNG")
    parser.add_argument("--max-branches", type=int, default=1, help="the MPC's scenario tree: at most this many branches (1: one plan)")
    args = parser.parse_args()
    if args.out.suffix.lower() not in VIDEO_FORMATS:
        parser.error(f"--out must end in {' or '.join(VIDEO_FORMATS)}, got {args.out}")
    if args.steps is not None and args.steps < 1:
        parser.error(f"--steps must be >= 1, got {args.steps}")
    if args.max_branches < 1:
        parser.error(f"--max-branches must be >= 1, got {args.max_branches}")
    try:
        check_explain(args.explain)
    except ValueError as error:
        parser.error(str(error))

    task = EpisodeTask(
        args.scenario, args.seed, policy="mpc", predictor="tnt", steps=args.steps, planner={"max_branches": args.max_branches},
        video=Video(str(args.out), explain=args.explain, snapshot=None if args.snapshot is None else str(args.snapshot)),
    )  # fmt: skip
    print(f"driving {args.scenario} seed {args.seed} with TNT-MPC; the video goes to {args.out}", flush=True)
    result = run_episode(task, progress=True)
    simulated = result["steps"] * DT
    print(f"{args.scenario} seed {args.seed}: {result['steps']} steps ({simulated:.1f} s simulated, {result['real_time_factor']:.1f}x real time, frames included)")
    print(f"  collision: {result['collision']}, off road: {result['off_road']}, mean speed {result['mean_speed']:.1f} m/s")
    print(f"  plan time (prediction included) median {1000 * result['planner_time_median']:.1f} ms, fallbacks {result['fallbacks']} {result['fallback_reasons'] or ''}")
    print(f"  video: {args.out}" + (f", last frame: {args.snapshot}" if args.snapshot else ""))


if __name__ == "__main__":
    try:
        main()
    except KeyboardInterrupt:  # one line, as tnt-plan says it (the video is written when the episode ends)
        print("\nclosed_loop.py: interrupted; no video written", file=sys.stderr)
        sys.exit(130)  # 128 + SIGINT, as a shell reports it
