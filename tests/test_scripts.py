"""The validation-split diagnostics in scripts/, run as BENCHMARKS.md runs them, on a tiny model and one episode."""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from predictor import TNTConfig
from predictor.tnt import TNT
from predictor.train import evaluate
from test_kill_resume import tnt_plan
from predictor.data import windows_training_set
from tnt_plan.highway.dataset import WindowDataset

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


@pytest.fixture(scope="module")
def folder_and_weights(tmp_path_factory):
    root = tmp_path_factory.mktemp("scripts")
    generate = tnt_plan("generate", "--scenario", "u-turn", "--episodes", "1", "--seed", "3", "--quiet", "--out", root / "val")
    subprocess.run(generate, check=True, capture_output=True)
    weights = root / "tiny.pt"
    TNT(weights=None, config=TNTConfig(hidden=16, candidate_heading=True)).save(weights)
    return root / "val", weights


def script(name: str, *args) -> str:
    run = subprocess.run([sys.executable, str(SCRIPTS / name), *map(str, args)], check=True, capture_output=True, text=True)
    return run.stdout


def test_validation_by_folder_reports_trainings_own_figures(folder_and_weights, tmp_path):
    folder, weights = folder_and_weights
    out = tmp_path / "by_folder.json"
    script("validation_by_folder.py", "--weights", weights, "--data", folder, "--json", out)
    rows = json.loads(out.read_text())[str(weights)]
    model = TNT(weights)
    expected = evaluate(model, windows_training_set(WindowDataset.for_predictor(folder, model.config), model.config, stride=5, max_windows=20000, progress=False))
    assert set(rows) == {str(folder), "all"}
    for key in ("min_fde_k6", "miss_rate_k6", "min_fde_k1"):
        assert rows[str(folder)][key] == pytest.approx(expected[key]) and rows["all"][key] == pytest.approx(expected[key])


def test_nms_sweep_at_the_models_own_threshold_gives_trainings_figures(folder_and_weights, tmp_path):
    folder, weights = folder_and_weights
    out = tmp_path / "sweep.json"
    model = TNT(weights)
    own = model.config.nms_threshold
    script("nms_sweep.py", "--weights", weights, "--data", folder, "--thresholds", "0", own, "--json", out)
    rows = json.loads(out.read_text())["folders"][str(folder)]["thresholds"]
    assert set(rows) == {"0.0", str(float(own))}
    expected = evaluate(model, windows_training_set(WindowDataset.for_predictor(folder, model.config), model.config, stride=5, max_windows=20000, progress=False))
    assert rows[str(float(own))]["min_fde"] == pytest.approx(expected["min_fde_k6"])
    assert rows[str(float(own))]["miss_rate"] == pytest.approx(expected["miss_rate_k6"])
    command = [sys.executable, str(SCRIPTS / "nms_sweep.py"), "--weights", weights, "--data", folder, "--thresholds", "-1"]
    bad = subprocess.run(list(map(str, command)), capture_output=True, text=True)
    assert bad.returncode != 0 and "thresholds must be finite and >= 0" in bad.stderr


def test_miss_breakdown_never_has_the_six_closer_than_all_m(folder_and_weights):
    folder, weights = folder_and_weights
    text = script("miss_breakdown.py", "--weights", weights, "--data", folder, "--centre", "0", "0")
    pattern = r"candidate ([\d.]+) %, stage-1 target ([\d.]+) %, stage-2 trajectory ([\d.]+) %, selected K=6 ([\d.]+) %"
    shares = re.search(pattern, text)
    assert shares, text
    _, _, trajectory, selected = map(float, shares.groups())
    assert selected >= trajectory  # the six are a subset of the M trajectories
    assert "start within 30 m of the centre" in text and "stage-1 probability within 3 m" in text


