"""Nothing lost: a long command killed (SIGKILL) part-way and run again ends with the outputs of an uninterrupted run.

Byte for byte for the episode files; the manifest and the drive report hold wall-clock timings
(generation speed, planner time, real-time factor), so those fields alone are left out of the comparison.
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

TIMINGS = {"generation_seconds", "windows_per_second", "planner_time_median", "planner_time_p99", "real_time_factor", "command"}


def tnt_plan(*args: str) -> list[str]:
    return [sys.executable, "-c", "import sys; from tnt_plan.cli import main; sys.exit(main(sys.argv[1:]))", *map(str, args)]


def kill_when(command: list[str], ready, timeout: float = 120.0) -> None:
    """Start ``command``, SIGKILL it as soon as ``ready()`` holds (fail if it finishes or times out first)."""
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env={**os.environ, "SDL_VIDEODRIVER": "offscreen"})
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


def without_timings(value):
    if isinstance(value, dict):
        return {k: without_timings(v) for k, v in value.items() if k not in TIMINGS}
    if isinstance(value, list):
        return [without_timings(v) for v in value]
    return value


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
    manifest = [without_timings(json.loads((folder / "manifest.json").read_text())) for folder in (killed, whole)]
    manifest[0].pop("generated_episodes"), manifest[1].pop("generated_episodes")  # how many this run wrote: fewer after the kill
    assert manifest[0] == manifest[1]


def test_drive_killed_and_rerun_reports_the_same_episodes(tmp_path):
    def args(out: Path) -> list[str]:
        return ["drive", "--scenario", "merge", "--episodes", "3", "--seed", "7", "--predictor", "cv", "--quiet", "--json", out]

    killed, whole = tmp_path / "killed.json", tmp_path / "whole.json"
    partial = Path(f"{killed}.partial")
    kill_when(tnt_plan(*args(killed)), lambda: partial.exists() and partial.read_text().count("\n") >= 1)
    assert not killed.exists()
    subprocess.run(tnt_plan(*args(killed)), check=True, capture_output=True)
    subprocess.run(tnt_plan(*args(whole)), check=True, capture_output=True)
    reports = [without_timings(json.loads(path.read_text())) for path in (killed, whole)]
    assert reports[0]["episodes"] == reports[1]["episodes"] and len(reports[0]["episodes"]) == 3
    assert reports[0]["aggregate"] == reports[1]["aggregate"]
