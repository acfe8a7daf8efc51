"""What a new user meets after the quickstart (issue 44): video paths, unclear errors, options that would be ignored."""

from pathlib import Path

import pytest

from tnt_plan.cli import main

MERGE = ["drive", "--scenario", "merge", "--episodes", "1", "--quiet"]


@pytest.fixture
def no_episodes(monkeypatch):
    """A drive that reaches its first episode fails the test: what is refused is refused before."""

    def refuse(*args, **kwargs):
        raise AssertionError("an episode was driven")

    monkeypatch.setattr("tnt_plan.evaluate.loop.drive_cell.iter_episodes", refuse)


def one_line_error(capsys) -> str:
    error = capsys.readouterr().err
    assert error.count("\n") == 1, error
    return error


def test_a_video_path_that_cannot_be_a_folder_is_refused_before_any_episode(tmp_path, capsys, no_episodes):
    afile = tmp_path / "afile"
    afile.write_text("")
    assert main([*MERGE, "--predictor", "none", "--video", str(afile)]) == 2
    assert f"{afile} is a file" in one_line_error(capsys)
    for name in ("out.gif", "out.MP4"):
        assert main([*MERGE, "--predictor", "none", "--video", str(tmp_path / name)]) == 2
        assert "--video takes a folder" in one_line_error(capsys)
        assert not (tmp_path / name).exists()


def test_drive_says_where_its_videos_went(tmp_path, capsys):
    videos = tmp_path / "videos"
    assert main([*MERGE, "--predictor", "none", "--video", str(videos)]) == 0
    written = sorted(videos.iterdir())
    assert len(written) == 1 and written[0].suffix == ".gif"
    assert capsys.readouterr().out.splitlines()[-1] == f"videos: 1 in {videos}"


def test_a_weights_folder_is_called_a_folder(tmp_path, capsys, no_episodes):
    from predictor.tnt import TNT

    with pytest.raises(ValueError, match="is a folder, not a weights file"):
        TNT.load(tmp_path)
    assert main([*MERGE, "--weights", str(tmp_path)]) == 2
    assert f"weights {tmp_path} is a folder, not a weights file" in one_line_error(capsys)
    assert main(["eval-pred", "--data", str(tmp_path), "--weights", str(tmp_path)]) == 2
    assert "is a folder, not a weights file" in one_line_error(capsys)


@pytest.mark.parametrize(
    "options, says",
    [
        (["--predictor", "cv", "--weights", "w.pt"], "--weights is read by --predictor tnt only, not cv"),
        (["--predictor", "oracle", "--weights", "w.pt"], "--weights is read by --predictor tnt only, not oracle"),
        (["--policy", "idm", "--weights", "w.pt"], "--policy idm drives without a predictor: leave out --weights"),
        (["--policy", "idm", "--predictor", "oracle"], "--policy idm drives without a predictor: leave out --predictor oracle"),
        (["--policy", "idm", "--predictor", "tnt"], "--policy idm drives without a predictor: leave out --predictor tnt"),
    ],
)
def test_options_a_drive_would_ignore_are_refused(options, says, capsys, no_episodes):
    assert main([*MERGE, *options]) == 2
    assert says in one_line_error(capsys)


def test_the_default_command_lines_still_drive(tmp_path, monkeypatch):
    """The scoreboard's cells (scripts/scoreboard.sh) and docs/collisions.md's IDM line: their cells as before."""
    from tnt_plan.evaluate.loop import drive_cell

    cells = []
    monkeypatch.setattr(drive_cell, "drive_cell", lambda cell, *args, **kwargs: cells.append(cell) or _stop())
    for options in ([], ["--predictor", "cv"], ["--policy", "idm"], ["--policy", "idm", "--predictor", "none"]):
        with pytest.raises(_Stop):
            main([*MERGE, *options])
    assert [(c.policy, c.predictor) for c in cells] == [("mpc", "tnt"), ("mpc", "cv"), ("idm", "none"), ("idm", "none")]


class _Stop(Exception):
    pass


def _stop():
    raise _Stop