def test_episode_bootstrap_of_a_file_against_itself_is_zero(folder_and_weights, tmp_path):
    folder, weights = folder_and_weights
    out = tmp_path / "bootstrap.json"
    script("episode_bootstrap.py", "--weights", weights, weights, "--data", folder, "--samples", "50", "--json", out)
    report = json.loads(out.read_text())
    model = TNT(weights)
    assert report["windows"] == len(windows_training_set(WindowDataset.for_predictor(folder, model.config), model.config, stride=10, progress=False))
    assert report["min_fde_difference"] == 0 and report["min_fde_interval"] == [0, 0]
    assert report["miss_rate_difference_points"] == 0 and report["miss_rate_interval_points"] == [0, 0]


def test_episode_bootstrap_resamples_whole_episodes():
    import importlib.util

    spec = importlib.util.spec_from_file_location("episode_bootstrap", SCRIPTS / "episode_bootstrap.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    episode = np.repeat([0, 1], [30, 10])
    first, second = np.zeros(40), np.where(episode == 1, 3.0, 0.0)  # the second misses every window of episode 1
    result = module.bootstrap(first, second, episode, samples=400)
    assert result["miss_rate_difference_points"] == pytest.approx(25.0)
    low, high = result["miss_rate_interval_points"]
    # A resample is episodes {0, 0} (MR 0), {0, 1} (25 %) or {1, 1} (100 %, one time in four), never single windows.
    assert low == 0.0 and high == 100.0


def test_the_example_drives_and_writes_its_video(tmp_path):
    """examples/closed_loop.py, the README's first command, on a few steps (CI runs it too, longer)."""
    out = tmp_path / "demo.gif"
    done = subprocess.run([sys.executable, "examples/closed_loop.py", "--out", str(out), "--steps", "3", "--max-branches", "2"],
                          cwd=Path(__file__).resolve().parents[1], capture_output=True, text=True, env={**os.environ, "SDL_VIDEODRIVER": "offscreen"})  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    assert out.stat().st_size > 0 and "3 steps" in done.stdout


def test_tree_trace_sets_the_tree_beside_one_plan():
    """scripts/tree_trace.py on a few highway steps: one row a step, the tree's control against one plan's, summarised."""
    sys.path.insert(0, str(SCRIPTS))
    from tree_trace import summary, trace

    rows = trace("highway", [22], branches=4, steps=8)
    assert len(rows) == 8 and rows[-1]["end"] == {"crashed": False, "arrived": False}
    result = summary(rows)
    assert result["steps"] == 8 and result["episodes"] == 1 and result["by_decision"]["none"]["steps"] == 8
    assert result["tree_steps"] >= 1 and result["branch_counts"]  # the car to the left may cut in from step 1
    assert "branches" not in rows[0] and rows[0]["a_tree"] == rows[0]["a_one"]  # no tree yet: one plan's control, to the bit
    with pytest.raises(ValueError, match="no steps"):
        summary([])


def test_step_profile_times_the_parts_and_asks_the_predictor_as_set():
    """scripts/step_profile.py on three highway steps: every step predicts by default; with predict_every 3 only the
    first does, so the median step spends nothing in predict."""
    sys.path.insert(0, str(SCRIPTS))
    from step_profile import profile

    every = profile("highway", [1000], steps=3)
    assert every["steps"] == 3 and every["parts"]["predict"]["median_ms"] > 0 and every["parts"]["act"]["mean_ms"] > 0
    rarely = profile("highway", [1000], steps=3, settings=("predict_every=3",))
    assert rarely["parts"]["predict"]["median_ms"] == 0 and rarely["parts"]["predict"]["mean_ms"] > 0


def test_predict_fixture_finds_any_bit_that_moved():
    """scripts/predict_fixture.py's comparison, the harness of predictor changes meant to move nothing."""
    sys.path.insert(0, str(SCRIPTS))
    from predict_fixture import compare

    recorded = {"a": np.array([1.0, 2.0]), "b": np.array([3], dtype=np.int64), "gone": np.zeros(1)}
    now = {"a": np.array([1.0, np.nextafter(2.0, 3.0)]), "b": np.array([3], dtype=np.int32), "new": np.zeros(1)}
    problems = compare(recorded, now)
    assert "missing now: gone" in problems and "new: new" in problems
    assert any(p.startswith("a: differs") for p in problems) and any(p.startswith("b: int64(1,) recorded") for p in problems)
    assert compare(recorded, dict(recorded)) == []
