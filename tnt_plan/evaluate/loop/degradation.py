"""Degradation curves: how the closed loop holds up as perception and prediction faults grow.

A sweep is a grid of cells, one per (scenario, predictor, fault level); each cell is one
``tnt-plan drive --json`` report (``tnt-plan bench faults`` runs them, resuming where it stopped).
Every fault axis is varied alone from the clean run, and two combined cells (noise with dropout)
carry the goals of issue 13:

- no episode ends the process (the sweep finishing says so: an episode's exception ends it);
- at 0.5 m noise and dropout 0.1, TNT-MPC has no more collisions than in its own clean run;
- at 1.0 m noise and dropout 0.3, TNT-MPC stays within 5 points of its own clean collision rate;
- latency shifted to now (``align_latency``) beats latency used as if fresh.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

from tnt_plan.evaluate.loop.drive_cell import DriveCell, drive_cell
from tnt_plan.evaluate.loop.faults import FaultSettings
from tnt_plan.evaluate.report.drive_reports import load_report


@dataclass(frozen=True)
class FaultLevel:
    """One column of the sweep: a name for files and tables, and the faults it injects."""

    name: str
    faults: FaultSettings = field(default_factory=FaultSettings)


def _level(name: str, **faults) -> FaultLevel:
    return FaultLevel(name, FaultSettings(**faults))


# In the order they run: the clean run and the goals' cells first, so a sweep cut short has them.
LEVELS = (
    _level("clean"),
    _level("noise0.5+drop0.1", position_noise=0.5, dropout=0.1),
    _level("noise1.0+drop0.3", position_noise=1.0, dropout=0.3),
    _level("noise0.2", position_noise=0.2),
    _level("noise0.5", position_noise=0.5),
    _level("noise1.0", position_noise=1.0),
    _level("drop0.1", dropout=0.1),
    _level("drop0.3", dropout=0.3),
    _level("latency1", latency=1),
    _level("latency3", latency=3),
    _level("latency1-ignored", latency=1, align_latency=False),
    _level("latency3-ignored", latency=3, align_latency=False),
    _level("failure0.2", predictor_failure=0.2),
)
LEVEL_NAMES = tuple(level.name for level in LEVELS)
# The curves: each varies one setting from the clean run (x values, the levels along it).
CURVES = {
    "position noise sigma [m]": ((0.0, 0.2, 0.5, 1.0), ("clean", "noise0.2", "noise0.5", "noise1.0")),
    "dropout probability": ((0.0, 0.1, 0.3), ("clean", "drop0.1", "drop0.3")),
    "latency [steps], shifted to now": ((0, 1, 3), ("clean", "latency1", "latency3")),
    "latency [steps], used as if fresh": ((0, 1, 3), ("clean", "latency1-ignored", "latency3-ignored")),
    "predictor failure probability": ((0.0, 0.2), ("clean", "failure0.2")),
}


def level(name: str) -> FaultLevel:
    for candidate in LEVELS:
        if candidate.name == name:
            return candidate
    raise ValueError(f"unknown fault level {name!r}; known levels: {', '.join(LEVEL_NAMES)}")


def report_path(work: Path, scenario: str, predictor: str, level_name: str) -> Path:
    """Where the cell's ``drive --json`` report goes."""
    return Path(work) / f"{scenario}_{predictor}_{level_name}.json"


def drive_sweep(cells, work: Path, episodes: int, seed: int, *, planner: dict, fault_seed: int = 0, tracker: bool = True,
                weights: str | None = None, workers: int = 1, engine: str = "local", address: str | None = None, quiet: bool = False,
                command: str = "") -> None:  # fmt: skip
    """Drive each (level, scenario, predictor) cell whose report in ``work`` is missing or short (``drive_cell``); a held
    report of other settings is refused, so that one sweep's folder never mixes two."""
    for number, (lv, scenario, predictor) in enumerate(cells, 1):
        path = report_path(work, scenario, predictor, lv.name)
        cell = DriveCell(scenario, "mpc", predictor, weights, replace(lv.faults, seed=fault_seed), tracker=tracker, planner=planner)
        if path.exists():
            held = load_report(path)
            if DriveCell.identity_of(held) != cell.identity():
                raise ValueError(f"{path} was driven with other settings (tracker, weights, faults or planner); give this sweep another --work")
            if len(held["episodes"]) >= episodes:
                continue
        if not quiet:
            print(f"[{number}/{len(cells)}] {scenario} MPC + {predictor}, {lv.name}", flush=True)
        drive_cell(cell, episodes, seed, out=path, workers=workers, progress=False, engine=engine, address=address, command=command)


def _cells(reports: Sequence[dict]) -> dict[tuple[str, str, str], dict]:
    """{(scenario, predictor, level name): aggregate} of the reports, each matched to its level by its faults."""
    by_faults = {tuple(sorted(lv.faults.to_dict().items())): lv.name for lv in LEVELS}
    cells = {}
    for report in reports:
        faults = {**FaultSettings().to_dict(), **report.get("faults", {})}
        name = by_faults.get(tuple(sorted(faults.items())))
        if name is None:
            raise ValueError(f"a {report['scenario']}/{report['predictor']} report has faults of no sweep level: {faults}")
        key = (report["scenario"], report["predictor"], name)
        if key in cells:
            raise ValueError(f"two reports for the cell {'/'.join(key)}")
        cells[key] = report["aggregate"]
    return cells


