"""One drive cell: the episodes of a (scenario, policy, predictor, weights, faults, tracker, planner config), resumable.

``drive_cell`` is what ``tnt-plan drive`` and ``tnt-plan fault-sweep`` run. With a report path it
appends each finished episode to ``OUT.partial`` and resumes from there after an interrupt; it
extends a finished report of the same cell with the seeds it lacks and refuses one of another cell
(the identity: ``DriveCell.identity``); it writes the report without wall-clock timings, and the
timings beside it (``reports.write_report``).
"""

from __future__ import annotations

import functools
import hashlib
import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from tnt_plan.evaluate.loop.aggregate import aggregate
from tnt_plan.evaluate.loop.closed_loop import EpisodeTask, Frames, iter_episodes, tnt_weights_file
from tnt_plan.evaluate.loop.faults import FaultSettings
from tnt_plan.evaluate.loop.reports import load_report, load_traces, traces_path, write_report
from tnt_plan.evaluate.timing import machine_summary
from tnt_plan.io import write_atomic


# What a report's episodes hold. 2 (issue 40): "completed" is arrival where the scenario has a goal (it counted timed-out
# intersection episodes before), with "arrived" and "time_to_arrive", and the TTC is nuPlan's, bounded. A report of an
# older format (none recorded: 1) is not extended with episodes of this one: their figures would mix two definitions.
REPORT_FORMAT = 2


def weights_digest(predictor: str | None, weights: str | Path | None) -> str | None:
    """The first 16 hex digits of the sha256 of the TNT weights a run uses (None for other predictors),
    so that a report says which model drove it and is never extended with another's episodes."""
    if predictor != "tnt":
        return None
    from predictor.tnt import read_weights

    path = tnt_weights_file(weights)
    read_weights(path)  # a corrupt file is refused before the first episode, not in every worker
    return hashlib.sha256(path.read_bytes()).hexdigest()[:16]


def recorded_planner_config(report: dict) -> dict:
    """The PlannerConfig a drive report was driven with, as a dict. Reports from before the config was recorded
    (issue 33) name only their tree; the rest was the defaults of their time, taken as today's. One from before
    ``condition_forecasts`` reads as conditioned (the default): its predictors ignored ``Scene.ego_plan``, so they
    drove as they would now given it, and a default drive extends it while an ``--unconditioned`` one is refused."""
    from planner import PlannerConfig, TreeSettings

    if "planner_config" in report:
        return PlannerConfig.from_dict(_moved_settings(report["planner_config"])).to_dict()
    return PlannerConfig(max_branches=report.get("max_branches", 1), tree=TreeSettings(risk=report.get("risk", 0.0))).to_dict()


# Settings that moved between parts since reports recorded their config: (old part, new part, field).
MOVED_SETTINGS = (("lanes", "junction", "entry_lookahead"),)  # issue 42: the junction owns its thresholds


def _moved_settings(config: dict) -> dict:
    """A recorded config with each moved setting under its part of today (``MOVED_SETTINGS``)."""
    config = {part: dict(value) if isinstance(value, dict) else value for part, value in config.items()}
    for old, new, name in MOVED_SETTINGS:
        if isinstance(config.get(old), dict) and name in config[old]:
            config.setdefault(new, {}).setdefault(name, config[old].pop(name))
    return config


@dataclass(frozen=True)
class DriveCell:
    """What a drive report holds the episodes of.

    :param scenario: a ``tnt_plan.highway.SCENARIOS`` name
    :param policy: "mpc" or "idm" (highway-env's own ego; its predictor is then "none")
    :param predictor: the MPC's predictor ("tnt", "cv", "oracle", "none")
    :param weights: TNT weights file (None: the shipped ones)
    :param faults: what goes wrong in the planner's inputs
    :param tracker: noisy or missed detections reach the planner through a tracker
    :param planner: the MPC's ``PlannerConfig.to_dict()`` ({}: the defaults)
    """

    scenario: str
    policy: str = "mpc"
    predictor: str = "tnt"
    weights: str | None = None
    faults: FaultSettings = field(default_factory=FaultSettings)
    tracker: bool = True
    planner: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        from planner import PlannerConfig

        if self.policy == "idm":
            object.__setattr__(self, "predictor", "none")
        object.__setattr__(self, "planner", PlannerConfig.from_dict(self.planner).to_dict())  # a bad config fails here, not in a worker

    @functools.cached_property
    def weights_sha256(self) -> str | None:
        """The digest of the TNT weights the cell drives with (``weights_digest``; None without TNT), read once."""
        return weights_digest(self.predictor if self.policy == "mpc" else None, self.weights)

    def identity(self) -> tuple:
        return (self.scenario, self.policy, self.predictor, self.weights, self.weights_sha256, self.faults.to_dict(), self.tracker, self.planner)

    @staticmethod
    def identity_of(report: dict) -> tuple:
        """The identity of the cell a report holds (older reports: the defaults of the fields they lack)."""
        return (report["scenario"], report["policy"], report["predictor"], report.get("weights"), report.get("weights_sha256"),
                report.get("faults", FaultSettings().to_dict()), report.get("tracker", True), recorded_planner_config(report))  # fmt: skip


