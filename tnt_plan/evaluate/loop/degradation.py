"""Degradation curves: how the closed loop holds up as perception and prediction faults grow.

A sweep is a grid of cells, one per (scenario, predictor, fault level); each cell is one
``tnt-plan drive --json`` report (``tnt-plan bench faults`` runs them, resuming where it stopped).
Every fault axis is varied alone from the clean run, and two combined cells (noise with dropout)
carry the goals of issue 13:

- no episode ends the process (the sweep finishing says so: an episode's exception ends it);
- at 0.5 m noise and dropout 0.1, TNT-MPC has no more collisions than in its own clean run;
- at 1.0 m noise and dropout 0.3, TNT-MPC stays within 5 points of its own clean collision rate;
- latency shifted to now (``align_latency``) beats latency used as if fresh.

Here: the levels, the sweep's runner (``drive_sweep``), the goals' checks and the summary ``fault-sweep --json``
writes. Its table and goal lines are ``tnt_plan.evaluate.report.degradation``'s, its figure
``tnt_plan.evaluate.report.plots.closed_loop.degradation_figure``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

from tnt_plan.evaluate.loop.drive_cell import DriveCell, drive_cell
from tnt_plan.evaluate.loop.faults import FaultSettings
from tnt_plan.evaluate.loop.reports import load_report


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
                command: str = "") -> list[dict]:  # fmt: skip
    """Drive each (level, scenario, predictor) cell whose report in ``work`` is missing or short (``drive_cell``); a held
    report of other settings is refused, so that one sweep's folder never mixes two.

    :return: the cells' reports, in the order of ``cells``
    """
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
    return [load_report(report_path(work, scenario, predictor, lv.name)) for lv, scenario, predictor in cells]


def cells_of(reports: Sequence[dict]) -> dict[tuple[str, str, str], dict]:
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


def goals(reports: Sequence[dict], predictor: str = "tnt") -> list[dict]:
    """Issue 13's goals, checked per scenario on the measured rates (cells not measured are left out)."""
    cells = cells_of(reports)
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


def summary(reports: Sequence[dict], checks: list[dict], *, command: str, episodes: int, seed: int, fault_seed: int, tracker: bool) -> dict:
    """What ``fault-sweep --json`` writes: the sweep's settings, the goals' ``checks`` and each cell's faults and aggregate."""
    cells = [{"scenario": r["scenario"], "predictor": r["predictor"], "faults": r["faults"], "aggregate": r["aggregate"]} for r in reports]
    return {"command": command, "episodes": episodes, "seed": seed, "fault_seed": fault_seed, "goals": checks, "tracker": tracker, "cells": cells}