def test_ctrl_c_in_the_main_example_is_one_line_and_exit_130(tmp_path):
    import os
    import signal
    import subprocess
    import sys

    root = Path(__file__).parents[1]
    env = dict(os.environ, SDL_VIDEODRIVER="offscreen")
    # Ctrl-C's default action in the child, as a shell's foreground job has it (see test_cli_first_hour)
    proc = subprocess.Popen([sys.executable, "examples/closed_loop.py", "--out", str(tmp_path / "x.gif")], cwd=root, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # fmt: skip
    assert proc.stdout.readline().startswith("driving highway seed 0"), proc.communicate()
    proc.send_signal(signal.SIGINT)  # while it drives (a whole episode takes far longer than a signal)
    _, error = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "Traceback" not in error, error
    assert error.strip().splitlines()[-1] == "closed_loop.py: interrupted; no video written"
    assert not (tmp_path / "x.gif").exists()


def test_version_typed_packages_and_license(capsys):
    import importlib.metadata
    import tomllib

    root = Path(__file__).parents[1]
    with pytest.raises(SystemExit) as exit_:
        main(["--version"])
    assert exit_.value.code == 0
    assert capsys.readouterr().out == f"tnt-plan {importlib.metadata.version('tnt-plan')}\n"
    project = tomllib.loads((root / "pyproject.toml").read_text())
    package_data = project["tool"]["setuptools"]["package-data"]
    for package in project["tool"]["setuptools"]["packages"]["find"]["include"]:
        package = package.rstrip("*")
        assert (root / package / "py.typed").is_file(), package
        assert "py.typed" in package_data.get(package, []) + package_data.get("*", []), package
    assert project["project"]["license"] == "MIT"
    assert (root / "LICENSE").read_text().startswith("MIT License\n\nCopyright (c) 2026 the tnt-plan authors\n")


def test_version_of_a_checkout_that_is_not_installed_says_so(monkeypatch, capsys):
    import importlib.metadata

    def missing(name):
        raise importlib.metadata.PackageNotFoundError(name)

    monkeypatch.setattr(importlib.metadata, "version", missing)
    with pytest.raises(SystemExit):
        main(["--version"])
    assert capsys.readouterr().out == "tnt-plan: version unknown (not installed: pip install -e .)\n"


def test_every_model_option_of_train_reaches_its_tnt_config_field(monkeypatch, tmp_path):
    from predictor.config import TNTConfig

    seen = {}
    monkeypatch.setattr("predictor.train.train_under_launcher", lambda make_sets, out, config, **kwargs: seen.update(config=config))
    options = {"--epochs": ("epochs", "7"), "--encoder": ("encoder", "scene"), "--batch-size": ("batch_size", "16"),
               "--lr": ("learning_rate", "0.01"), "--lr-schedule": ("lr_schedule", "plateau"), "--early-stop": ("early_stop", "5"),
               "--score-temperature": ("score_temperature", "0.5"), "--history-noise": ("history_noise", "0.25")}  # fmt: skip
    flags = {"--candidate-heading": "candidate_heading", "--candidate-path": "candidate_path",
             "--score-target-probability": "score_target_probability", "--conditioned": "conditioned"}  # fmt: skip
    argv = ["train", "--data", str(tmp_path), "--val", str(tmp_path), "--out", str(tmp_path / "w.pt"), "--quiet"]
    assert main([*argv, *[item for option, (_, value) in options.items() for item in (option, value)], *flags]) == 0
    config = seen.pop("config")
    for field, value in options.values():
        assert getattr(config, field) == type(getattr(TNTConfig(), field))(value), field
    assert all(getattr(config, field) is True for field in flags.values())
    assert main(argv) == 0 and seen["config"] == TNTConfig(), "options left out leave TNTConfig's defaults"


def test_only_the_tnt_config_group_of_train_is_named_after_tnt_config_fields():
    import argparse
    import dataclasses

    from predictor.config import TNTConfig
    from tnt_plan.cli import build_parser

    commands = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    train = commands.choices["train"]
    group = next(g for g in train._action_groups if g.title == "TNTConfig")
    fields = {f.name for f in dataclasses.fields(TNTConfig)}
    assert {a.dest for a in group._group_actions} == {a.dest for a in train._actions} & fields


def test_a_benchmark_subcommand_prints_its_table_and_writes_its_result(tmp_path, capsys):
    import json

    out = tmp_path / "plan.json"
    assert main(["bench", "plan", "--repeats", "2", "--steps", "0", "--scene-agents", "2", "--modes", "1", "--json", str(out)]) == 0
    assert "plan median" in capsys.readouterr().out
    result = json.loads(out.read_text())
    assert result["command"].startswith("tnt-plan ") and result["scene"]["agents"] == 2
    assert main(["bench", "qp", "--steps", "0"]) == 2
    assert "--steps must be >= 1, got 0" in one_line_error(capsys)
