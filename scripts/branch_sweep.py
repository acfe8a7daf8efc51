"""Live-view minFDE_K, MR@2m and ECE of TNT's stage-3 selection: plain NMS and branch coverage at several masses.

    python scripts/branch_sweep.py --weights predictor/weights/tnt_highway_path.pt --seed 1 \\
        --json docs/results/branch_sweep_val.json

For choosing ``TNTConfig.branch_mass`` on the validation seeds (seed 1, the validation split's traffic);
never run it on the test seeds to choose anything. Every variant forecasts the same agents of the same
scenes (``live_forecasts``), so the differences are the selection's alone.
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np

from predictor.metrics import calibration_summary, prediction_metrics
from predictor.tnt import TNT
from tnt_plan.forecast import ConstantVelocity
from tnt_plan.evaluate.prediction.open_loop import forecast_calibration, live_forecasts
from tnt_plan.io import write_json

MASSES = (0.02, 0.05, 0.1, 0.2)
# The validation split's traffic (the Makefile's seed-1 generate lines): episodes and ranges per scenario.
VALIDATION = {
    "roundabout": (15, None),
    "intersection": (8, None),
    "merge": (15, None),
    "exit": (5, {"lanes_count": [2, 3], "vehicles_density": [1.0, 1.6]}),
}


def variants(weights: str, masses) -> dict:
    """{name: TNT}: plain NMS, then branch coverage at each mass, the same network."""
    out = {}
    for name, config in [("nms", {"selection": "nms"})] + [(f"branch {m:g}", {"selection": "branch", "branch_mass": m}) for m in masses]:
        model = TNT.load(weights)
        model.config = replace(model.config, **config)
        out[name] = model
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--weights", required=True)
    parser.add_argument("--seed", type=int, default=1, help="traffic seed (1: the validation split's)")
    parser.add_argument("--scenarios", nargs="+", default=list(VALIDATION), choices=list(VALIDATION))
    parser.add_argument("--masses", nargs="+", type=float, default=list(MASSES))
    parser.add_argument("--json")
    args = parser.parse_args()
    result = {"weights": args.weights, "seed": args.seed, "scenarios": {}}
    for scenario in args.scenarios:
        episodes, ranges = VALIDATION[scenario]
        predictors = {**variants(args.weights, args.masses), "cv": ConstantVelocity()}
        forecasts, truth = live_forecasts(predictors, scenario, episodes, args.seed, ranges)
        cv_fde = prediction_metrics(np.array([f.trajectories for f in forecasts.pop("cv")]), truth)["min_fde"]
        rows = {}
        for name, made in forecasts.items():
            m = prediction_metrics(np.array([f.trajectories for f in made]), truth)
            ece = calibration_summary(forecast_calibration(made, truth))["reliability"]["ece"]
            rows[name] = {"min_fde": m["min_fde"], "miss_rate": m["miss_rate"], "fde_over_cv": m["min_fde"] / cv_fde, "ece": ece}
            print(f"{scenario:<13} {name:<12} minFDE {m['min_fde']:.3f} ({m['min_fde'] / cv_fde:.3f}x CV)  MR {100 * m['miss_rate']:5.2f} %  ECE {ece:.3f}")
        result["scenarios"][scenario] = {"windows": len(truth), "episodes": episodes, "ranges": ranges, "rows": rows}
        if args.json:  # after every scenario, so a stopped sweep keeps what it measured
            write_json(args.json, result, indent=1)


if __name__ == "__main__":
    main()
