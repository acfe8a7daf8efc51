"""Figures for the docs: the closed-loop scoreboard, planner and QP solve times, ``predict`` latency, learning curves,
the calibration of the mode probabilities.

Every figure is drawn on a ``matplotlib.figure.Figure`` with its own Agg canvas, so importing this module selects
no backend and touches no pyplot state; PNGs are written with :func:`tnt_plan.io.write_atomic`.
"""

from __future__ import annotations

import json
import math
import textwrap
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter, MaxNLocator, NullLocator, PercentFormatter

from tnt_plan.io import write_atomic
from tnt_plan.scene import DT

DPI = 150
PLANNER_BUDGET_MS = 100.0  # one plan per 0.1 s control step keeps the 10 Hz loop real time
PREDICT_BUDGET_MS = 10.0
# Known policies first, in the order a reader compares them: no prediction < cheap < learned < perfect.
POLICY_ORDER = ("IDM ego", "MPC + none", "MPC + cv", "MPC + tnt", "MPC + oracle")
PREDICTOR_ORDER = ("none", "cv", "tnt", "oracle")
KNOWN_COLORS = {"IDM ego": "0.6", "none": "C1", "cv": "C2", "tnt": "C0", "oracle": "C4"}
SERIES_LABELS = {
    "tnt": "TNT (ONNX Runtime, one thread: its default)",
    "tnt_torch": "TNT on torch, one thread",
    "tnt_torch_threads": "TNT on torch, torch's default threads",
    "constant_velocity": "constant velocity",
    "reference": "TNT, the paper's agent-centric encoder (one thread)",
}
REPORT_KEYS = ("scenario", "policy", "predictor", "aggregate")
AGGREGATE_KEYS = ("episodes", "collision_rate", "off_road_rate", "completion_rate", "mean_speed")
# Learning curves' legends go under the panels: curves fill the whole frame, whatever corner a legend took it would cover one.
_LEGEND_BELOW = {"loc": "upper center", "bbox_to_anchor": (0.5, -0.16), "frameon": False, "fontsize": 8}


# ---------------------------------------------------------------------------------------------------------------------
# shared helpers


def new_figure(rows: int, cols: int, size: tuple[float, float], **subplots) -> tuple[Figure, np.ndarray]:
    """A figure on its own Agg canvas and its axes as a 2-D array."""
    figure = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(figure)
    return figure, figure.subplots(rows, cols, squeeze=False, **subplots)


def save_figure(figure: Figure, path: str | Path, dpi: int = DPI) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(path, lambda handle: figure.savefig(handle, format="png", dpi=dpi))
    return path


def _colors(names: Sequence[str]) -> dict[str, str]:
    """A colour per policy or predictor name, the same in every figure ("MPC + tnt" and "tnt" agree)."""
    spare = iter(["C3", "C5", "C6", "C8", "C9", "C7"] * len(names))
    return {name: KNOWN_COLORS.get(name.removeprefix("MPC + ")) or next(spare) for name in names}


def _ordered(names: Iterable[str], order: Sequence[str]) -> list[str]:
    """Unique ``names``: those in ``order`` first, in that order, then the others as they came."""
    unique = list(dict.fromkeys(names))
    return [n for n in order if n in unique] + [n for n in unique if n not in order]


def _budget(axes, value_ms: float, label: str) -> None:
    axes.axhline(value_ms, color="0.25", linestyle="--", linewidth=1.2, label=label, zorder=1)


def _caption(axes, text: str) -> None:
    """Small grey provenance (machine, sample sizes) above the axes' right end, where it never meets the data."""
    axes.set_title(text, loc="right", fontsize=7, color="0.4")


def _log_ms_axis(axes) -> None:
    """A log time axis labelled in plain numbers (0.1, 1, 10 ms) rather than powers of ten."""
    axes.set_yscale("log")
    axes.yaxis.set_major_formatter(FuncFormatter(lambda value, _: f"{value:g}"))
    axes.grid(axis="y", which="major", alpha=0.3)


