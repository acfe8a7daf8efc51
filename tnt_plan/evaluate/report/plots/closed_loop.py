"""The closed loop's figures, from ``tnt-plan drive --json`` reports: the scoreboard (rates and speed per scenario and
policy), the planner's time per step, and the degradation curves of a fault sweep (collisions against each fault)."""

from __future__ import annotations

import textwrap
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

import numpy as np
from matplotlib.legend_handler import HandlerTuple
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from matplotlib.ticker import PercentFormatter

from tnt_plan.evaluate.loop.metrics import wilson_interval
from tnt_plan.evaluate.report.drive_reports import policy_label
from tnt_plan.evaluate.report.plots.inputs import number, require
from tnt_plan.evaluate.report.plots.style import (
    POLICY_ORDER, PREDICTOR_ORDER, boxes, budget_line, caption, colors, grouped_bars, log_ms_axis, new_figure, ordered, save_figure, slots,
)  # fmt: skip

PLANNER_BUDGET_MS = 100.0  # one plan per 0.1 s control step keeps the 10 Hz loop real time
SCOREBOARD_KEYS = ("scenario", "policy", "predictor", "aggregate")
AGGREGATE_KEYS = ("episodes", "collision_rate", "off_road_rate", "completion_rate", "mean_speed")
# An episode's p99 tick, drawn the same in the axes and in the legend's swatch.
P99_TICK = {"marker": "_", "markersize": 7, "markeredgewidth": 1.4, "alpha": 0.5, "linestyle": "none"}
# Degradation curves: line, marker, fill per predictor, told apart in grey too.
PREDICTOR_STYLES = {"tnt": ("-", "o", "full"), "cv": ("--", "s", "none")}
OTHER_STYLE = (":", "^", "full")  # any other predictor


def _name(report: dict, index: int) -> str:
    return f"report {index} ({report.get('scenario', '?')}, {report.get('policy', '?')}, {report.get('predictor', '?')})"


def _index_reports(reports: list[dict]) -> dict[tuple[str, str], dict]:
    """Validate drive reports and key them by (scenario, policy label); two reports for one cell is an error."""
    if not isinstance(reports, (list, tuple)) or not reports:
        raise ValueError("no drive reports given")
    cells: dict[tuple[str, str], dict] = {}
    for index, report in enumerate(reports):
        require(report, SCOREBOARD_KEYS, f"report {index}")
        aggregate = report["aggregate"]
        require(aggregate, AGGREGATE_KEYS, f"the aggregate of {_name(report, index)}")
        for field in AGGREGATE_KEYS:
            # mean_speed is None for a report of zero-length episodes; the rates and counts always exist.
            number(aggregate[field], f"{field} of {_name(report, index)}", optional=field == "mean_speed")
        # Absent or None in reports driven before collisions were classified (drawn as "?"), or before arrival was (issue 40).
        number(aggregate.get("at_fault_collision_rate"), f"at_fault_collision_rate of {_name(report, index)}", optional=True)
        number(aggregate.get("arrival_rate"), f"arrival_rate of {_name(report, index)}", optional=True)
        key = (str(report["scenario"]), policy_label(report))
        if key in cells:
            raise ValueError(f"two reports for scenario {key[0]!r} and policy {key[1]!r}")
        cells[key] = report
    return cells


def _episodes(n: int) -> str:
    return f"{n} episode{'' if n == 1 else 's'}"


def _episode_note(cells: dict[tuple[str, str], dict]) -> str:
    """"50 episodes per bar", naming the cells that ran another number of episodes."""
    counts = {key: int(r["aggregate"]["episodes"]) for key, r in cells.items()}
    usual = Counter(counts.values()).most_common(1)[0][0]
    others = [f"{scenario} / {policy}: {n}" for (scenario, policy), n in counts.items() if n != usual]
    return f"{_episodes(usual)} per bar" + (f" ({'; '.join(others)})" if others else "")


def _machines(reports: Iterable[dict]) -> str:
    machines = list(dict.fromkeys(str(r["machine"]) for r in reports if r.get("machine")))
    return "; ".join(machines) if machines else "machine not recorded"


