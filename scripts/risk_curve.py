"""Arrival against collisions at the intersection, one point per junction risk budget (``JunctionSettings.risk``).

    for r in 0 0.1 0.2 0.3 0.5; do
        tnt-plan drive --scenario intersection --episodes 100 --seed 0 --set junction.risk=$r --workers 2 \\
            --json docs/results/junction/risk/risk_$r.json
    done
    python scripts/risk_curve.py docs/results/junction/risk/risk_*.json --out docs/figures/junction_risk.png

For choosing the default on development seeds (0-299); never on the scoreboard's. Each point is a drive report; its
bars are 95 % Wilson intervals over the report's episodes.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from tnt_plan.evaluate.loop.metrics import wilson_interval  # noqa: E402


def point(path: Path) -> dict:
    """The risk, the episodes and the collision and arrival rates of one drive report."""
    report = json.loads(path.read_text())
    episodes = report["episodes"]
    if not episodes:
        raise ValueError(f"{path}: a drive report without episodes")
    risk = report["planner_config"]["junction"]["risk"]
    n = len(episodes)
    return {"risk": risk, "n": n, "collisions": sum(e["collision"] for e in episodes) / n, "arrived": sum(e["arrived"] for e in episodes) / n,
            "speed": sum(e["mean_speed"] for e in episodes) / n, "scenario": report["scenario"], "seeds": (episodes[0]["seed"], episodes[-1]["seed"])}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("reports", nargs="+", type=Path)
    parser.add_argument("--out", type=Path, required=True, help="the figure (.png)")
    args = parser.parse_args()
    points = sorted((point(p) for p in args.reports), key=lambda p: p["risk"])
    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=120)
    for p in points:
        c, a = wilson_interval(p["collisions"], p["n"]), wilson_interval(p["arrived"], p["n"])
        ax.errorbar(100 * p["collisions"], 100 * p["arrived"], xerr=[[100 * (p["collisions"] - c[0])], [100 * (c[1] - p["collisions"])]],
                    yerr=[[100 * (p["arrived"] - a[0])], [100 * (a[1] - p["arrived"])]], fmt="o", color="tab:blue", ecolor="0.7", capsize=2)  # fmt: skip
        ax.annotate(f"risk {p['risk']:g}\n{p['speed']:.1f} m/s", (100 * p["collisions"], 100 * p["arrived"]), xytext=(6, -4),
                    textcoords="offset points", fontsize=8)  # fmt: skip
    ax.plot([100 * p["collisions"] for p in points], [100 * p["arrived"] for p in points], color="tab:blue", alpha=0.4)
    first = points[0]
    ax.set_xlabel("collisions (% of episodes)")
    ax.set_ylabel("arrived (% of episodes)")
    ax.set_title(f"TNT-MPC at the {first['scenario']}: the junction's risk budget\nseeds {first['seeds'][0]}-{first['seeds'][1]}, "
                 f"{first['n']} episodes a point, 95 % intervals", fontsize=10)  # fmt: skip
    ax.set_xlim(left=-1)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