def _grouped_bars(axes, groups: Sequence[str], series: Sequence[str], value: Callable, colors: dict, error=None) -> None:
    """One cluster of bars per group, one bar per series; a missing value leaves a gap.

    :param value: ``value(group, series)`` -> a number, or None where there is no data
    :param error: optional ``error(group, series)`` -> (low, high) whiskers around the value, or None
    """
    width = 0.8 / len(series)
    for i, name in enumerate(series):
        offsets = np.arange(len(groups)) + (i - (len(series) - 1) / 2) * width
        heights = [value(g, name) for g in groups]
        keep = [h is not None for h in heights]
        x = offsets[keep]
        y = np.array([h for h in heights if h is not None], dtype=float)
        # The edge in the bar's own colour keeps a zero-height bar visible as a line: zero, not missing.
        axes.bar(x, y, width * 0.92, color=colors[name], edgecolor=colors[name], linewidth=0.8, label=name, zorder=2)
        if error is not None:
            spans = [error(g, name) for g, k in zip(groups, keep) if k]
            low = np.array([y_ - s[0] for y_, s in zip(y, spans)])
            high = np.array([s[1] - y_ for y_, s in zip(y, spans)])
            axes.errorbar(x, y, yerr=[low, high], fmt="none", ecolor="0.35", elinewidth=0.6, capsize=1.5, zorder=3)
    axes.set_xticks(np.arange(len(groups)), groups)
    axes.set_xlim(-0.5, len(groups) - 0.5)
    axes.grid(axis="y", alpha=0.3, zorder=0)


def _boxes(axes, positions: Sequence[float], samples: Sequence[Sequence[float]], colors: Sequence[str], width: float) -> None:
    """Box plots with every sample drawn on top as a jittered dot (a box hides how few or bimodal samples are)."""
    parts = axes.boxplot(
        samples, positions=positions, widths=width, patch_artist=True, showfliers=False, whis=(5, 95),
        medianprops={"color": "black", "linewidth": 1.2}, manage_ticks=False,
    )  # fmt: skip
    for patch, color in zip(parts["boxes"], colors):
        patch.set(facecolor=color, alpha=0.35, edgecolor=color)
    jitter = np.random.default_rng(0)  # seeded: the same input draws the same PNG
    for x, values, color in zip(positions, samples, colors):
        spread = jitter.uniform(-width * 0.3, width * 0.3, len(values))
        axes.scatter(np.full(len(values), x) + spread, values, s=6, color=color, alpha=0.8, linewidths=0, zorder=3)


def _require(mapping, keys: Iterable[str], what: str) -> None:
    if not isinstance(mapping, dict):
        raise ValueError(f"{what} is a {type(mapping).__name__}, not a dict")
    missing = [k for k in keys if k not in mapping]
    if missing:
        raise ValueError(f"{what} lacks {', '.join(repr(k) for k in missing)}")


def _number(value, what: str, optional: bool = False, positive: bool = False) -> float | None:
    """``value`` as a finite float, or a ValueError naming ``what`` (None passes where ``optional``)."""
    if value is None and optional:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or (positive and value <= 0):
        raise ValueError(f"{what} is {value!r}, not a {'positive ' if positive else ''}finite number")
    return float(value)


def policy_label(report: dict) -> str:
    """The policy column of ``drive-report``: "IDM ego" or "MPC + <predictor>"."""
    return "IDM ego" if report["policy"] == "idm" else f"MPC + {report['predictor']}"


def _name(report: dict, index: int) -> str:
    return f"report {index} ({report.get('scenario', '?')}, {report.get('policy', '?')}, {report.get('predictor', '?')})"


def _index_reports(reports: list[dict]) -> dict[tuple[str, str], dict]:
    """Validate drive reports and key them by (scenario, policy label); two reports for one cell is an error."""
    if not isinstance(reports, (list, tuple)) or not reports:
        raise ValueError("no drive reports given")
    cells: dict[tuple[str, str], dict] = {}
    for index, report in enumerate(reports):
        _require(report, REPORT_KEYS, f"report {index}")
        aggregate = report["aggregate"]
        _require(aggregate, AGGREGATE_KEYS, f"the aggregate of {_name(report, index)}")
        for field in AGGREGATE_KEYS:
            # mean_speed is None for a report of zero-length episodes; the rates and counts always exist.
            _number(aggregate[field], f"{field} of {_name(report, index)}", optional=field == "mean_speed")
        # Absent or None in reports driven before collisions were classified (drawn as "?"), or before arrival was (issue 40).
        _number(aggregate.get("at_fault_collision_rate"), f"at_fault_collision_rate of {_name(report, index)}", optional=True)
        _number(aggregate.get("arrival_rate"), f"arrival_rate of {_name(report, index)}", optional=True)
        key = (str(report["scenario"]), policy_label(report))
        if key in cells:
            raise ValueError(f"two reports for scenario {key[0]!r} and policy {key[1]!r}")
        cells[key] = report
    return cells


