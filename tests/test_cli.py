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
