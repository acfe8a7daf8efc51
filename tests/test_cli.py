import pytest

from tnt_plan.cli import main


def test_generate_and_inspect(tmp_path, capsys):
    assert main(["generate", "--scenario", "u-turn", "--episodes", "1", "--seed", "1", "--out", str(tmp_path), "--quiet"]) == 0
    assert '"windows"' in capsys.readouterr().out
    assert main(["inspect", str(tmp_path), "--show", "2"]) == 0
    out = capsys.readouterr().out
    assert "1 episodes" in out and out.count("window ") == 2


def test_errors_are_reported_not_raised(tmp_path, capsys):
    assert main(["inspect", str(tmp_path / "nothing")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_drive_report_plots_the_scoreboard_and_refuses_what_is_not_a_report(tmp_path, capsys):
    from pathlib import Path

    import imageio.v3 as iio

    reports = sorted(str(p) for p in (Path(__file__).parents[1] / "docs" / "results" / "drive").glob("*.json"))
    assert reports, "the committed scoreboard reports"
    figure = tmp_path / "scoreboard.png"
    assert main(["drive-report", *reports, "--plot", str(figure)]) == 0
    out = capsys.readouterr().out
    rows = [line for line in out.splitlines() if line.startswith("| ")][1:]  # under the header; the notes above it say what columns mean
    assert len(rows) == len([r for r in reports if not r.endswith(".timings.json")])  # one row per report; timings files go with theirs
    assert out.startswith("completed: ") and "TTC: nuPlan's" in out
    image = iio.imread(figure)
    assert image.shape[0] > 400 and len(set(map(tuple, image.reshape(-1, image.shape[2])[::97]))) > 20
    bad = tmp_path / "bad.json"
    bad.write_text('{"scenario": "highway"}')
    assert main(["drive-report", str(bad)]) == 2
    assert "no policy, predictor, aggregate" in capsys.readouterr().err
    bad.write_text("not json")
    assert main(["drive-report", str(bad), "--plot", str(tmp_path / "x.png")]) == 2
    assert not (tmp_path / "x.png").exists()


def test_plot_learning_curve_from_a_history_file(tmp_path, capsys):
    import json

    history = [
        {"epoch": e, "lr": 1e-3, "loss_total": 3.0 / e, "loss_s1": 1.0 / e, "loss_s2": 1.5 / e, "loss_s3": 0.5 / e,
         "val_min_ade_k6": 1.0 / e, "val_min_fde_k6": 2.0 / e, "val_miss_rate_k6": 0.3 / e, "seconds": 10.0}
        for e in range(1, 5)
    ]  # fmt: skip
    path = tmp_path / "run.pt.history.json"
    path.write_text(json.dumps({"config": {}, "history": history}))
    assert main(["plot", "learning-curve", str(path), "--out", str(tmp_path / "curve.png")]) == 0
    assert (tmp_path / "curve.png").stat().st_size > 10_000
    assert main(["plot", "latency", str(path), str(path), "--out", str(tmp_path / "l.png")]) == 2
    assert "one JSON file" in capsys.readouterr().err


def test_each_benchmark_takes_only_its_own_options_and_help_shows_defaults(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["bench", "av2", "--data", ".", "--install-weights", "--busy", "3", "--branches", "4"])
    assert exit_.value.code == 2 and "unrecognized arguments: --install-weights --busy 3 --branches 4" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["bench", "plan", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "--scene-agents SCENE_AGENTS agents in the hand-built scene (default: 10)" in text and "--weights" not in text
    with pytest.raises(SystemExit):
        main(["drive", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "(default: 0)" in text and "--set PATH=VALUE" in text and "(default: None)" not in text