def _at_fault_part(axes, groups: Sequence[str], series: Sequence[str], value: Callable, total: Callable, error: Callable) -> bool:
    """Hatch the at-fault part of each collision bar that ``grouped_bars`` drew; a "?" above the
    whisker of a non-zero bar whose report has no at-fault rate (driven before the split). True if any "?"."""
    unknown = False
    width = 0.8 / len(series)
    for i, name in enumerate(series):
        for x, group in zip(slots(len(groups), len(series), i), groups):
            if not total(group, name):  # no bar, or no collision to split
                continue
            part = value(group, name)
            if part is None:
                unknown = True
                axes.annotate("?", (x, error(group, name)[1]), xytext=(0, 1), textcoords="offset points", ha="center", va="bottom",
                              fontsize=8, color="0.3", zorder=4)  # fmt: skip
            elif part > 0:
                axes.bar(x, part, width * 0.92, fill=False, hatch="////", edgecolor="white", linewidth=0, zorder=2.5)
    return unknown


def scoreboard_figure(reports: list[dict], path: str | Path) -> Path:
    """The closed-loop scoreboard: collision (the ego at fault hatched), off-road and completion rate and mean speed,
    per scenario and policy.

    :param reports: the JSON reports written by ``tnt-plan drive --json``, one per scenario and policy
    :param path: the figure to write (``style.FORMATS``)
    :return: ``path``
    """
    cells = _index_reports(reports)
    scenarios = list(dict.fromkeys(s for s, _ in cells))
    policies = ordered((p for _, p in cells), POLICY_ORDER)
    palette = colors(policies)
    figure, axes = new_figure(2, 2, (11, 7), sharex=True)

    def rate(key: str) -> Callable:
        return lambda s, p: None if (s, p) not in cells else cells[s, p]["aggregate"][key]

    def at_fault(s: str, p: str) -> float | None:
        return cells[s, p]["aggregate"].get("at_fault_collision_rate")

    def interval(key: str) -> Callable:
        return lambda s, p: wilson_interval(cells[s, p]["aggregate"][key], int(cells[s, p]["aggregate"]["episodes"]))

    panels = [
        ("collision_rate", "collision rate", True),
        ("off_road_rate", "off-road rate", True),
        ("completion_rate", "completion rate", True),
        ("mean_speed", "mean speed (m/s)", False),
    ]
    for ax, (key, label, is_rate) in zip(axes.flat, panels):
        grouped_bars(ax, scenarios, policies, rate(key), palette, error=interval(key) if is_rate else None)
        if key == "collision_rate":
            unknown = _at_fault_part(ax, scenarios, policies, at_fault, rate(key), interval(key))
        ax.set_ylabel(label)
        if is_rate:
            # Room for the whiskers, but never above 100 %: rare events keep a readable scale.
            ax.set_ylim(0, min(1.04, ax.get_ylim()[1] * 1.05))
            ax.yaxis.set_major_formatter(PercentFormatter(1.0, decimals=0))
        ax.set_title(label.split(" (")[0], loc="left", fontsize=10)
    # Above the panel, where it never covers a bar (as the machine caption does).
    caption(axes[0, 0], "whole bar: all collisions; hatched: the ego at fault (docs/collisions.md)"
            + ("\n?: a report from before collisions were classified" if unknown else ""))  # fmt: skip
    caption(axes[0, 1], _machines(cells.values()))

    # What completed means (goals.GOALS); a report from before arrival was recorded, of a scenario with a goal,
    # counted an episode that timed out before arriving. Imported here: the goals import highway-env, and pyplot with it.
    from tnt_plan.evaluate.loop.goals import GOALS

    def before_arrival(scenario: str, policy: str) -> bool:
        return (scenario, policy) in cells and GOALS.get(scenario) is not None and "arrival_rate" not in cells[scenario, policy]["aggregate"]

    old = any(before_arrival(s, p) for s, p in cells)
    caption(axes[1, 0], "arrived, where the scenario has a goal; else ran to the time limit"
            + ("\n*: a report from before arrival (timed-out episodes counted)" if old else ""))  # fmt: skip
    for i, policy in enumerate(policies):
        for x, scenario in zip(slots(len(scenarios), len(policies), i), scenarios):
            if before_arrival(scenario, policy):
                axes[1, 0].annotate("*", (x, 0), xytext=(0, 1), textcoords="offset points", ha="center", va="bottom", fontsize=8, color="0.3")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    # Below the panels: a legend above them would fight the title for the same strip.
    figure.legend(handles, labels, loc="outside lower center", ncols=len(policies), frameon=False)
    # Wrapped: with several cells of other episode counts the note outgrows one line of the figure.
    title = textwrap.fill(f"Closed loop, {_episode_note(cells)}; whiskers: 95 % Wilson interval of a rate", width=130)
    figure.suptitle(title, fontsize=11)
    return save_figure(figure, path)


