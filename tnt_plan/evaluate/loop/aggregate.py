"""Many episodes' results in one: rates, means and the pooled figures of a drive report's ``aggregate``.

Rates a report extended across a change of the episode record cannot give for every episode are None (the figure
did not exist when some of them were driven), never a rate over the episodes that have it.
"""

from __future__ import annotations

import numpy as np

from tnt_plan.highway import DT


def _summed(counts) -> dict[str, int]:
    """Counts per key over several {key: count} dicts."""
    total: dict[str, int] = {}
    for entry in counts:
        for key, count in entry.items():
            total[key] = total.get(key, 0) + count
    return total


def _arrivals(results: list[dict]) -> dict:
    """The arrival rate and the mean and median time to arrive of the episodes that arrived; None where the scenario
    has no goal or an episode predates the figures (a report extended after the change)."""
    if not all("arrived" in r for r in results) or all(r["arrived"] is None for r in results):
        return {"arrival_rate": None, "time_to_arrive_mean": None, "time_to_arrive_median": None}
    times = [r["time_to_arrive"] for r in results if r["arrived"]]
    return {
        "arrival_rate": float(np.mean([bool(r["arrived"]) for r in results])),
        "time_to_arrive_mean": float(np.mean(times)) if times else None,
        "time_to_arrive_median": float(np.median(times)) if times else None,
    }


def _ttc_figures(results: list[dict]) -> dict:
    """The smallest episode's ``min_ttc`` (None: no projected collision within the horizon in any), and the share of
    episodes with a TTC under ``TTC_BOUND`` at some step and of all their steps pooled (each episode's recorded states:
    its start and after every step); all None if an episode predates the bounded TTC."""
    if not all("ttc_below_bound_step_share" in r for r in results):
        return {"min_ttc": None, "ttc_below_bound_episode_rate": None, "ttc_below_bound_step_rate": None}
    shares = np.array([r["ttc_below_bound_step_share"] for r in results], dtype=float)
    frames = np.array([r["steps"] + 1 for r in results], dtype=float)
    finite = [r["min_ttc"] for r in results if r.get("min_ttc") is not None]
    return {"min_ttc": float(np.min(finite)) if finite else None, "ttc_below_bound_episode_rate": float(np.mean(shares > 0)),
            "ttc_below_bound_step_rate": float(shares @ frames / frames.sum())}  # fmt: skip


def _forced_brake_figures(results: list[dict]) -> dict:
    """The share of episodes in which the ego forced another vehicle to brake hard at least once, and the forced brakes
    per minute driven, pooled (all episodes' brakes over all their recorded time); None if an episode predates them."""
    if not all("forced_brakes" in r for r in results):
        return {"forced_brake_episode_rate": None, "forced_brakes_per_minute": None}
    minutes = sum(r["steps"] for r in results) * DT / 60.0
    return {"forced_brake_episode_rate": float(np.mean([r["forced_brakes"] > 0 for r in results])),
            "forced_brakes_per_minute": sum(r["forced_brakes"] for r in results) / minutes if minutes > 0 else None}  # fmt: skip


def aggregate(results: list[dict]) -> dict:
    """Rates and means over episodes; planner time median/p99 over the episodes' medians/p99s. ``min_ttc`` is the
    smallest episode's (None: no projected collision within the horizon in any), the TTC rates are those under the bound."""
    if not results:
        raise ValueError("no episode results to aggregate")

    def mean(key):
        values = [r[key] for r in results if r.get(key) is not None and np.isfinite(r[key])]
        return float(np.mean(values)) if values else None

    def minimum(key):
        values = [r[key] for r in results if r.get(key) is not None]
        return float(np.min(values)) if values else None

    ade = [r["prediction"]["min_ade"] for r in results if r.get("prediction") and r["prediction"]["min_ade"] is not None]
    fde = [r["prediction"]["min_fde"] for r in results if r.get("prediction") and r["prediction"]["min_fde"] is not None]
    def known(key):  # timings may be unknown (None or absent) for episodes whose timings file was lost
        return [r[key] for r in results if r.get(key) is not None]

    times, p99, solve, solve_p99 = (known(k) for k in ("planner_time_median", "planner_time_p99", "plan_time_median", "plan_time_p99"))

    def rate(key, value=None):  # None if an episode predates the key (a report extended after the change)
        if not all(key in r for r in results):
            return None
        return float(np.mean([bool(value(r) if value else r[key]) for r in results]))

    return {
        "episodes": len(results),
        "collision_rate": float(np.mean([r["collision"] for r in results])),
        "at_fault_collision_rate": rate("collision_at_fault"),
        "not_at_fault_collision_rate": rate("collision_at_fault", lambda r: r["collision"] and not r["collision_at_fault"]),
        "background_collision_rate": rate("background_collision"),
        "off_road_rate": float(np.mean([r["off_road"] for r in results])),
        "completion_rate": float(np.mean([r["completed"] for r in results])),
        **_arrivals(results),
        "mean_speed": mean("mean_speed"),
        "mean_distance": mean("distance"),
        "mean_rms_jerk": mean("rms_jerk"),
        "max_lateral_acceleration": mean("max_lateral_acceleration"),
        **_ttc_figures(results),
        "min_gap": minimum("min_gap"),
        **_forced_brake_figures(results),
        "planner_time_median": float(np.median(times)) if times else None,
        "planner_time_p99": float(np.max(p99)) if p99 else None,
        "plan_time_median": float(np.median(solve)) if solve else None,
        "plan_time_p99": float(np.max(solve_p99)) if solve_p99 else None,
        "tree_steps": int(sum(r.get("tree_steps", 0) for r in results)),
        "fallbacks": int(sum(r["fallbacks"] for r in results)),
        "fallback_reasons": _summed(r.get("fallback_reasons", {}) for r in results),
        "prediction_faults": _summed(r.get("prediction_faults", {}) for r in results),
        "fault_counts": _summed(r.get("fault_counts", {}) for r in results),
        "real_time_factor": mean("real_time_factor"),
        "prediction_min_ade": float(np.mean(ade)) if ade else None,
        "prediction_min_fde": float(np.mean(fde)) if fde else None,
    }