def _episode_note(cells: dict[tuple[str, str], dict]) -> str:
    """"50 episodes per bar", naming the cells that ran another number of episodes."""
    counts = {key: int(r["aggregate"]["episodes"]) for key, r in cells.items()}
    usual = Counter(counts.values()).most_common(1)[0][0]
    others = [f"{scenario} / {policy}: {n}" for (scenario, policy), n in counts.items() if n != usual]
    return f"{usual} episodes per bar" + (f" ({'; '.join(others)})" if others else "")


def _machines(reports: Iterable[dict]) -> str:
    machines = list(dict.fromkeys(str(r["machine"]) for r in reports if r.get("machine")))
    return "; ".join(machines) if machines else "machine not recorded"


def wilson_interval(rate: float, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a rate seen over ``n`` episodes (sane at 0 % and 100 %, unlike rate +- 2 SE)."""
    if n <= 0:
        return rate, rate
    centre = (rate + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(rate * (1 - rate) / n + z * z / (4 * n * n))
    # The interval holds the rate itself: at 0 % and 100 % rounding would put a bound a hair beyond it.
    return min(rate, max(0.0, centre - half)), max(rate, min(1.0, centre + half))


# ---------------------------------------------------------------------------------------------------------------------
# closed loop


def _at_fault_part(axes, groups: Sequence[str], series: Sequence[str], value: Callable, total: Callable, error: Callable) -> bool:
    """Hatch the at-fault part of each collision bar that ``_grouped_bars`` drew; a "?" above the
    whisker of a non-zero bar whose report has no at-fault rate (driven before the split). True if any "?"."""
    unknown = False
    width = 0.8 / len(series)
    for i, name in enumerate(series):
        offsets = np.arange(len(groups)) + (i - (len(series) - 1) / 2) * width
        for x, group in zip(offsets, groups):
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
    :param path: the PNG to write
    :return: ``path``
    """
    cells = _index_reports(reports)
    scenarios = list(dict.fromkeys(s for s, _ in cells))
    policies = _ordered((p for _, p in cells), POLICY_ORDER)
    colors = _colors(policies)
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
        _grouped_bars(ax, scenarios, policies, rate(key), colors, error=interval(key) if is_rate else None)
        if key == "collision_rate":
            unknown = _at_fault_part(ax, scenarios, policies, at_fault, rate(key), interval(key))
        ax.set_ylabel(label)
        if is_rate:
            # Room for the whiskers, but never above 100 %: rare events keep a readable scale.
            ax.set_ylim(0, min(1.04, ax.get_ylim()[1] * 1.05))
            ax.yaxis.set_major_formatter(PercentFormatter(1.0, decimals=0))
        ax.set_title(label.split(" (")[0], loc="left", fontsize=10)
    # Above the panel, where it never covers a bar (as the machine caption does).
    _caption(axes[0, 0], "whole bar: all collisions; hatched: the ego at fault (docs/collisions.md)"
             + ("\n?: a report from before collisions were classified" if unknown else ""))  # fmt: skip
    _caption(axes[0, 1], _machines(cells.values()))
    # What completed means (goals.GOALS); a report from before arrival was recorded, of a scenario with a goal,
    # counted an episode that timed out before arriving.
    from tnt_plan.evaluate.loop.goals import GOALS

    def before_arrival(scenario: str, policy: str) -> bool:
        return (scenario, policy) in cells and GOALS.get(scenario) is not None and "arrival_rate" not in cells[scenario, policy]["aggregate"]

    old = any(before_arrival(s, p) for s, p in cells)
    _caption(axes[1, 0], "arrived, where the scenario has a goal; else ran to the time limit"
             + ("\n*: a report from before arrival (timed-out episodes counted)" if old else ""))  # fmt: skip
    for i, policy in enumerate(policies):
        width = 0.8 / len(policies)
        for x, scenario in zip(np.arange(len(scenarios)) + (i - (len(policies) - 1) / 2) * width, scenarios):
            if before_arrival(scenario, policy):
                axes[1, 0].annotate("*", (x, 0), xytext=(0, 1), textcoords="offset points", ha="center", va="bottom", fontsize=8, color="0.3")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    # Below the panels: a legend above them would fight the title for the same strip.
    figure.legend(handles, labels, loc="outside lower center", ncols=len(policies), frameon=False)
    # Wrapped: with several cells of other episode counts the note outgrows one line of the figure.
    title = textwrap.fill(f"Closed loop, {_episode_note(cells)}; whiskers: 95 % Wilson interval of a rate", width=130)
    figure.suptitle(title, fontsize=11)
    return save_figure(figure, path)


def planner_time_figure(reports: list[dict], path: str | Path) -> Path:
    """The MPC's time per step (``Driver.act``: prediction and planning): per scenario and predictor, the per-episode medians and p99s.

    :param reports: ``tnt-plan drive --json`` reports; those without planner times (the IDM ego) are skipped
    :param path: the PNG to write
    :return: ``path``
    """
    _index_reports(reports)
    runs: dict[tuple[str, str], tuple[list[float], list[float]]] = {}
    for index, report in enumerate(reports):
        if report["policy"] == "idm":
            continue
        episodes = report.get("episodes")
        if not isinstance(episodes, list):
            raise ValueError(f"{_name(report, index)} has no per-episode list (was it written by drive --json?)")
        medians, p99 = [], []
        for number, episode in enumerate(episodes):
            what = f"episode {number} of {_name(report, index)}"
            _require(episode, ("planner_time_median", "planner_time_p99"), what)
            for key, column in (("planner_time_median", medians), ("planner_time_p99", p99)):
                seconds = _number(episode[key], f"{key} of {what}", optional=True, positive=True)
                if seconds is not None:  # None: an episode that ended before the first plan
                    column.append(1000 * seconds)
        if medians:
            runs[str(report["scenario"]), str(report["predictor"])] = (medians, p99)
    if not runs:
        raise ValueError("no report has planner times (only IDM-ego reports, or episodes without a plan)")
    scenarios = list(dict.fromkeys(s for s, _ in runs))
    predictors = _ordered((p for _, p in runs), PREDICTOR_ORDER)
    colors = _colors(predictors)
    figure, axes = new_figure(1, 1, (11, 4.8))
    ax = axes[0, 0]
    width = 0.8 / len(predictors)
    for i, predictor in enumerate(predictors):
        keys = [(s, predictor) for s in scenarios if (s, predictor) in runs]
        slots = [scenarios.index(s) + (i - (len(predictors) - 1) / 2) * width for s, _ in keys]
        _boxes(ax, slots, [runs[k][0] for k in keys], [colors[predictor]] * len(keys), width * 0.7)
        for x, key in zip(slots, keys):
            p99 = runs[key][1]
            ax.scatter(np.full(len(p99), x), p99, marker="_", s=40, color=colors[predictor], alpha=0.5, zorder=2)
        ax.scatter([], [], marker="s", color=colors[predictor], alpha=0.6, label=f"MPC + {predictor}")
    ax.scatter([], [], marker="_", s=40, color="0.3", label="per-episode p99")
    _budget(ax, PLANNER_BUDGET_MS, f"{PLANNER_BUDGET_MS:g} ms budget (10 Hz)")
    _log_ms_axis(ax)
    ax.set_xticks(np.arange(len(scenarios)), scenarios)
    ax.set_xlim(-0.5, len(scenarios) - 0.5)
    ax.set_ylabel("time per step, prediction included (ms)")
    figure.legend(*ax.get_legend_handles_labels(), loc="outside lower center", ncols=len(predictors) + 2, frameon=False, fontsize=9)
    figure.suptitle(
        "Driver.act() per step (prediction + plan): per-episode median (box 25–75 %, whiskers 5–95 %, dots: episodes), per-episode p99 (ticks)",
        fontsize=10,
    )  # fmt: skip
    _caption(ax, _machines(reports))
    return save_figure(figure, path)


# ---------------------------------------------------------------------------------------------------------------------
# timing benchmarks


def latency_figure(result: dict, path: str | Path) -> Path:
    """``predict`` latency against the number of agents: median line, band up to p95, the 10 ms budget.

    :param result: what :func:`tnt_plan.evaluate.bench.latency.predict_latency` returns, or its JSON (string agent counts)
    :param path: the PNG to write
    :return: ``path``
    """
    if not isinstance(result, dict):
        raise ValueError(f"the latency result is a {type(result).__name__}, not a dict")
    # Every dict-valued entry is a series (tnt, constant_velocity, ...); the rest is metadata.
    series = {name: table for name, table in result.items() if isinstance(table, dict)}
    if not series:
        raise ValueError("the latency result has no series (expected 'tnt' and 'constant_velocity')")
    figure, axes = new_figure(1, 1, (7, 4.5))
    ax = axes[0, 0]
    colors = {name: f"C{i}" for i, name in enumerate(series)}
    counts_seen: set[int] = set()
    handles: list = []
    labels: list[str] = []
    for name, table in series.items():
        if not table:
            raise ValueError(f"the latency series {name!r} is empty")
        rows = []
        for count, timing in table.items():
            what = f"{name} at {count} agents"
            _require(timing, ("median_ms", "p95_ms"), what)
            try:
                agents = int(count)  # an int from predict_latency, a string once through JSON
            except (TypeError, ValueError):
                raise ValueError(f"{name}: the agent count {count!r} is not an integer") from None
            _number(agents, f"{name}: the agent count", positive=True)
            rows.append((agents, *(_number(timing[key], f"{key} of {what}", positive=True) for key in ("median_ms", "p95_ms"))))
        counts, median, p95 = (np.array(column) for column in zip(*sorted(rows)))
        counts_seen.update(counts.tolist())
        (line,) = ax.plot(counts, median, marker="o", color=colors[name])
        band = ax.fill_between(counts, median, p95, color=colors[name], alpha=0.25, linewidth=0)
        handles.append((band, line))  # one legend entry draws both
        labels.append(SERIES_LABELS.get(name, name))
    _budget(ax, PREDICT_BUDGET_MS, f"{PREDICT_BUDGET_MS:g} ms budget")
    handles.append(ax.get_lines()[-1])
    labels.append(f"{PREDICT_BUDGET_MS:g} ms budget")
    _log_ms_axis(ax)
    ax.set_xscale("log", base=2)
    ax.set_xticks(sorted(counts_seen), [str(c) for c in sorted(counts_seen)])
    ax.xaxis.set_minor_locator(NullLocator())
    ax.set_xlabel("agents predicted in one call")
    ax.set_ylabel("predict() latency (ms)")
    # Below the axes: the lines span the whole frame, so any corner would cover one.
    ax.legend(handles, labels, title="line: median, band: up to p95", ncols=2, title_fontsize=8, **_LEGEND_BELOW)
    repeats = {int(t.get("count", t.get("repeats", 0))) for table in series.values() for t in table.values()} - {0}  # "repeats" before issue 33
    details = [f"{result['scene_agents']}-agent highway scene" if "scene_agents" in result else None,
               f"{'/'.join(map(str, sorted(repeats)))} calls per point" if repeats else None,
               str(result.get("machine", "machine not recorded"))]  # fmt: skip
    ax.set_title("predict() latency", loc="left", fontsize=11)
    _caption(ax, ", ".join(d for d in details if d))
    return save_figure(figure, path)


def reliability_figure(reports: list[dict], path: str | Path) -> Path:
    """The calibration of eval-live / eval-pred reports, per scenario: how often the likeliest mode, stated at p, lay
    within 2 m (left); how often the mode given p was the closest one, every mode pooled (middle); and the closest
    mode's 90 % error along and across it per horizon step (right).

    :param reports: eval-live or eval-pred ``--json`` reports (each scenario must have a "calibration" entry with
        the likeliest mode's reliability)
    """
    entries = {}
    for report in reports:
        _require(report, ("scenarios",), "an eval-live or eval-pred report")
    several_views = len({r.get("view", "windows") for r in reports}) > 1
    for report in reports:
        view = report.get("view", "windows")
        for scenario, entry in report["scenarios"].items():
            if scenario == "all":
                continue
            if "likeliest" not in entry.get("calibration", {}):
                raise ValueError(f"the {view} report of {scenario} has no likeliest-mode calibration (made before it was measured?)")
            entries[f"{scenario} ({view})" if several_views else scenario] = entry["calibration"]
    if not entries:
        raise ValueError("no scenario with a calibration in the reports")
    figure, axes = new_figure(1, 3, (16, 4.8))
    top, pooled, right = axes[0]
    for ax in (top, pooled):
        ax.plot([0, 1], [0, 1], color="0.6", linestyle=":", linewidth=1, label="calibrated")
    for i, (name, calibration) in enumerate(entries.items()):
        color = f"C{i}"
        likeliest = calibration["likeliest"]
        for ax, r, label in (
            (top, likeliest, f"{name}: ECE {likeliest['ece']:.3f}, Brier {calibration['brier']:.3f}"),
            (pooled, calibration["reliability"], f"{name}: ECE {calibration['reliability']['ece']:.3f}"),
        ):
            used = np.array(r["counts"]) >= 20  # a bin of a few modes says little
            ax.plot(np.array(r["confidence"])[used], np.array(r["frequency"])[used], marker="o", color=color, label=label)
        errors = calibration["errors"]
        most = max(range(len(errors["counts"])), key=lambda b: errors["counts"][b])
        q90 = errors["quantiles"].index(0.9)
        steps = np.arange(1, len(errors["along"][most][q90]) + 1) * DT
        within = f"p {errors['edges'][most]:g}-{errors['edges'][most + 1]:g}"
        right.plot(steps, errors["along"][most][q90], color=color, label=f"{name} ({within}): along")
        right.plot(steps, errors["across"][most][q90], color=color, linestyle="--", label=f"{name} ({within}): across")
    for ax in (top, pooled):
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1)
        ax.legend(frameon=False, fontsize=8, loc="upper left")
    top.set_xlabel("the likeliest mode's probability p (bin mean)")
    top.set_ylabel("how often it lay within 2 m at 3 s")
    top.set_title("the likeliest mode: within 2 m p of the time?", loc="left", fontsize=11)
    pooled.set_xlabel("mode probability p, every mode (bin mean)")
    pooled.set_ylabel("how often that mode was the closest")
    pooled.set_title("every mode pooled (bins of 20+ modes)", loc="left", fontsize=11)
    right.set_xlabel("horizon (s)")
    right.set_ylabel("90 % quantile of |error| (m)")
    right.set_title("the closest mode's error (its most common p bin)", loc="left", fontsize=11)
    right.legend(frameon=False, fontsize=7, ncol=2)
    return save_figure(figure, path)


