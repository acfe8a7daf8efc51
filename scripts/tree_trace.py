"""What the scenario tree changes, step by step: the tree planner drives, and one plan plans beside it on the same scenes.

    python scripts/tree_trace.py --seeds 0 60 --json runs/tree_trace.json

``Driver(Planner(TNT(), PlannerConfig(max_branches=B)))`` drives the scoreboard's traffic (``Scenario.closed_loop``)
of ``--scenario``; at every step a second planner with one plan (``max_branches=1``) plans on the same scene, with
the same forecasts and route, so it is one plan standing where the tree stands. Per step the trace keeps the
acceleration each applies, each one's junction decision, and the tree's size, shared prefix and branches. The
summary says how often the tree branched, how far its applied control was from one plan's, split by the junction
decision, and how often the two decided differently at the junction. The planner code is whatever ``planner``
imports (``PYTHONPATH=<a checkout>`` measures another commit).
"""

from __future__ import annotations

import argparse
import json
import os
from collections import Counter
from pathlib import Path

import numpy as np
from speed_side_by_side import loop_config  # this folder: the scoreboard's env config of a scenario


def trace(scenario: str, seeds, branches: int = 4, steps: int | None = None) -> list[dict]:
    """One row per step of each seed's episode (the module's docstring); the last row of an episode holds its ``end``."""
    os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")
    from planner import Planner, PlannerConfig
    from predictor import TNT
    from tnt_plan.evaluate.loop.goals import GOALS
    from tnt_plan.highway import Driver, make_env

    tnt, rows = TNT(), []
    for seed in seeds:
        driver = Driver(Planner(predictor=tnt, config=PlannerConfig(max_branches=branches)))
        one = Planner(predictor=tnt)
        env = make_env(scenario, **loop_config(scenario))
        env.reset(seed=seed)
        limit = int(round(env.unwrapped.config["duration"] * env.unwrapped.config["policy_frequency"]))
        goal, arrived = GOALS[scenario], False
        for step in range(limit if steps is None else min(steps, limit)):
            action = driver.act(env)
            plan = driver.last_plan
            shadow = one.plan(driver.recorder.scene(), forecasts=plan.forecasts, route=driver.route(env))
            row = {"seed": seed, "step": step, "speed": float(plan.trajectory[0, 3]), "a_tree": float(plan.controls[0, 0]),
                   "a_one": float(shadow.controls[0, 0]), "junction_tree": plan.junction, "junction_one": shadow.junction}  # fmt: skip
            if plan.tree is not None:
                tree = plan.tree
                row.update(branches=int(tree.count), shared_steps=int(tree.shared_steps), agents=[int(a) for a in tree.agents],
                           probability=[round(float(p), 4) for p in tree.probability])  # fmt: skip
            rows.append(row)
            _, _, terminated, truncated, _ = env.step(action)
            arrived = arrived or bool(goal is not None and goal.test(env))
            if terminated or truncated or env.unwrapped.vehicle.crashed:
                break
        rows[-1]["end"] = {"crashed": bool(env.unwrapped.vehicle.crashed), "arrived": arrived}
        env.close()
        print(f"seed {seed}: {step + 1} steps, {rows[-1]['end']}", flush=True)
    return rows


def summary(rows: list[dict]) -> dict:
    """How often the tree branched and what it changed against one plan (the module's docstring)."""
    if not rows:
        raise ValueError("no steps to summarise")
    ends = [r["end"] for r in rows if "end" in r]
    branched = [r for r in rows if "branches" in r]
    out = {"episodes": len(ends), "arrived": sum(e["arrived"] for e in ends), "crashed": sum(e["crashed"] for e in ends),
           "steps": len(rows), "tree_steps": len(branched),
           "junction_disagreements": sum(r["junction_tree"] != r["junction_one"] for r in rows),
           "shared_steps_median": float(np.median([r["shared_steps"] for r in branched])) if branched else None, "by_decision": {}}  # fmt: skip
    for decision in ("", "yield", "go"):
        here = [r for r in rows if r["junction_tree"] == decision]
        tree_here = [r for r in here if "branches" in r]
        gap = np.array([r["a_tree"] - r["a_one"] for r in tree_here])
        out["by_decision"][decision or "none"] = {
            "steps": len(here), "tree_steps": len(tree_here),
            "mean_gap": float(gap.mean()) if len(gap) else None,  # the tree's applied acceleration minus one plan's [m/s^2]
            "median_abs_gap": float(np.median(np.abs(gap))) if len(gap) else None,
            "share_over_0.5": float(np.mean(np.abs(gap) > 0.5)) if len(gap) else None,
        }  # fmt: skip
    out["branch_counts"] = dict(Counter(r["branches"] for r in branched))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="intersection")
    parser.add_argument("--seeds", nargs=2, type=int, default=(0, 60), metavar=("FIRST", "END"), help="seeds FIRST..END-1")
    parser.add_argument("--branches", type=int, default=4)
    parser.add_argument("--steps", type=int, default=None, help="at most this many steps an episode")
    parser.add_argument("--json", type=Path, default=None, help="the summary and the steps")
    args = parser.parse_args()
    rows = trace(args.scenario, range(*args.seeds), args.branches, args.steps)
    result = {"summary": summary(rows), "scenario": args.scenario, "seeds": list(args.seeds), "branches": args.branches}
    print(json.dumps(result["summary"], indent=1))
    if args.json is not None:
        from tnt_plan.io import write_json

        write_json(args.json, {**result, "steps": rows}, indent=None)


if __name__ == "__main__":
    main()
