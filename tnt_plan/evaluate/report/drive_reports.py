"""Drive reports as text: the summary ``tnt-plan drive`` prints and the markdown table of ``tnt-plan drive-report``.

The reports themselves, and their timings files, are read and written by ``tnt_plan.evaluate.loop.reports``.
"""

from __future__ import annotations

from tnt_plan.evaluate.loop.metrics import BRAKE_THRESHOLD, CONFLICT_WINDOW, TTC_BOUND, TTC_HORIZON, TTC_TIME_STEP


def policy_label(report: dict) -> str:
    """The policy column of ``drive-report`` and the scoreboard's legend: "IDM ego" or "MPC + <predictor>"."""
    return "IDM ego" if report["policy"] == "idm" else f"MPC + {report['predictor']}"


# The aggregate's figures as a summary prints them: (unit, scale from the report's SI value). The three timings
# are apart: planner_time is Driver.act (prediction, then plan), plan_time is Planner.plan without prediction
# (Plan.solve_time, lane choice to QP), and the QP solver alone is Plan.qp_time (not aggregated).
SUMMARY_UNITS = {
    "collision_rate": ("%", 100.0), "at_fault_collision_rate": ("%", 100.0), "not_at_fault_collision_rate": ("%", 100.0),
    "background_collision_rate": ("%", 100.0), "off_road_rate": ("%", 100.0), "completion_rate": ("%", 100.0),
    "arrival_rate": ("%", 100.0), "time_to_arrive_mean": ("s, of the episodes that arrived", 1.0),
    "time_to_arrive_median": ("s, of the episodes that arrived", 1.0),
    "mean_speed": ("m/s", 1.0), "mean_distance": ("m", 1.0), "mean_rms_jerk": ("m/s^3", 1.0), "max_lateral_acceleration": ("m/s^2", 1.0),
    "min_ttc": ("s, within nuPlan's 3 s horizon", 1.0), "ttc_below_bound_episode_rate": ("%", 100.0), "ttc_below_bound_step_rate": ("%", 100.0),
    "min_gap": ("m", 1.0), "forced_brake_episode_rate": ("%", 100.0), "forced_brakes_per_minute": ("per minute driven", 1.0),
    "planner_time_median": ("ms, Driver.act: prediction + plan", 1000.0), "planner_time_p99": ("ms, Driver.act", 1000.0),
    "plan_time_median": ("ms, plan without prediction", 1000.0), "plan_time_p99": ("ms, plan without prediction", 1000.0),
    "real_time_factor": ("x real time", 1.0), "prediction_min_ade": ("m", 1.0), "prediction_min_fde": ("m", 1.0),
}  # fmt: skip


def format_summary(aggregate: dict) -> str:
    """One line per aggregate figure, with its unit (SUMMARY_UNITS); counts and tallies as they are."""
    lines = []
    for key, value in aggregate.items():
        unit, scale = SUMMARY_UNITS.get(key, ("", 1.0))
        if value is None or isinstance(value, (bool, int, dict)) or not unit:
            shown = "-" if value is None else (f"{value:.4g}" if isinstance(value, float) else value)
        else:
            shown = f"{scale * value:.4g} {unit}" if unit != "%" else f"{scale * value:.1f} %"
        lines.append(f"  {key:<28} {shown}")
    return "\n".join(lines)


TABLE_HEADER = (
    "| scenario | policy | episodes | collisions: at fault / all | background crashes | off-road | completed | arrived (median time) | "
    f"mean speed (m/s) | distance (m) | RMS jerk (m/s^3) | max lat. acc. (m/s^2) | TTC < {TTC_BOUND:g} s: episodes / steps | min gap (m) | "
    "forced brakes: episodes / per min | `Driver.act` median (ms) | "
    "`Driver.act` p99 (ms) | fallbacks | x real time | minADE / minFDE (m) |"
)