def qp_solver_figure(result: dict, path: str | Path) -> Path:
    """Solve time per QP solver, as box plots on a log axis.

    Input: what ``tnt_plan.evaluate.bench.qp.qp_benchmark`` returns (``tnt-plan bench qp --json``)::

        {"solvers": {"osqp": {"times_ms": [1.2, 0.9, ...]}, "qpsolvers:piqp": {"times_ms": [...]}},
         "machine": {"cpu_model": "...", "cpu_count": 2, ...}}

    Other keys are ignored; ``machine`` may also be plain text.

    :param result: per-solver lists of solve times in milliseconds, and the machine they ran on
    :param path: the PNG to write
    :return: ``path``
    """
    _require(result, ("solvers",), "the QP benchmark result")
    solvers = result["solvers"]
    if not isinstance(solvers, dict) or not solvers:
        raise ValueError("the QP benchmark result has no solvers")
    samples = []
    for name, entry in solvers.items():
        _require(entry, ("times_ms",), f"solver {name!r}")
        times = entry["times_ms"]
        if not isinstance(times, (list, tuple, np.ndarray)) or len(times) == 0:
            raise ValueError(f"solver {name!r}: times_ms must be a non-empty list")
        samples.append(np.array([_number(t, f"a solve time of {name!r}", positive=True) for t in times]))
    names = list(solvers)
    figure, axes = new_figure(1, 1, (max(6, 1.3 * len(names) + 3), 4.5))
    ax = axes[0, 0]
    _boxes(ax, np.arange(len(names)), samples, [f"C{i}" for i in range(len(names))], 0.5)
    for x, times in enumerate(samples):
        ax.annotate(f"{np.median(times):.3g}", (x + 0.3, np.median(times)), fontsize=8, va="center")
    _log_ms_axis(ax)
    ax.set_xticks(np.arange(len(names)), [f"{n}\n({len(s)} solves)" for n, s in zip(names, samples)])
    ax.set_xlim(-0.6, len(names) - 0.4)
    ax.set_ylabel("solve time (ms)")
    ax.set_title("QP solve time", loc="left", fontsize=11)
    ax.set_xlabel("box 25–75 %, whiskers 5–95 %, dots: solves, number: median (ms)", fontsize=8)
    machine = result.get("machine", "machine not recorded")
    if isinstance(machine, dict):
        machine = f"{machine.get('cpu_model', machine.get('processor', '?'))}, {machine.get('cpu_count', '?')} cores"
    _caption(ax, f"{result.get('qps', len(samples[0]))} recorded closed-loop QPs, {machine}")
    return save_figure(figure, path)


