"""The figures' shared look: a figure on its own canvas, saving in the format its suffix names, one colour per policy
or predictor in every figure, captions, budget lines, log time axes, grouped bars and box plots."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter

from tnt_plan.io import write_atomic

DPI = 150
# What a figure's suffix may name (matplotlib writes each; JPEG through Pillow).
FORMATS = {".png": "png", ".jpg": "jpeg", ".jpeg": "jpeg", ".pdf": "pdf", ".svg": "svg"}
# Known policies first, in the order a reader compares them: no prediction < cheap < learned < perfect.
POLICY_ORDER = ("IDM ego", "MPC + none", "MPC + cv", "MPC + tnt", "MPC + oracle")
PREDICTOR_ORDER = ("none", "cv", "tnt", "oracle")
KNOWN_COLORS = {"IDM ego": "0.6", "none": "C1", "cv": "C2", "tnt": "C0", "oracle": "C4"}
# Legends under the panels, for figures whose data fill the whole frame: whatever corner a legend took it would cover some.
LEGEND_BELOW = {"loc": "upper center", "bbox_to_anchor": (0.5, -0.16), "frameon": False, "fontsize": 8}


def figure_format(path: str | Path) -> str:
    """The format ``path``'s suffix names, or a ValueError (a PNG under another name would mislead whatever opens it)."""
    suffix = Path(path).suffix.lower()
    if suffix not in FORMATS:
        raise ValueError(f"{path}: a figure is written in the format its suffix names, one of {', '.join(FORMATS)}")
    return FORMATS[suffix]


def new_figure(rows: int, cols: int, size: tuple[float, float], **subplots) -> tuple[Figure, np.ndarray]:
    """A figure on its own Agg canvas and its axes as a 2-D array."""
    figure = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(figure)
    return figure, figure.subplots(rows, cols, squeeze=False, **subplots)


def save_figure(figure: Figure, path: str | Path, dpi: int = DPI) -> Path:
    """``figure`` at ``path``, in the format its suffix names (``figure_format``), written atomically."""
    path = Path(path)
    form = figure_format(path)
    write_atomic(path, lambda handle: figure.savefig(handle, format=form, dpi=dpi))
    return path


def colors(names: Sequence[str]) -> dict[str, str]:
    """A colour per policy or predictor name, the same in every figure ("MPC + tnt" and "tnt" agree)."""
    spare = iter(["C3", "C5", "C6", "C8", "C9", "C7"] * len(names))
    return {name: KNOWN_COLORS.get(name.removeprefix("MPC + ")) or next(spare) for name in names}


def ordered(names: Iterable[str], order: Sequence[str]) -> list[str]:
    """Unique ``names``: those in ``order`` first, in that order, then the others as they came."""
    unique = list(dict.fromkeys(names))
    return [n for n in order if n in unique] + [n for n in unique if n not in order]


def budget_line(axes, value_ms: float, label: str) -> None:
    axes.axhline(value_ms, color="0.25", linestyle="--", linewidth=1.2, label=label, zorder=1)


def caption(axes, text: str) -> None:
    """Small grey provenance (machine, sample sizes) above the axes' right end, where it never meets the data."""
    axes.set_title(text, loc="right", fontsize=7, color="0.4")


def log_ms_axis(axes) -> None:
    """A log time axis labelled in plain numbers (0.1, 1, 10 ms) rather than powers of ten."""
    axes.set_yscale("log")
    axes.yaxis.set_major_formatter(FuncFormatter(lambda value, _: f"{value:g}"))
    axes.grid(axis="y", which="major", alpha=0.3)


def slots(groups: int, series: int, index: int) -> np.ndarray:
    """The x of series ``index``'s bar in each of ``groups`` clusters of ``series`` bars (clusters at 0, 1, ...)."""
    width = 0.8 / series
    return np.arange(groups) + (index - (series - 1) / 2) * width


def grouped_bars(axes, groups: Sequence[str], series: Sequence[str], value: Callable, colors: dict, error=None) -> None:
    """One cluster of bars per group, one bar per series; a missing value leaves a gap.

    :param value: ``value(group, series)`` -> a number, or None where there is no data
    :param error: optional ``error(group, series)`` -> (low, high) whiskers around the value, or None
    """
    width = 0.8 / len(series)
    for i, name in enumerate(series):
        offsets = slots(len(groups), len(series), i)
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


def boxes(axes, positions: Sequence[float], samples: Sequence[Sequence[float]], colors: Sequence[str], width: float) -> None:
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
