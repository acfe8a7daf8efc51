"""Nothing lost: a long command killed (SIGKILL) part-way and run again ends with the outputs of an uninterrupted run.

Byte for byte for generate's episode files and manifest and for drive's report: wall-clock
figures (generation speed, planner time, real-time factor) live in files of their own
(``generation.json``, ``OUT.timings.json``) and are not compared. Training resumes from its
last finished epoch and ends where an uninterrupted run ends.
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest


def tnt_plan(*args: str) -> list[str]:
    return [sys.executable, "-c", "import sys; from tnt_plan.cli import main; sys.exit(main(sys.argv[1:]))", *map(str, args)]


def kill_when(command: list[str], ready, timeout: float = 120.0, cwd: Path | None = None) -> None:
    """Start ``command``, SIGKILL it as soon as ``ready()`` holds (fail if it finishes or times out first)."""
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env={**os.environ, "SDL_VIDEODRIVER": "offscreen"}, cwd=cwd)
    deadline = time.monotonic() + timeout
    try:
        while not ready():
            if process.poll() is not None:
                pytest.fail("the command finished before it could be killed part-way")
            if time.monotonic() > deadline:
                pytest.fail("the command made no progress to kill it at")
            time.sleep(0.05)
        process.send_signal(signal.SIGKILL)
    finally:
        process.wait()


def test_generate_killed_and_rerun_writes_the_same_files(tmp_path):
    args = ["generate", "--scenario", "u-turn", "--episodes", "4", "--seed", "5", "--quiet", "--out"]
    killed, whole = tmp_path / "killed", tmp_path / "whole"
    kill_when(tnt_plan(*args, killed), lambda: (killed / "episode_00001.npz").exists())
    assert not (killed / "manifest.json").exists() or len(list(killed.glob("episode_*.npz"))) < 4
    subprocess.run(tnt_plan(*args, killed), check=True, capture_output=True)
    subprocess.run(tnt_plan(*args, whole), check=True, capture_output=True)
    files = sorted(p.name for p in whole.glob("episode_*.npz"))
    assert files == sorted(p.name for p in killed.glob("episode_*.npz")) and len(files) == 4
    for name in files:
        assert (killed / name).read_bytes() == (whole / name).read_bytes(), name
    assert not list(killed.glob("*.tmp")), "no half-written file left behind"
    assert (killed / "manifest.json").read_bytes() == (whole / "manifest.json").read_bytes()
    runs = [json.loads((folder / "generation.json").read_text()) for folder in (killed, whole)]
    assert runs[1]["generated_episodes"] == 4 and 0 < runs[0]["generated_episodes"] < 4, "the rerun wrote only what was missing"


def test_drive_killed_and_rerun_writes_the_same_report(tmp_path):
    # The same command in two folders: the report records its command line.
    args = ["drive", "--scenario", "merge", "--episodes", "3", "--seed", "7", "--predictor", "cv", "--quiet", "--json", "report.json"]
    killed, whole = tmp_path / "killed", tmp_path / "whole"
    killed.mkdir(), whole.mkdir()
    partial = killed / "report.json.partial"
    kill_when(tnt_plan(*args), lambda: partial.exists() and partial.read_text().count("\n") >= 1, cwd=killed)
    assert not (killed / "report.json").exists()
    for folder in (killed, whole):
        subprocess.run(tnt_plan(*args), check=True, capture_output=True, cwd=folder)
    report = (killed / "report.json").read_bytes()
    assert report == (whole / "report.json").read_bytes()
    assert len(json.loads(report)["episodes"]) == 3 and not partial.exists()
    timings = json.loads((killed / "report.timings.json").read_text())
    assert sorted(timings["episodes"]) == ["7", "8", "9"] and all(t["planner_time_median"] > 0 for t in timings["episodes"].values())


def test_train_killed_and_rerun_resumes_from_its_last_epoch(tmp_path):
    data, val = tmp_path / "train", tmp_path / "val"
    subprocess.run(tnt_plan("generate", "--scenario", "u-turn", "--episodes", "3", "--seed", "11", "--quiet", "--out", data), check=True, capture_output=True)
    subprocess.run(tnt_plan("generate", "--scenario", "u-turn", "--episodes", "1", "--seed", "12", "--quiet", "--out", val), check=True, capture_output=True)

    def args(out: Path) -> list[str]:
        return ["train", "--data", data, "--val", val, "--out", out, "--epochs", "3", "--threads", "1", "--batch-size", "16", "--quiet"]

    killed, whole = tmp_path / "killed.pt", tmp_path / "whole.pt"
    state = Path(f"{killed}.state")
    kill_when(tnt_plan(*args(killed)), state.exists, timeout=300.0)
    resumed = subprocess.run(tnt_plan(*args(killed)), check=True, capture_output=True, text=True)
    assert "resuming after epoch 1 " in resumed.stdout or "resuming after epoch 2 " in resumed.stdout, resumed.stdout
    subprocess.run(tnt_plan(*args(whole)), check=True, capture_output=True)
    histories = [json.loads(Path(f"{out}.history.json").read_text())["history"] for out in (killed, whole)]
    assert [h["epoch"] for h in histories[0]] == [h["epoch"] for h in histories[1]] == [1, 2, 3]
    final = [h[-1]["val_min_fde_k6"] for h in histories]
    assert abs(final[0] - final[1]) <= 0.01 * final[1], final

    from predictor import TNT

    assert TNT.load(killed).config.num_modes == 6
