"""The closed loop, one episode: the ego's speed, acceleration, steering, gap ahead and time to collision against time,
with the planner's junction decision (go / yield) shaded and the episode's end marked, as MPC evaluations show it.

Its data are the episode's trace (``tnt_plan.evaluate.loop.trace``), beside its drive report (``loop.reports``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from tnt_plan.evaluate.loop.metrics import TTC_BOUND
from tnt_plan.evaluate.loop.reports import load_report, load_traces
from tnt_plan.evaluate.report.drive_reports import policy_label
from tnt_plan.evaluate.report.plots.style import caption, new_figure, save_figure

SERIES = (  # (trace key, axis label, scale to the unit shown)
    ("speed", "speed [m/s]", 1.0),
    ("acceleration", "acceleration\n[m/s$^2$]", 1.0),
    ("steering", "steering [deg]", 180.0 / np.pi),
    ("gap_ahead", "gap ahead [m]", 1.0),
    ("ttc", "time to\ncollision [s]", 1.0),
)
DECISIONS = {"go": ("#cfe8cf", "junction decision: go"), "yield": ("#f6d0cc", "junction decision: yield")}


def episode_inputs(report_path: str | Path, seed: int) -> tuple[dict, int, dict]:
    """The drive report at ``report_path``, ``seed`` and that episode's trace: ``episode_figure``'s arguments but the path."""
    report, traces = load_report(Path(report_path)), load_traces(Path(report_path))
    if str(seed) not in traces:
        seeds = sorted(int(s) for s in traces)
        raise ValueError(f"{report_path} has no trace of seed {seed}; its traces: seeds {seeds[0]}..{seeds[-1]}" if seeds else f"{report_path}'s traces file is empty")
    return report, seed, traces[str(seed)]


def _values(trace: dict, key: str, length: int) -> np.ndarray:
    """The series as floats, None (no vehicle ahead, no projected collision, not said) as NaN: a gap in the line."""
    values = trace.get(key)
    if not isinstance(values, list) or len(values) > length:
        raise ValueError(f"the trace's {key} must be a list of at most {length} values (one per recorded state)")
    return np.array([np.nan if v is None else float(v) for v in values], dtype=float)


def _spans(decisions: list, times: np.ndarray, dt: float) -> list[tuple[str, float, float]]:
    """(decision, start, end) of each run of steps with the same go / yield decision."""
    spans, start = [], 0
    for step in range(1, len(decisions) + 1):
        if step == len(decisions) or decisions[step] != decisions[start]:
            if decisions[start] in DECISIONS:
                spans.append((decisions[start], float(times[start]), float(times[step - 1]) + dt))
            start = step
    return spans


def _outcome(episode: dict) -> str:
    if episode.get("collision"):
        return "collision, the ego at fault" if episode.get("collision_at_fault") else "collision, not the ego's fault"
    if episode.get("off_road"):
        return "left the road"
    if episode.get("arrived"):
        return f"arrived at {episode['time_to_arrive']:.1f} s"
    return "did not arrive" if episode.get("arrived") is False else "ran to the time limit"


def episode_figure(report: dict, seed: int, trace: dict, path: str | Path) -> Path:
    """The figure of episode ``seed`` of the drive report ``report`` from its ``trace``, written to ``path``."""
    episodes = {e["seed"]: e for e in report["episodes"]}
    if seed not in episodes:
        raise ValueError(f"the report has no episode of seed {seed}; its seeds: {min(episodes)}..{max(episodes)}")
    episode, dt = episodes[seed], trace.get("dt")
    if not isinstance(trace.get("time"), list) or not trace["time"] or not isinstance(dt, (int, float)) or dt <= 0:
        raise ValueError("the trace must hold its dt and a non-empty list of times")
    times = np.array(trace["time"], dtype=float)
    decisions = trace.get("junction") or []
    figure, axes = new_figure(len(SERIES), 1, (8.0, 8.0), sharex=True)
    for ax, (key, label, scale) in zip(axes[:, 0], SERIES):
        values = _values(trace, key, len(times)) * scale
        ax.plot(times[: len(values)], values, color="C0", linewidth=1.4, drawstyle="steps-post" if key in ("acceleration", "steering") else "default")
        ax.set_ylabel(label, fontsize=9)
        ax.grid(alpha=0.3)
        for decision, start, end in _spans(decisions, times, dt):
            ax.axvspan(start, end, color=DECISIONS[decision][0], zorder=0, linewidth=0)
        if key == "ttc":
            ax.axhline(TTC_BOUND, color="C3", linestyle=":", linewidth=1.2, label=f"nuPlan's TTC bound ({TTC_BOUND} s)")
            ax.set_ylim(0.0, 3.0)  # nuPlan's horizon: none beyond it
        elif key in ("speed", "gap_ahead"):
            ax.set_ylim(bottom=0.0)
    end = float(times[-1])
    marker = None  # the episode's end where it matters: the collision, or the arrival
    if episode.get("collision"):
        marker = Line2D([], [], color="C3", linewidth=2.0, label="collision")
        for ax in axes[:, 0]:
            ax.axvline(end, color="C3", linewidth=2.0)
    elif episode.get("arrived"):
        marker = Line2D([], [], color="C2", linewidth=1.5, linestyle="--", label="arrived")
        for ax in axes[:, 0]:
            ax.axvline(episode["time_to_arrive"], color="C2", linewidth=1.5, linestyle="--")
    fallbacks = [float(times[i]) for i, flag in enumerate(trace.get("fallback") or []) if flag]
    if fallbacks:
        top = axes[0, 0]
        top.plot(fallbacks, np.full(len(fallbacks), np.nanmax(_values(trace, "speed", len(times)))), "x", color="C3", label="fallback plan")
    axes[-1, 0].set_xlabel("time [s]")
    label = policy_label(report)
    axes[0, 0].set_title(f"{report['scenario']}, {label}, seed {seed}: {_outcome(episode)}", loc="left", fontsize=10)
    caption(axes[0, 0], f"{len(times) - 1} steps of {dt} s")
    handles = [Patch(color=color, label=text) for decision, (color, text) in DECISIONS.items() if decision in decisions]
    handles += axes[0, 0].get_legend_handles_labels()[0] + axes[-1, 0].get_legend_handles_labels()[0] + ([marker] if marker else [])
    if handles:  # below the panels, clear of every series
        figure.legend(handles=handles, loc="outside lower center", ncol=len(handles), frameon=False, fontsize=8)
    return save_figure(figure, path)