# ---------------------------------------------------------------------------------------------------------------------
# training


def _modes(history: list[dict]) -> int:
    """K of the validation metrics: the largest k with a ``val_min_fde_k<k>`` key (k1 is the single best mode)."""
    ks = [int(key.removeprefix("val_min_fde_k")) for key in history[0] if key.startswith("val_min_fde_k")]
    if not ks:
        raise ValueError("the training history has no 'val_min_fde_k<K>' key (was it written by predictor.train?)")
    return max(ks)


def learning_curve_figure(history: list[dict], path: str | Path, title: str | None = None) -> Path:
    """Training loss terms and validation minADE_K / minFDE_K / miss rate by epoch, with the best epoch marked.

    :param history: one dict per epoch, as ``predictor.train.train`` records it (``epoch``, ``loss_*``, ``val_*``)
    :param path: the PNG to write
    :param title: the figure's title (default: "TNT training")
    :return: ``path``
    """
    if not isinstance(history, (list, tuple)) or not history:
        raise ValueError("the training history is empty")
    k = _modes(history)
    metrics = {f"val_min_ade_k{k}": f"minADE$_{k}$", f"val_min_fde_k{k}": f"minFDE$_{k}$"}
    losses = _loss_keys(history, metrics)
    epochs = _epoch_column(history, "epoch")
    fde = _epoch_column(history, f"val_min_fde_k{k}")
    if np.all(np.isnan(fde)):
        raise ValueError(f"every epoch's val_min_fde_k{k} is missing or NaN")
    best = int(np.nanargmin(fde))
    figure, axes = new_figure(1, 2, (11, 4.2), sharex=True)
    left, right = axes[0]
    _plot_losses(left, history, epochs, losses)
    handles, labels = _plot_validation(right, history, epochs, metrics, k)
    for ax in (left, right):
        ax.axvline(epochs[best], color="0.4", linestyle=":", linewidth=1)
        ax.set_xlabel("epoch")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.grid(alpha=0.3)
    right.scatter([epochs[best]], [fde[best]], s=80, facecolors="none", edgecolors="black", zorder=4)
    handles.append(right.scatter([], [], s=80, facecolors="none", edgecolors="black"))
    labels.append(f"best epoch {epochs[best]:g}: minFDE$_{k}$ {fde[best]:.2f} m")
    right.legend(handles, labels, ncols=2, **_LEGEND_BELOW)
    figure.suptitle(_learning_curve_title(history, title), fontsize=11)
    return save_figure(figure, path)