def resume_partial(partial: Path) -> dict[int, dict]:
    """The episodes a drive finished before it was stopped: {seed: record}.

    A last line cut short is the write the process was killed in: dropped (and the file rewritten
    without it, so that appending goes on from a whole line). A broken line before it is corruption.
    """
    try:
        lines = [line for line in partial.read_text().splitlines() if line.strip()]
    except (OSError, UnicodeDecodeError) as error:
        raise ValueError(f"{partial} is not readable ({error}); delete it to rerun its episodes") from None
    records = {}
    for number, line in enumerate(lines, 1):
        try:
            record = json.loads(line)
            records[int(record["seed"])] = record
        except (json.JSONDecodeError, TypeError, KeyError, ValueError) as error:
            if number < len(lines):
                raise ValueError(f"{partial} line {number} is corrupt ({error}); delete the file to rerun its episodes") from None
            kept = "".join(line + "\n" for line in lines[:-1])
            write_atomic(partial, lambda handle: handle.write(kept.encode()))
    return records


def _append_line(path: Path, line: str) -> None:
    """One finished episode onto OUT.partial, made with its folder on the first: a run that fails before
    its first episode leaves nothing behind, and one that fails after leaves what it finished."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as sink:
        sink.write(line + "\n")


def episode_name(cell: DriveCell, seed: int) -> str:
    """The name ``drive_cell`` gives the episode of seed ``seed`` of ``cell`` (its video's, in a folder of them)."""
    return f"{cell.scenario}_{cell.policy}_{cell.predictor}_{seed}"


def drive_cell(
    cell: DriveCell, episodes: int, seed: int, *, out: Path | None = None, workers: int = 1, video: Callable[[str], Frames] | None = None,
    progress: bool = True, engine: str = "local", address: str | None = None, command: str = "", on_resume=None,
) -> dict:  # fmt: skip
    """Drive seeds ``seed .. seed + episodes - 1`` of ``cell``; the report (written to ``out`` when given).

    :param video: each episode's frame callback, given the episode's name (``episode_name``)
        (``tnt_plan.evaluate.report.episode_video.VideoFolder``: one video per episode in a folder)
    :param on_resume: called with (episodes already driven, episodes to go) when a run resumes
    :return: the report: the cell, ``aggregate`` and ``episodes`` (timings and traces included)
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    digest = cell.weights_sha256  # reads and checks the weights before the first episode
    tasks = [
        EpisodeTask(cell.scenario, seed + i, cell.policy, cell.predictor, faults=cell.faults, tracker=cell.tracker, planner=cell.planner,
                    video=video(episode_name(cell, seed + i)) if video else None)  # fmt: skip
        for i in range(episodes)
    ]
    # Finished episodes are appended to OUT.partial, so an interrupted sweep resumes where it stopped,
    # and a finished OUT of the same cell is extended, not rerun (delete OUT after changing the code).
    partial = Path(f"{out}.partial") if out else None
    done = {}
    if out and Path(out).exists():
        previous = load_report(Path(out))
        if DriveCell.identity_of(previous) != cell.identity():
            raise ValueError(f"{out} holds another cell {previous['scenario']}/{previous['policy']}/"
                             f"{previous['predictor']} (or other weights, faults or planner settings); choose another --json or delete it")  # fmt: skip
        if previous.get("format", 1) != REPORT_FORMAT:
            raise ValueError(f"{out} was written in report format {previous.get('format', 1)}, before this one ({REPORT_FORMAT}: "
                             "arrival and a bounded TTC, issue 40); delete it to drive its episodes again")  # fmt: skip
        traces = load_traces(Path(out)) if traces_path(Path(out)).exists() else {}  # an extended report keeps its traces
        done = {record["seed"]: {**record, **({"trace": traces[str(record["seed"])]} if str(record["seed"]) in traces else {})}
                for record in previous["episodes"]}  # fmt: skip
    if partial and partial.exists():
        resumed = resume_partial(partial)
        if any("arrived" not in record for record in resumed.values()):
            raise ValueError(f"{partial} holds episodes driven before report format {REPORT_FORMAT} (issue 40); delete it to drive them again")
        done.update(resumed)
    todo = [t for t in tasks if t.seed not in done]
    if len(todo) < len(tasks) and on_resume is not None:
        on_resume(len(tasks) - len(todo), len(todo))
    for result in iter_episodes(todo, workers=workers, weights=cell.weights, progress=progress, engine=engine, address=address):
        done[result["seed"]] = result
        if partial:
            _append_line(partial, json.dumps(result))
    results = [done[t.seed] for t in tasks]
    report = {
        "format": REPORT_FORMAT,
        "command": command,
        "machine": machine_summary(),
        "scenario": cell.scenario, "policy": cell.policy, "predictor": cell.predictor, "weights": cell.weights,
        "weights_sha256": digest, "faults": cell.faults.to_dict(),
        "tracker": cell.tracker, "max_branches": cell.planner["max_branches"], "risk": cell.planner["tree"]["risk"],
        "condition_forecasts": cell.planner["condition_forecasts"], "planner_config": cell.planner,
        "aggregate": aggregate(results), "episodes": results,
    }  # fmt: skip
    if out:
        write_report(out, report)
        partial.unlink(missing_ok=True)
    return report
