"""What `plot`, `drive-report` and `fault-sweep` say of a file of the wrong kind, an empty or broken file, and a figure
path whose suffix names a format: one line naming the file, and the format the suffix names (issue 44)."""

from pathlib import Path

import pytest
from PIL import Image

from tnt_plan.cli import main

RESULTS = Path(__file__).resolve().parents[1] / "docs" / "results"
DRIVE_REPORT = RESULTS / "drive" / "highway_mpc_tnt.json"


def error_of(capsys, args) -> str:
    assert main(args) == 2
    return capsys.readouterr().err.strip()


def test_a_report_of_another_kind_is_named_with_the_plot_that_takes_it(tmp_path, capsys):
    err = error_of(capsys, ["plot", "latency", str(DRIVE_REPORT), "--out", str(tmp_path / "x.png")])
    assert str(DRIVE_REPORT) in err and "a drive report" in err and "plot planner-time" in err, err
    err = error_of(capsys, ["plot", "qp", str(RESULTS / "latency.json"), "--out", str(tmp_path / "x.png")])
    assert "bench latency --json" in err and "plot latency" in err, err
    err = error_of(capsys, ["plot", "planner-time", str(RESULTS / "qp_bench.json"), "--out", str(tmp_path / "x.png")])
    assert "bench qp --json" in err and "plot qp" in err, err
    err = error_of(capsys, ["plot", "learning-curve", str(RESULTS / "qp_bench.json"), "--out", str(tmp_path / "x.png")])
    assert "bench qp --json" in err and "plot qp" in err, err
    assert not (tmp_path / "x.png").exists()


@pytest.mark.parametrize("content, says", [("", "is empty"), ("  \n", "is empty"), ("{not json", "is not JSON")])
@pytest.mark.parametrize("command", [["drive-report"], ["plot", "learning-curve"], ["plot", "latency"], ["plot", "planner-time"]])
def test_an_empty_or_broken_file_is_named_in_a_whole_sentence(tmp_path, capsys, content, says, command):
    path = tmp_path / "broken.json"
    path.write_text(content)
    err = error_of(capsys, [*command, str(path), *(["--out", str(tmp_path / "x.png")] if command[0] == "plot" else [])])
    assert str(path) in err and says in err, err
    assert "Expecting value" not in err and not err.endswith(":"), err


@pytest.mark.parametrize("suffix, form", [(".png", "PNG"), (".jpg", "JPEG"), (".jpeg", "JPEG")])
def test_a_figure_is_written_in_the_format_its_suffix_names(tmp_path, capsys, suffix, form):
    out = tmp_path / f"qp{suffix}"
    assert main(["plot", "qp", str(RESULTS / "qp_bench.json"), "--out", str(out)]) == 0
    with Image.open(out) as image:
        assert image.format == form


def test_pdf_and_svg_figures(tmp_path, capsys):
    assert main(["plot", "latency", str(RESULTS / "latency.json"), "--out", str(tmp_path / "l.pdf")]) == 0
    assert (tmp_path / "l.pdf").read_bytes().startswith(b"%PDF")
    assert main(["plot", "latency", str(RESULTS / "latency.json"), "--out", str(tmp_path / "l.svg")]) == 0
    assert b"<svg" in (tmp_path / "l.svg").read_bytes()[:2000]


@pytest.mark.parametrize("name", ["figure.gif", "figure.txt", "figure"])
def test_a_figure_suffix_of_no_supported_format_is_refused_before_any_work(tmp_path, capsys, name):
    err = error_of(capsys, ["plot", "qp", str(RESULTS / "qp_bench.json"), "--out", str(tmp_path / name)])
    assert name in err and ".png" in err and ".svg" in err, err
    assert main(["drive-report", str(DRIVE_REPORT), "--plot", str(tmp_path / name)]) == 2
    assert "| scenario |" not in capsys.readouterr().out, "refused before the table"
    work = tmp_path / "cells"
    err = error_of(capsys, ["fault-sweep", "--work", str(work), "--scenarios", "merge", "--predictors", "cv", "--levels", "clean",
                            "--episodes", "1", "--plot", str(tmp_path / name), "--quiet"])  # fmt: skip
    assert name in err and not work.exists(), "refused before any episode"
    assert not list(tmp_path.glob("figure*"))
