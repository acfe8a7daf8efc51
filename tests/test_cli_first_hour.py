"""What a new user meets first (issue 34): outputs into folders that do not exist yet, Ctrl-C, bad weights."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tnt_plan.cli import main

ROOT = Path(__file__).parents[1]


def test_drive_json_into_a_missing_folder_is_written(tmp_path, capsys):
    out = tmp_path / "runs" / "new" / "merge.json"
    assert main(["drive", "--scenario", "merge", "--predictor", "none", "--episodes", "1", "--quiet", "--json", str(out)]) == 0
    assert json.loads(out.read_text())["aggregate"]["episodes"] == 1
    assert not Path(f"{out}.partial").exists()
    summary = {line.split()[0]: line.split(None, 1)[1] for line in capsys.readouterr().out.splitlines()[1:]}
    assert summary["mean_speed"].endswith(" m/s") and summary["completion_rate"].endswith(" %")
    assert summary["planner_time_median"].endswith(" ms, Driver.act: prediction + plan")
    assert summary["plan_time_median"].endswith(" ms, plan without prediction")


def test_corrupt_weights_are_one_line_with_no_unsafe_advice_and_leave_nothing(tmp_path, capsys):
    import numpy as np

    from predictor import TNT

    weights = tmp_path / "random.pt"
    for seed in range(40):  # torch's safe unpickler fails on random bytes in many ways; each is "corrupt"
        weights.write_bytes(np.random.default_rng(seed).bytes(300))
        with pytest.raises(ValueError, match="corrupt or not a tnt-plan weights file: not a torch archive"):
            TNT.load(weights)
    out = tmp_path / "runs" / "r.json"
    assert main(["drive", "--scenario", "merge", "--episodes", "1", "--weights", str(weights), "--quiet", "--json", str(out)]) == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and "corrupt or not a tnt-plan weights file" in error and "not a torch archive" in error
    assert "weights_only" not in error
    assert not (tmp_path / "runs").exists(), "a run that fails before its first episode leaves no .partial behind"


def test_ctrl_c_prints_one_line_exits_130_and_the_run_resumes(tmp_path):
    out = tmp_path / "runs" / "merge.json"
    partial = Path(f"{out}.partial")
    def drive(seed: int, episodes: int) -> list[str]:
        return [sys.executable, "-m", "tnt_plan.cli", "drive", "--scenario", "merge", "--predictor", "cv", "--seed", str(seed),
                "--episodes", str(episodes), "--workers", "2", "--json", str(out)]  # fmt: skip

    env = dict(os.environ, SDL_VIDEODRIVER="offscreen")
    # The child starts with Ctrl-C's default action, as a shell's foreground job does: a process that ignores SIGINT
    # (a test runner's worker may) would hand that on through exec, and Python then never raises KeyboardInterrupt.
    proc = subprocess.Popen(drive(0, 20) + ["--quiet"], cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # fmt: skip
    deadline = time.monotonic() + 240
    while not (partial.exists() and partial.read_text().endswith("\n")):
        assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read() if proc.poll() is not None else "no episode in 240 s"
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGINT)  # as Ctrl-C does: the whole process group, the pool's workers too
    _, error = proc.communicate(timeout=120)
    assert proc.returncode == 130
    assert error.strip().splitlines() == ["tnt-plan drive: interrupted; the same command resumes where it stopped"]
    finished = [json.loads(line) for line in partial.read_text().splitlines()]
    assert finished and all(record["seed"] in range(20) for record in finished)
    # The finished episodes are kept: asking for the first of them drives nothing new.
    first = min(record["seed"] for record in finished)
    done = subprocess.run(drive(first, 1) + ["--quiet"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "resuming: 1 of 1 episodes already driven" in done.stdout


def test_every_option_of_every_command_has_help_and_shows_its_default():
    import argparse

    from tnt_plan.cli import build_parser

    def options(parser, name):
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for command, sub in action.choices.items():
                    yield from options(sub, f"{name} {command}")
            elif action.dest != "help":
                yield name, action, parser

    seen = 0
    for name, action, parser in options(build_parser(), "tnt-plan"):
        assert action.help, f"{name} {action.option_strings or action.dest} has no help"
        shown = parser.format_help()
        if action.option_strings and action.default not in (None, False, [], argparse.SUPPRESS) and "(default" not in action.help:
            assert f"(default: {action.default})" in " ".join(shown.split()), f"{name} {action.option_strings} hides its default"
        seen += 1
    assert seen > 100


def test_a_planner_horizon_tnt_cannot_cover_is_refused_in_one_line(tmp_path, capsys):
    out = tmp_path / "r.json"
    assert main(["drive", "--scenario", "merge", "--episodes", "1", "--set", "horizon=40", "--quiet", "--json", str(out)]) == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and "PlannerConfig.horizon is 40 steps but predictor TNT forecasts 30" in error
    assert not out.exists() and not Path(f"{out}.partial").exists()
