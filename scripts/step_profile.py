"""Where a closed-loop step's time goes, per scenario: record, predict, plan (lane choice, rows, QP), simulate.

    python scripts/step_profile.py --scenarios highway intersection roundabout --seeds 1000 1001 --json runs/step_profile.json
    python scripts/step_profile.py --set predict_every=2 ...     # a planner setting, as tnt-plan drive --set takes it

``Driver(Planner(TNT()))`` drives the scoreboard's traffic (``Scenario.closed_loop``). Each
part is timed by wrapping the method that does it, summed within a step; the table gives the median
over steps and the mean (the median of a part that runs only on some steps is 0). The parts:

- record: ``SceneRecorder.record`` and ``.scene`` (reading the env into a Scene);
- predict: the predictor's ``predict``;
- lane choice: ``LaneSelector.choose`` (the reference path, the speed allowance, the junction decision);
- linearisation + rows: ``Planner._linearisation_point`` (the shifted or tracked controls, their
  rollout and the collision rows);
- step data: ``step_data`` (Jacobians, references, bounds);
- QP: ``MpcQP.assemble`` and ``MpcQP.solve`` (of which the solver's own time is ``Plan.qp_time``);
- plan, other: the rest of ``Planner.plan`` (stacking the modes, validating forecasts, the rest);
- simulate: ``env.step``.

The real-time factor is simulated seconds over wall seconds (act + simulate).
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import os
import sys
import time
from pathlib import Path

import numpy as np
from speed_side_by_side import loop_config  # this folder: the scoreboard config in this tree or an older one

PARTS = ("record", "predict", "lane choice", "linearisation + rows", "step data", "QP assembly", "QP solve", "plan, other", "simulate")


def profile(scenario: str, seeds, steps: int, settings: tuple[str, ...] = ()) -> dict:
    """Time each part of ``Driver(Planner(TNT()))``'s steps on ``seeds`` of ``scenario`` (the parts: the module's docstring);
    ``settings``: ``PlannerConfig`` overrides, as ``tnt-plan drive --set`` takes them ("predict_every=2")."""
    from planner import Planner, PlannerConfig
    from predictor.tnt import TNT
    from tnt_plan.highway import Driver

    now: collections.Counter = collections.Counter()  # seconds per part within the current step
    model = TNT()
    with _timed_parts(type(model), now):
        driver = Driver(Planner(model, PlannerConfig().with_overrides(settings)) if settings else Planner(model))
        per_step, qp_time, wall, simulated = _drive(driver, scenario, seeds, steps, now)
    table = _part_table(per_step, qp_time)
    return {"steps": simulated, "seeds": list(seeds), "parts": table, "real_time_factor": simulated * 0.1 / wall}


@contextlib.contextmanager
def _timed_parts(predictor_type, now: collections.Counter):
    """While the block runs, each part's methods add their time to ``now[part]`` (the predictor's ``predict`` too);
    the originals are put back when it ends."""
    import planner.planner as planner_module
    from planner.lane_choice import LaneSelector
    from planner.qp import MpcQP
    from tnt_plan.highway.recorder import SceneRecorder

    patched = []

    def timed(owner, name: str, part: str) -> None:
        original = getattr(owner, name)
        patched.append((owner, name, original))

        def wrapper(*args, **kwargs):
            start = time.perf_counter()
            try:
                return original(*args, **kwargs)
            finally:
                now[part] += time.perf_counter() - start

        setattr(owner, name, wrapper)

    for owner, name, part in ((SceneRecorder, "record", "record"), (SceneRecorder, "reset", "record"), (SceneRecorder, "scene", "record"),
                              (predictor_type, "predict", "predict"), (LaneSelector, "choose", "lane choice"),
                              (planner_module.Planner, "_linearisation_point", "linearisation + rows"), (planner_module, "step_data", "step data"),
                              (MpcQP, "assemble", "QP assembly"), (MpcQP, "solve", "QP solve"), (planner_module.Planner, "plan", "plan")):  # fmt: skip
        timed(owner, name, part)
    try:
        yield
    finally:
        for owner, name, original in patched:
            setattr(owner, name, original)


def _drive(driver, scenario: str, seeds, steps: int, now: collections.Counter) -> tuple[list[dict], list[float], float, int]:
    """Drive each seed's episode for at most ``steps`` steps: each step's parts (``now``, with act, simulate and
    "plan, other" added), the solver's time per step, the wall seconds and the steps simulated."""
    from tnt_plan.highway import make_env

    per_step, qp_time, wall, simulated = [], [], 0.0, 0
    for seed in seeds:
        env = make_env(scenario, **loop_config(scenario))
        env.reset(seed=seed)
        driver.reset()
        for _ in range(steps):
            now.clear()
            start = time.perf_counter()
            action = driver.act(env)
            middle = time.perf_counter()
            _, _, done, truncated, _ = env.step(action)
            end = time.perf_counter()
            now["simulate"] = end - middle
            now["act"] = middle - start
            now["plan, other"] = now["plan"] - sum(now[p] for p in ("predict", "lane choice", "linearisation + rows", "step data", "QP assembly", "QP solve"))
            per_step.append(dict(now))
            qp_time.append(driver.last_plan.qp_time)
            wall += end - start
            simulated += 1
            if done or truncated:
                break
        env.close()
    return per_step, qp_time, wall, simulated


def _part_table(per_step: list[dict], qp_time: list[float]) -> dict:
    """Median and mean per part over the steps (ms; a part missing from a step counts 0), and of the solver's time."""
    table = {}
    for part in (*PARTS, "act"):
        values = 1000 * np.array([step.get(part, 0.0) for step in per_step])
        table[part] = {"median_ms": float(np.median(values)), "mean_ms": float(np.mean(values))}
    table["solver (Plan.qp_time)"] = {"median_ms": 1000 * float(np.median(qp_time)), "mean_ms": 1000 * float(np.mean(qp_time))}
    return table


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", nargs="+", default=["highway", "intersection", "roundabout"], help="scenarios to drive (default: %(default)s)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[1000, 1001], help="episode seeds (default: %(default)s)")
    parser.add_argument("--steps", type=int, default=150, help="steps per episode at most (default: %(default)s)")
    parser.add_argument("--set", action="append", default=[], metavar="PATH=VALUE", help="a planner setting, as drive --set takes it (repeatable)")
    parser.add_argument("--json", type=Path, help="also write the tables here")
    args = parser.parse_args(argv)
    os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")
    result = {"machine": f"{os.cpu_count()} cores", "load_average_before": list(os.getloadavg()), "settings": args.set}
    for scenario in args.scenarios:
        result[scenario] = profile(scenario, args.seeds, args.steps, tuple(args.set))
        print(f"{scenario} done ({result[scenario]['steps']} steps)", file=sys.stderr, flush=True)
    result["load_average_after"] = list(os.getloadavg())
    header = "| part | " + " | ".join(f"{s} median / mean [ms]" for s in args.scenarios) + " |"
    print(header)
    print("|" + "---|" * (len(args.scenarios) + 1))
    for part in (*PARTS, "solver (Plan.qp_time)", "act"):
        cells = " | ".join(f"{result[s]['parts'][part]['median_ms']:.2f} / {result[s]['parts'][part]['mean_ms']:.2f}" for s in args.scenarios)
        print(f"| {'Driver.act (all above but simulate)' if part == 'act' else part} | {cells} |")
    print("| real-time factor | " + " | ".join(f"{result[s]['real_time_factor']:.2f}x" for s in args.scenarios) + " |")
    if args.json:
        from tnt_plan.io import write_json

        write_json(args.json, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