def _loss_keys(history: list[dict], metrics: dict) -> list[str]:
    """The history's ``loss_*`` keys (those of its first epoch), once every epoch record is known to have them, its
    epoch and ``metrics``."""
    losses = [key for key in history[0] if key.startswith("loss_")]
    if not losses:
        raise ValueError("the training history has no 'loss_*' key")
    for index, record in enumerate(history):
        _require(record, ["epoch", *losses, *metrics], f"epoch record {index}")
    return losses


def _epoch_column(history: list[dict], key: str) -> np.ndarray:
    """``key``'s value per epoch, NaN where it is missing or None."""
    return np.array([np.nan if r.get(key) is None else float(r[key]) for r in history])


def _plot_losses(ax, history: list[dict], epochs: np.ndarray, losses: list[str]) -> None:
    """The training loss terms by epoch, on a log scale, with their legend below."""
    # The total first and thickest; s1 is the sum of s1_cls and s1_offset, so draw the parts dashed.
    for key in sorted(losses, key=lambda name: (name != "loss_total", name)):
        name = key.removeprefix("loss_")
        style = {"linewidth": 2.2} if name == "total" else {"linestyle": "--"} if name.startswith("s1_") else {}
        # markers: one epoch still shows
        ax.plot(epochs, _epoch_column(history, key), marker="o", markersize=2.5, label=name, **style)
    ax.set_yscale("log")
    ax.set_ylabel("training loss (mean over batches)")
    ax.set_title("training loss terms", loc="left", fontsize=10)
    ax.legend(ncols=3, **_LEGEND_BELOW)