def table_notes(scenarios) -> list[str]:
    """What the table's completed, arrived, TTC and forced-brake columns mean, for ``scenarios`` (``goals.GOALS``)."""
    from tnt_plan.evaluate.loop.goals import GOALS, completed_means
    scenarios = [s for s in dict.fromkeys(scenarios) if s in GOALS]
    by_meaning: dict[str, list[str]] = {}
    for scenario in scenarios:
        by_meaning.setdefault(completed_means(scenario), []).append(scenario)
    notes = ["completed: " + "; ".join(f"{', '.join(names)}: {meaning}" for meaning, names in by_meaning.items())]
    arrivals = [f"{s}: {GOALS[s].arrived}" for s in scenarios if GOALS[s] is not None]
    without = [s for s in scenarios if GOALS[s] is None]
    notes.append("arrived: " + "; ".join(arrivals + ([f"{', '.join(without)}: no goal (-)"] if without else [])))
    notes.append(f"TTC: nuPlan's time_to_collision_within_bound: the ego and every vehicle not behind it carried on at constant velocity, "
                 f"tested every {TTC_TIME_STEP:g} s up to {TTC_HORIZON:g} s; the episodes with a step under {TTC_BOUND:g} s / the steps under it")  # fmt: skip
    notes.append(f"forced brakes: another car braking harder than {BRAKE_THRESHOLD:g} m/s^2 (over 0.5 s) within {CONFLICT_WINDOW:g} s of a "
                 f"conflict with the ego (its TTC into the ego under {TTC_BOUND:g} s, the ego its IDM leader within its desired gap, or "
                 "it yielding to the ego), each braking run once; the episodes with one / all of them per minute driven")  # fmt: skip
    notes.append("n/a: a report from before the figure was recorded")
    return notes


def format_table(reports: list[dict]) -> str:
    """The markdown table of drive reports, one row each (``tnt-plan drive-report``), under notes on what completed,
    arrived and the TTC mean (``table_notes``). The timing columns are ``Driver.act``'s: prediction and plan together
    (``planner_time_*``)."""

    def ms(value):
        return "-" if value is None else f"{1000 * value:.1f}"

    def num(value, digits=2):
        return "-" if value is None else f"{value:.{digits}f}"

    rows = [*table_notes(r["scenario"] for r in reports), "", TABLE_HEADER, "|" + "---|" * 20]
    for report in reports:
        a = report["aggregate"]
        label = policy_label(report)

        def percent(key, digits=0):  # a report from before the figure existed lacks the key: n/a
            return "n/a" if a.get(key) is None else f"{100 * a[key]:.{digits}f} %"

        if "arrival_rate" not in a:
            arrived = "n/a"
        elif a["arrival_rate"] is None:
            arrived = "-"  # no goal
        else:
            median = a.get("time_to_arrive_median")
            arrived = percent("arrival_rate") + ("" if median is None else f" ({median:.1f} s)")
        completion = f"{100 * a['completion_rate']:.0f} %"
        if "arrival_rate" not in a and report["scenario"] != "highway":  # an older report counted timed-out episodes
            completion += " (older rule)"
        ttc = f"{percent('ttc_below_bound_episode_rate')} / {percent('ttc_below_bound_step_rate', 1)}"
        ttc = "n/a" if a.get("ttc_below_bound_episode_rate") is None else ttc
        forced = "n/a" if a.get("forced_brake_episode_rate") is None else f"{percent('forced_brake_episode_rate')} / {num(a.get('forced_brakes_per_minute'))}"
        rows.append(
            f"| {report['scenario']} | {label} | {a['episodes']} | {percent('at_fault_collision_rate')} / {100 * a['collision_rate']:.0f} % |"
            f" {percent('background_collision_rate')} | {100 * a['off_road_rate']:.0f} % |"
            f" {completion} | {arrived} | {num(a['mean_speed'], 1)} | {num(a['mean_distance'], 0)} | {num(a['mean_rms_jerk'])} |"
            f" {num(a['max_lateral_acceleration'])} | {ttc} | {num(a['min_gap'], 1)} | {forced} | {ms(a['planner_time_median'])} |"
            f" {ms(a['planner_time_p99'])} | {a['fallbacks']} | {num(a['real_time_factor'], 1)} | {num(a['prediction_min_ade'])} / {num(a['prediction_min_fde'])} |"
        )
    return "\n".join(rows)
