"""The two engines of the sweeps: a local process pool and Ray tasks give the same results."""

import importlib.util
import json
import operator
import subprocess
import sys

import numpy as np
import pytest

from tnt_plan.cli import main
from tnt_plan.engines import EngineUnavailable, check_engine, run_jobs

from test_kill_resume import kill_when, tnt_plan


def square_plus(job, shared):
    return job, job * job + shared


@pytest.mark.parametrize("workers", [1, 2])
def test_local_engine_runs_every_job_once(workers):
    results = list(run_jobs(square_plus, range(5), 10, workers=workers))
    assert sorted(results) == [(i, i * i + 10) for i in range(5)]


def test_bad_engine_settings_are_refused():
    with pytest.raises(ValueError, match="unknown engine 'spark'"):
        check_engine("spark")
    with pytest.raises(ValueError, match="needs --engine ray"):
        check_engine("local", address="auto")
    with pytest.raises(ValueError, match="workers must be >= 1"):
        run_jobs(square_plus, [1], 0, workers=0)
    assert list(run_jobs(square_plus, [], 0, engine="local")) == []


def test_ray_missing_gives_a_clear_message(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` then raises ImportError
    with pytest.raises(EngineUnavailable, match=r"pip install 'tnt-plan\[ray\]'"):
        check_engine("ray")
    assert main(["drive", "--scenario", "u-turn", "--episodes", "1", "--predictor", "cv", "--engine", "ray", "--quiet"]) == 2
    assert "needs Ray" in capsys.readouterr().err


needs_ray = pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="Ray is an optional extra: pip install 'tnt-plan[ray]'")


@needs_ray
def test_ray_engine_runs_every_job_once_with_the_shared_value():
    import ray

    # A function Ray's workers can import (they do not see the tests folder).
    results = list(run_jobs(operator.mul, range(6), np.int64(3), engine="ray", workers=2))
    assert sorted(results) == [3 * i for i in range(6)]
    assert not ray.is_initialized(), "the local Ray this call started is shut down"


@needs_ray
def test_a_session_keeps_one_ray_for_several_runs():
    import ray

    from tnt_plan.engines import session

    with session("ray", workers=1):
        assert ray.is_initialized()
        assert list(run_jobs(operator.add, [1], 1, engine="ray")) == [2]
        assert ray.is_initialized(), "run_jobs leaves a Ray it did not start running"
        assert list(run_jobs(operator.add, [2], 1, engine="ray")) == [3]
    assert not ray.is_initialized()


@needs_ray
def test_ray_task_raises_the_original_error():
    with pytest.raises(ZeroDivisionError) as raised:
        list(run_jobs(operator.truediv, [1.0, 2.0], 0.0, engine="ray", workers=1))
    assert type(raised.value) is ZeroDivisionError, "the task's own exception, not Ray's wrapper"


@needs_ray
def test_drive_on_ray_gives_the_local_report_field_by_field(tmp_path):
    """A 4-episode TNT run on a local Ray of 2 CPUs against the process pool: the same per-episode results."""
    args = ["drive", "--scenario", "u-turn", "--episodes", "4", "--seed", "5", "--predictor", "tnt", "--workers", "2", "--quiet"]
    local, ray_report = tmp_path / "local.json", tmp_path / "ray.json"
    assert main([*args, "--json", str(local)]) == 0
    assert main([*args, "--engine", "ray", "--json", str(ray_report)]) == 0
    a, b = json.loads(local.read_text()), json.loads(ray_report.read_text())
    assert set(a) == set(b)
    for key in a:
        if key != "command":  # which records the engine
            assert a[key] == b[key], key
    assert [e["seed"] for e in b["episodes"]] == [5, 6, 7, 8]


@needs_ray
def test_drive_on_ray_killed_and_rerun_drives_only_the_missing_episodes(tmp_path):
    args = ["drive", "--scenario", "merge", "--episodes", "3", "--seed", "7", "--predictor", "cv", "--engine", "ray", "--workers", "2",
            "--quiet", "--json", "report.json"]  # fmt: skip
    killed, whole = tmp_path / "killed", tmp_path / "whole"
    killed.mkdir(), whole.mkdir()
    partial = killed / "report.json.partial"
    kill_when(tnt_plan(*args), lambda: partial.exists() and partial.read_text().count("\n") >= 1, timeout=240.0, cwd=killed)
    assert not (killed / "report.json").exists()
    rerun = subprocess.run(tnt_plan(*args), check=True, capture_output=True, text=True, cwd=killed)
    assert "resuming: " in rerun.stdout and "episodes already driven" in rerun.stdout, rerun.stdout
    subprocess.run(tnt_plan(*args), check=True, capture_output=True, cwd=whole)
    assert (killed / "report.json").read_bytes() == (whole / "report.json").read_bytes()


@needs_ray
def test_generate_on_ray_writes_the_local_files(tmp_path):
    args = ["generate", "--scenario", "u-turn", "--episodes", "3", "--seed", "5", "--workers", "2", "--quiet", "--out"]
    assert main([*args, str(tmp_path / "local")]) == 0
    assert main([*args, str(tmp_path / "ray"), "--engine", "ray"]) == 0
    files = sorted(p.name for p in (tmp_path / "local").glob("*.npz"))
    assert len(files) == 3 and files == sorted(p.name for p in (tmp_path / "ray").glob("*.npz"))
    for name in [*files, "manifest.json"]:
        assert (tmp_path / "local" / name).read_bytes() == (tmp_path / "ray" / name).read_bytes(), name
    assert json.loads((tmp_path / "ray" / "generation.json").read_text())["engine"] == "ray"


@needs_ray
def test_eval_pred_on_ray_gives_the_local_report(tmp_path):
    for seed, name in ((5, "a"), (6, "b")):
        assert main(["generate", "--scenario", "u-turn", "--episodes", "1", "--seed", str(seed), "--quiet", "--out", str(tmp_path / name)]) == 0
    args = ["eval-pred", "--data", str(tmp_path / "a"), str(tmp_path / "b"), "--stride", "20", "--quiet"]
    assert main([*args, "--json", str(tmp_path / "local.json")]) == 0
    assert main([*args, "--engine", "ray", "--workers", "2", "--json", str(tmp_path / "ray.json")]) == 0
    local, on_ray = (json.loads((tmp_path / f"{n}.json").read_text()) for n in ("local", "ray"))
    assert local == on_ray and local["scenarios"]["u-turn"]["windows"] > 0