def _plot_validation(ax, history: list[dict], epochs: np.ndarray, metrics: dict, k: int) -> tuple[list, list]:
    """The validation metrics by epoch and, where the history has it, the miss rate on a twin axis; the legend's
    handles and labels so far (the caller adds the best epoch's)."""
    for key, label in metrics.items():
        ax.plot(epochs, _epoch_column(history, key), marker="o", markersize=3, label=label)
    ax.set_ylabel("validation error (m)")
    ax.set_title(f"validation, K = {k}", loc="left", fontsize=10)
    handles, labels = ax.get_legend_handles_labels()
    miss = f"val_miss_rate_k{k}"
    if miss in history[0]:
        # A rate next to metres: its own axis on the right.
        twin = ax.twinx()
        twin.plot(epochs, _epoch_column(history, miss), color="C3", marker="s", markersize=3, linestyle=":",
                  label=f"miss rate (K = {k})")  # fmt: skip
        twin.yaxis.set_major_formatter(PercentFormatter(1.0, decimals=0))
        twin.set_ylim(bottom=0)
        twin.set_ylabel("miss rate")
        more_handles, more_labels = twin.get_legend_handles_labels()
        handles, labels = handles + more_handles, labels + more_labels
    return handles, labels


def _learning_curve_title(history: list[dict], title: str | None) -> str:
    """The title, with the number of epochs and the training time where the history has it."""
    seconds = np.nansum(_epoch_column(history, "seconds"))
    note = "" if seconds == 0 else f", {seconds:.0f} s" if seconds < 120 else f", {seconds / 60:.0f} min"
    return f"{title or 'TNT training'} ({len(history)} epoch{'s' if len(history) > 1 else ''}{note})"