def _planner_times(reports: list[dict]) -> dict[tuple[str, str], tuple[list[float], list[float]]]:
    """{(scenario, predictor): (per-episode medians, per-episode p99s) in ms} of the MPC reports."""
    _index_reports(reports)
    runs = {}
    for index, report in enumerate(reports):
        if report["policy"] == "idm":
            continue
        episodes = report.get("episodes")
        if not isinstance(episodes, list):
            raise ValueError(f"{_name(report, index)} has no per-episode list (was it written by drive --json?)")
        medians, p99 = [], []
        for count, episode in enumerate(episodes):
            what = f"episode {count} of {_name(report, index)}"
            require(episode, ("planner_time_median", "planner_time_p99"), what)
            for key, column in (("planner_time_median", medians), ("planner_time_p99", p99)):
                seconds = number(episode[key], f"{key} of {what}", optional=True, positive=True)
                if seconds is not None:  # None: an episode that ended before the first plan
                    column.append(1000 * seconds)
        if medians:
            runs[str(report["scenario"]), str(report["predictor"])] = (medians, p99)
    if not runs:
        raise ValueError("no report has planner times (only IDM-ego reports, or episodes without a plan)")
    return runs


def planner_time_figure(reports: list[dict], path: str | Path) -> Path:
    """The MPC's time per step (``Driver.act``: prediction and planning): per scenario and predictor, the per-episode medians and p99s.

    :param reports: ``tnt-plan drive --json`` reports; those without planner times (the IDM ego) are skipped
    :param path: the figure to write (``style.FORMATS``)
    :return: ``path``
    """
    runs = _planner_times(reports)
    scenarios = list(dict.fromkeys(s for s, _ in runs))
    predictors = ordered((p for _, p in runs), PREDICTOR_ORDER)
    palette = colors(predictors)
    figure, axes = new_figure(1, 1, (11, 4.8))
    ax = axes[0, 0]
    width = 0.8 / len(predictors)
    handles, labels = [], []
    for i, predictor in enumerate(predictors):
        keys = [(s, predictor) for s in scenarios if (s, predictor) in runs]
        x = [slots(len(scenarios), len(predictors), i)[scenarios.index(s)] for s, _ in keys]
        boxes(ax, x, [runs[k][0] for k in keys], [palette[predictor]] * len(keys), width * 0.7)
        for slot, key in zip(x, keys):
            p99 = runs[key][1]
            ax.plot(np.full(len(p99), slot), p99, color=palette[predictor], zorder=2, **P99_TICK)
        handles.append(Patch(facecolor=palette[predictor], edgecolor=palette[predictor], alpha=0.35))  # as its boxes
        labels.append(f"MPC + {predictor}")
    # The ticks' swatch: one tick per predictor in its colour, as the axes draw them.
    handles.append(tuple(Line2D([], [], color=palette[p], **P99_TICK) for p in predictors))
    labels.append("per-episode p99")
    budget_line(ax, PLANNER_BUDGET_MS, f"{PLANNER_BUDGET_MS:g} ms budget (10 Hz)")
    handles.append(ax.get_lines()[-1])
    labels.append(f"{PLANNER_BUDGET_MS:g} ms budget (10 Hz)")
    log_ms_axis(ax)
    ax.set_xticks(np.arange(len(scenarios)), scenarios)
    ax.set_xlim(-0.5, len(scenarios) - 0.5)
    ax.set_ylabel("time per step, prediction included (ms)")
    # Long handles: the p99 swatch's ticks sit side by side, each as wide as in the axes.
    figure.legend(handles, labels, loc="outside lower center", ncols=len(predictors) + 2, frameon=False, fontsize=9, handlelength=4,
                  handler_map={tuple: HandlerTuple(ndivide=None, pad=0.3)})  # fmt: skip
    figure.suptitle(
        "Driver.act() per step (prediction + plan): per-episode median (box 25–75 %, whiskers 5–95 %, dots: episodes), per-episode p99 (ticks)",
        fontsize=10,
    )  # fmt: skip
    caption(ax, _machines(reports))
    return save_figure(figure, path)


