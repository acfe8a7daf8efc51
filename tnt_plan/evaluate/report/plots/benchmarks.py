"""The timing benchmarks' figures: ``predict`` latency against the number of agents (``tnt-plan bench latency``) and
the QP solvers' solve times (``tnt-plan bench qp``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.ticker import NullLocator

from tnt_plan.evaluate.report.plots.inputs import number, require
from tnt_plan.evaluate.report.plots.style import LEGEND_BELOW, boxes, budget_line, caption, log_ms_axis, new_figure, save_figure

PREDICT_BUDGET_MS = 10.0
SERIES_LABELS = {
    "tnt": "TNT (ONNX Runtime, one thread: its default)",
    "tnt_torch": "TNT on torch, one thread",
    "tnt_torch_threads": "TNT on torch, torch's default threads",
    "constant_velocity": "constant velocity",
    "reference": "TNT, the paper's agent-centric encoder (one thread)",
}


def latency_figure(result: dict, path: str | Path) -> Path:
    """``predict`` latency against the number of agents: median line, band up to p95, the 10 ms budget.

    :param result: what :func:`tnt_plan.evaluate.bench.latency.predict_latency` returns, or its JSON (string agent counts)
    :param path: the figure to write (``style.FORMATS``)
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
            require(timing, ("median_ms", "p95_ms"), what)
            try:
                agents = int(count)  # an int from predict_latency, a string once through JSON
            except (TypeError, ValueError):
                raise ValueError(f"{name}: the agent count {count!r} is not an integer") from None
            number(agents, f"{name}: the agent count", positive=True)
            rows.append((agents, *(number(timing[key], f"{key} of {what}", positive=True) for key in ("median_ms", "p95_ms"))))
        counts, median, p95 = (np.array(column) for column in zip(*sorted(rows)))
        counts_seen.update(counts.tolist())
        (line,) = ax.plot(counts, median, marker="o", color=colors[name])
        band = ax.fill_between(counts, median, p95, color=colors[name], alpha=0.25, linewidth=0)
        handles.append((band, line))  # one legend entry draws both
        labels.append(SERIES_LABELS.get(name, name))
    budget_line(ax, PREDICT_BUDGET_MS, f"{PREDICT_BUDGET_MS:g} ms budget")
    handles.append(ax.get_lines()[-1])
    labels.append(f"{PREDICT_BUDGET_MS:g} ms budget")
    log_ms_axis(ax)
    ax.set_xscale("log", base=2)
    ax.set_xticks(sorted(counts_seen), [str(c) for c in sorted(counts_seen)])
    ax.xaxis.set_minor_locator(NullLocator())
    ax.set_xlabel("agents predicted in one call")
    ax.set_ylabel("predict() latency (ms)")
    # Below the axes: the lines span the whole frame, so any corner would cover one.
    ax.legend(handles, labels, title="line: median, band: up to p95", ncols=2, title_fontsize=8, **LEGEND_BELOW)
    repeats = {int(t.get("count", t.get("repeats", 0))) for table in series.values() for t in table.values()} - {0}  # "repeats" before issue 33
    details = [f"{result['scene_agents']}-agent highway scene" if "scene_agents" in result else None,
               f"{'/'.join(map(str, sorted(repeats)))} calls per point" if repeats else None,
               str(result.get("machine", "machine not recorded"))]  # fmt: skip
    ax.set_title("predict() latency", loc="left", fontsize=11)
    caption(ax, ", ".join(d for d in details if d))
    return save_figure(figure, path)


def qp_solver_figure(result: dict, path: str | Path) -> Path:
    """Solve time per QP solver, as box plots on a log axis.

    Input: what ``tnt_plan.evaluate.bench.qp.qp_benchmark`` returns (``tnt-plan bench qp --json``)::

        {"solvers": {"osqp": {"times_ms": [1.2, 0.9, ...]}, "qpsolvers:piqp": {"times_ms": [...]}},
         "machine": {"cpu_model": "...", "cpu_count": 2, ...}}

    Other keys are ignored; ``machine`` may also be plain text.

    :param result: per-solver lists of solve times in milliseconds, and the machine they ran on
    :param path: the figure to write (``style.FORMATS``)
    :return: ``path``
    """
    require(result, ("solvers",), "the QP benchmark result")
    solvers = result["solvers"]
    if not isinstance(solvers, dict) or not solvers:
        raise ValueError("the QP benchmark result has no solvers")
    samples = []
    for name, entry in solvers.items():
        require(entry, ("times_ms",), f"solver {name!r}")
        times = entry["times_ms"]
        if not isinstance(times, (list, tuple, np.ndarray)) or len(times) == 0:
            raise ValueError(f"solver {name!r}: times_ms must be a non-empty list")
        samples.append(np.array([number(t, f"a solve time of {name!r}", positive=True) for t in times]))
    names = list(solvers)
    figure, axes = new_figure(1, 1, (max(6, 1.3 * len(names) + 3), 4.5))
    ax = axes[0, 0]
    boxes(ax, np.arange(len(names)), samples, [f"C{i}" for i in range(len(names))], 0.5)
    for x, times in enumerate(samples):
        ax.annotate(f"{np.median(times):.3g}", (x + 0.3, np.median(times)), fontsize=8, va="center")
    log_ms_axis(ax)
    ax.set_xticks(np.arange(len(names)), [f"{n}\n({len(s)} solves)" for n, s in zip(names, samples)])
    ax.set_xlim(-0.6, len(names) - 0.4)
    ax.set_ylabel("solve time (ms)")
    ax.set_title("QP solve time", loc="left", fontsize=11)
    ax.set_xlabel("box 25–75 %, whiskers 5–95 %, dots: solves, number: median (ms)", fontsize=8)
    machine = result.get("machine", "machine not recorded")
    if isinstance(machine, dict):
        machine = f"{machine.get('cpu_model', machine.get('processor', '?'))}, {machine.get('cpu_count', '?')} cores"
    caption(ax, f"{result.get('qps', len(samples[0]))} recorded closed-loop QPs, {machine}")
    return save_figure(figure, path)