def load_history(path: str | Path) -> list[dict]:
    """The per-epoch history from a training state file (``OUT.state``) or a JSON file.

    :param path: ``OUT.state`` written by ``predictor.train.train`` (a torch file with a "history" key), or JSON
        holding either the list of epoch records or ``{"history": [...], ...}`` (``OUT.history.json``, or what
        ``train`` returns)
    :return: the list of epoch records
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path} does not exist")
    raw = path.read_bytes()
    if raw.lstrip()[:1] in (b"[", b"{"):
        try:
            content = json.loads(raw)
        except json.JSONDecodeError as error:
            raise ValueError(f"{path} is not valid JSON: {error}") from None
    else:
        import torch  # only here: plotting a JSON history must not need torch

        try:
            # weights_only: the state holds tensors, numbers and lists only, so no pickled code needs to run.
            content = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as error:  # torch raises pickle, zip and runtime errors alike for a file it cannot read
            raise ValueError(f"{path} is neither JSON nor a readable torch state file: {error}") from None
    if isinstance(content, dict):
        if "history" not in content:
            raise ValueError(f"{path} holds a dict without a 'history' key")
        content = content["history"]
    if not isinstance(content, list) or not all(isinstance(record, dict) for record in content):
        raise ValueError(f"{path}: the history is not a list of per-epoch dicts")
    return content