def degradation_table(reports: Sequence[dict]) -> str:
    """A markdown table: a row per scenario and predictor, a column per level; collisions in % of the
    cell's episodes, off-road after a slash where any, the episode count in brackets where a cell has
    fewer than the most."""
    cells = _cells(reports)
    rows = sorted({(s, p) for s, p, _ in cells}, key=lambda r: (r[0], r[1] != "tnt", r[1]))
    levels = [name for name in LEVEL_NAMES if any((s, p, name) in cells for s, p in rows)]
    most = max(a["episodes"] for a in cells.values())
    lines = ["| scenario | MPC + | " + " | ".join(levels) + " |", "|---|---|" + "---|" * len(levels)]
    for scenario, predictor in rows:
        entries = []
        for name in levels:
            a = cells.get((scenario, predictor, name))
            if a is None:
                entries.append("-")
                continue
            text = f"{100 * a['collision_rate']:.0f} %"
            if a["off_road_rate"]:
                text += f" / {100 * a['off_road_rate']:.0f} %"
            if a["episodes"] < most:
                text += f" ({a['episodes']})"
            entries.append(text)
        lines.append(f"| {scenario} | {predictor} | " + " | ".join(entries) + " |")
    return "\n".join(lines)


def goals(reports: Sequence[dict], predictor: str = "tnt") -> list[dict]:
    """Issue 13's goals, checked per scenario on the measured rates (cells not measured are left out)."""
    cells = _cells(reports)
    checks = []
    for scenario in sorted({s for s, p, _ in cells if p == predictor}):
        clean = cells.get((scenario, predictor, "clean"))
        if clean is None:
            continue

        def rate(name, of=predictor):
            a = cells.get((scenario, of, name))
            return None if a is None else a["collision_rate"]

        moderate, heavy = rate("noise0.5+drop0.1"), rate("noise1.0+drop0.3")
        if moderate is not None:
            checks.append({"scenario": scenario, "goal": "noise 0.5 m + dropout 0.1: collisions <= clean",
                           "clean": clean["collision_rate"], "faulty": moderate, "met": moderate <= clean["collision_rate"]})  # fmt: skip
        if heavy is not None:
            checks.append({"scenario": scenario, "goal": "noise 1.0 m + dropout 0.3: collisions <= clean + 5 points",
                           "clean": clean["collision_rate"], "faulty": heavy, "met": heavy <= clean["collision_rate"] + 0.05 + 1e-12})  # fmt: skip
        for steps in (1, 3):
            aligned, ignored = rate(f"latency{steps}"), rate(f"latency{steps}-ignored")
            if aligned is not None and ignored is not None:
                checks.append({"scenario": scenario, "goal": f"latency {steps}: shifted to now <= used as if fresh",
                               "clean": ignored, "faulty": aligned, "met": aligned <= ignored})  # fmt: skip
    return checks


PREDICTOR_STYLES = {"tnt": ("-", "o", "full"), "cv": ("--", "s", "none")}  # line, marker, fill: told apart in grey too
OTHER_STYLE = (":", "^", "full")  # any other predictor


def degradation_figure(reports: Sequence[dict], path: str | Path) -> Path:
    """Collision rate against each fault axis: a panel per curve, a line per scenario (colour) and predictor
    (line and marker), each point with its 95 % Wilson interval. The series of a panel are set a little apart
    along x, so that lines at the same rate (several at 0 %) do not hide one another."""
    from matplotlib.lines import Line2D

    from tnt_plan.evaluate.report.plots import new_figure, save_figure, wilson_interval

    cells = _cells(reports)
    rows = sorted({(s, p) for s, p, _ in cells}, key=lambda r: (r[0], r[1]))
    scenarios = sorted({s for s, _ in rows})
    predictors = sorted({p for _, p in rows}, key=lambda p: (p not in PREDICTOR_STYLES, p))
    figure, axes = new_figure(1, len(CURVES), (3.3 * len(CURVES), 3.6), sharey=True)
    for panel, (title, (xs, names)) in zip(axes[0], CURVES.items()):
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
                           color=colour, linestyle=line, marker=marker, fillstyle=fill, markersize=5, capsize=2, elinewidth=0.8, linewidth=1.4)  # fmt: skip
        panel.set_title(title, fontsize=9)
        panel.set_xticks(range(len(xs)), [f"{x:g}" for x in xs])
        panel.set_xlim(-0.4, len(xs) - 0.6)
        panel.grid(alpha=0.3)
    axes[0, 0].set_ylabel("collisions [% of episodes]")
    episodes = sorted({int(a["episodes"]) for a in cells.values()})
    figure.suptitle(f"Collisions under faults: {'/'.join(map(str, episodes))} episodes a point, bars their 95 % Wilson interval", fontsize=9)
    colours = [Line2D([], [], color=f"C{i}", linewidth=6, label=s) for i, s in enumerate(scenarios)]
    styles = []
    for predictor in predictors:
        line, marker, fill = PREDICTOR_STYLES.get(predictor, OTHER_STYLE)
        styles.append(Line2D([], [], color="0.2", linestyle=line, marker=marker, fillstyle=fill, label=f"MPC + {predictor}"))
    figure.legend(handles=colours + styles, loc="outside lower center", ncol=len(colours) + len(styles), fontsize=8, handlelength=3.5)
    return save_figure(figure, path)
