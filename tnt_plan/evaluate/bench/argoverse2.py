"""Domain-gap check: the shipped highway-env TNT on real Argoverse 2 scenarios, untuned, against constant velocity.

Every agent of a scenario with a full future is scored over the first 3 s (30 steps) of it, the
horizon the highway model was trained for; the focal agent is reported on its own as well.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from tqdm import tqdm

from predictor.metrics import prediction_metrics
from tnt_plan.datasets.argoverse2 import load_scenario, scenario_folders
from tnt_plan.forecast import ConstantVelocity


def av2_domain_gap(root: str | Path, model, progress: bool = True) -> dict:
    """minADE/minFDE at K = 1 and K of ``model`` and constant velocity, per scenario with futures."""
    horizon, k = model.config.future_steps, model.config.num_modes
    baseline = ConstantVelocity(horizon, model.config.dt)
    report = {"horizon_steps": horizon, "scenarios": {}}
    for folder in tqdm(scenario_folders(root), desc="av2 scenarios", unit="scenario", disable=not progress):
        scenario = load_scenario(folder)
        agents = sorted(scenario.futures)
        if not agents:
            report["scenarios"][scenario.scenario_id] = {"agents": 0, "note": "no ground-truth future (test split)"}
            continue
        forecasts = model.predict(scenario.scene, agents)
        cv = baseline.predict(scenario.scene, agents)
        truth = np.array([scenario.futures[a][:horizon] for a in agents])
        tnt_paths = np.array([forecasts[a].trajectories for a in agents])
        cv_paths = np.array([cv[a].trajectories for a in agents])
        focal = agents.index(scenario.focal_id) if scenario.focal_id in agents else None
        entry = {"agents": len(agents), "city": scenario.city}
        for name, paths, modes in (("tnt_k1", tnt_paths, 1), (f"tnt_k{k}", tnt_paths, k), ("cv", cv_paths, 1)):
            metrics = prediction_metrics(paths, truth, k=modes)
            entry[name] = {"min_ade": metrics["min_ade"], "min_fde": metrics["min_fde"]}
            if focal is not None:
                entry[name]["focal_ade"] = float(metrics["per_ade"][focal])
                entry[name]["focal_fde"] = float(metrics["per_fde"][focal])
        report["scenarios"][scenario.scenario_id] = entry
    return report


def format_av2(result: dict) -> str:
    """``av2_domain_gap``'s result as the lines ``tnt-plan bench av2`` prints."""
    lines = [f"Argoverse 2, first {result['horizon_steps']} future steps, all agents with a full future (focal agent in brackets)"]
    for sid, entry in result["scenarios"].items():
        if not entry["agents"]:
            lines.append(f"  {sid}: {entry['note']}")
            continue
        cells = "  ".join(
            f"{name} ADE {m['min_ade']:.2f} FDE {m['min_fde']:.2f} ({m.get('focal_fde', float('nan')):.2f})"
            for name, m in entry.items() if isinstance(m, dict)
        )  # fmt: skip
        lines.append(f"  {sid} [{entry['city']}, {entry['agents']} agents]: {cells}")
    return "\n".join(lines)