def degradation_figure(reports: Sequence[dict], path: str | Path) -> Path:
    """Collision rate against each fault axis of a fault sweep (``loop.degradation.CURVES``): a panel per curve, a line
    per scenario (colour) and predictor (line and marker), each point with its 95 % Wilson interval. The series of a
    panel are set a little apart along x, so that lines at the same rate (several at 0 %) do not hide one another.
    Three panels a row and the legend in the last slot: it reads at a README column's ~800 px."""
    from tnt_plan.evaluate.loop.degradation import CURVES, cells_of  # here: the sweep's runner imports highway-env, and pyplot with it

    cells = cells_of(reports)
    rows = sorted({(s, p) for s, p, _ in cells}, key=lambda r: (r[0], r[1]))
    scenarios = sorted({s for s, _ in rows})
    predictors = sorted({p for _, p in rows}, key=lambda p: (p not in PREDICTOR_STYLES, p))
    columns = 3
    grid = -(-(len(CURVES) + 1) // columns)  # rows of panels, the legend's slot included
    figure, axes = new_figure(grid, columns, (10, 3.3 * grid + 0.5), sharey=True)
    panels = list(axes.flat)
    for panel, (title, (xs, names)) in zip(panels, CURVES.items()):
        for k, (scenario, predictor) in enumerate(rows):
            points = [(i, cells[(scenario, predictor, n)]) for i, n in enumerate(names) if (scenario, predictor, n) in cells]
            if len(points) < 2:
                continue
            dodge = (k - (len(rows) - 1) / 2) * 0.06
            x = [i + dodge for i, _ in points]
            rates = [a["collision_rate"] for _, a in points]
            low, high = zip(*(wilson_interval(a["collision_rate"], int(a["episodes"])) for _, a in points))
            line, marker, fill = PREDICTOR_STYLES.get(predictor, OTHER_STYLE)
            colour = f"C{scenarios.index(scenario)}"
            panel.errorbar(x, [100 * r for r in rates], yerr=[[100 * (r - lo) for r, lo in zip(rates, low)], [100 * (hi - r) for r, hi in zip(rates, high)]],
                           color=colour, linestyle=line, marker=marker, fillstyle=fill, markersize=6, capsize=2.5, elinewidth=0.9, linewidth=1.6)  # fmt: skip
        panel.set_title(title, fontsize=11)
        panel.set_xticks(range(len(xs)), [f"{x:g}" for x in xs])
        panel.set_xlim(-0.4, len(xs) - 0.6)
        panel.tick_params(labelsize=10)
        panel.grid(alpha=0.3)
    for row in axes:
        row[0].set_ylabel("collisions [% of episodes]", fontsize=10)
    legend_slot, *unused = panels[len(CURVES):]
    for ax in (legend_slot, *unused):
        ax.axis("off")
    colours = [Line2D([], [], color=f"C{i}", linewidth=6, label=s) for i, s in enumerate(scenarios)]
    styles = []
    for predictor in predictors:
        line, marker, fill = PREDICTOR_STYLES.get(predictor, OTHER_STYLE)
        styles.append(Line2D([], [], color="0.2", linestyle=line, marker=marker, fillstyle=fill, label=f"MPC + {predictor}"))
    legend_slot.legend(handles=colours + styles, loc="center", fontsize=10, handlelength=3.5, frameon=False)
    counts = sorted({int(a["episodes"]) for a in cells.values()})
    episodes = "/".join(map(str, counts)) + (" episode" if counts == [1] else " episodes")
    figure.suptitle(f"Collisions under faults: {episodes} a point, bars their 95 % Wilson interval", fontsize=11)
    return save_figure(figure, path)
