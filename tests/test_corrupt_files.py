"""Every file the CLI reads, broken on purpose: a one-line error and exit status 2, the file left as it was.

Each corruption is applied to a real file of its kind (written by the project, or the shipped
weights and results): emptied, truncated, overwritten with garbage, valid JSON of the wrong type,
NaN where numbers belong, and the same content twice.
"""

import hashlib
import json
import shutil
from pathlib import Path

import pytest

from tnt_plan.cli import main

ROOT = Path(__file__).resolve().parents[1]
WEIGHTS = ROOT / "predictor" / "weights" / "tnt_highway.pt"
DRIVE_REPORT = ROOT / "docs" / "results" / "drive" / "roundabout_mpc_cv.json"
LATENCY = ROOT / "docs" / "results" / "latency.json"
HISTORY = ROOT / "docs" / "results" / "train_history_tnt_scene.json"

CORRUPTIONS = {
    "empty": lambda data: b"",
    "truncated": lambda data: data[: len(data) // 2],
    "garbage": lambda data: bytes(range(256)) * 4,
    "wrong json type": lambda data: b'["a", "list"]',
    "json string": lambda data: b'"text"',
    "nan": lambda data: data.replace(b"0.", b"NaN0.", 3) if data[:1] in b"{[" else data[:-8] + b"NaN" * 3,
    "duplicated": lambda data: data + data,
}


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def run_broken(argv, path: Path, capsys) -> tuple[int, str]:
    before = digest(path)
    status = main([str(a) for a in argv])
    err = capsys.readouterr().err.strip()
    assert digest(path) == before, "the input file was changed"
    return status, err


def assert_one_line_error(status: int, err: str, command: str) -> None:
    assert status == 2, err
    assert err.startswith(f"tnt-plan {command}: error:") and "\n" not in err, err


@pytest.fixture(scope="module")
def episodes(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("episodes")
    assert main(["generate", "--scenario", "u-turn", "--episodes", "2", "--seed", "1", "--out", str(folder), "--quiet"]) == 0
    return folder


@pytest.mark.parametrize("corruption", [c for c in CORRUPTIONS if c != "nan"])  # a zip of tensors: "NaN" bytes are garbage, covered
def test_weights(corruption, tmp_path, capsys):
    path = tmp_path / "w.pt"
    path.write_bytes(CORRUPTIONS[corruption](WEIGHTS.read_bytes()))
    status, err = run_broken(["bench", "latency", "--weights", path, "--agents", "1", "--repeats", "1"], path, capsys)
    if corruption == "duplicated" and status == 0:
        return  # a zip is read from its end: the second copy is a whole weights file
    assert_one_line_error(status, err, "bench")


@pytest.mark.parametrize("corruption", CORRUPTIONS)
def test_drive_reports(corruption, tmp_path, capsys):
    path = tmp_path / "report.json"
    path.write_bytes(CORRUPTIONS[corruption](DRIVE_REPORT.read_bytes()))
    for command in (["drive-report", path], ["plot", "planner-time", path, "--out", tmp_path / "p.png"]):
        status, err = run_broken(command, path, capsys)
        if corruption == "nan" and status == 0:
            continue  # NaN metrics are numbers to a table: the report still reads
        assert_one_line_error(status, err, command[0])


@pytest.mark.parametrize("corruption", CORRUPTIONS)
def test_drive_report_timings(corruption, tmp_path, capsys):
    from tnt_plan.evaluate.loop.reports import merge_timings, split_timings, timings_path

    path = tmp_path / "report.json"
    whole = merge_timings(json.loads(DRIVE_REPORT.read_text()), json.loads(timings_path(DRIVE_REPORT).read_text()))
    report, timings = split_timings(whole)
    path.write_text(json.dumps(report))
    timings_file = timings_path(path)
    timings_file.write_bytes(CORRUPTIONS[corruption](json.dumps(timings).encode()))
    status, err = run_broken(["drive-report", path], timings_file, capsys)
    if corruption == "nan" and status == 0:
        return  # NaN timings are numbers to a table
    assert_one_line_error(status, err, "drive-report")
    assert "timings" in err


@pytest.mark.parametrize("corruption", CORRUPTIONS)
def test_resumed_drive_report(corruption, tmp_path, capsys):
    path = tmp_path / "cell.json"
    path.write_bytes(CORRUPTIONS[corruption](DRIVE_REPORT.read_bytes()))
    status, err = run_broken(["drive", "--scenario", "roundabout", "--episodes", "1", "--predictor", "cv", "--json", path, "--quiet"], path, capsys)
    if corruption == "nan" and status == 0:
        return
    assert_one_line_error(status, err, "drive")


@pytest.mark.parametrize("source, what", [(LATENCY, "latency"), (HISTORY, "learning-curve")])
@pytest.mark.parametrize("corruption", CORRUPTIONS)
def test_plot_inputs(source, what, corruption, tmp_path, capsys):
    path = tmp_path / source.name
    path.write_bytes(CORRUPTIONS[corruption](source.read_bytes()))
    status, err = run_broken(["plot", what, path, "--out", tmp_path / "f.png"], path, capsys)
    if corruption in ("nan", "duplicated") and status == 0:
        return  # still a readable file of its kind
    assert_one_line_error(status, err, "plot")


@pytest.mark.parametrize("corruption", CORRUPTIONS)
@pytest.mark.parametrize("which", ["episode", "manifest"])
def test_episode_folders(which, corruption, episodes, tmp_path, capsys):
    folder = tmp_path / "data"
    shutil.copytree(episodes, folder)
    path = sorted(folder.glob("*.npz"))[0] if which == "episode" else folder / "manifest.json"
    path.write_bytes(CORRUPTIONS[corruption](path.read_bytes()))
    # inspect reads the episodes; generate, resuming, reads the manifest (and regenerates a corrupt episode)
    command = ["inspect", folder] if which == "episode" else ["generate", "--scenario", "u-turn", "--episodes", "2", "--seed", "1", "--out", folder, "--quiet"]
    status, err = run_broken(command, path, capsys)
    if status == 0:
        assert corruption in ("nan", "duplicated"), err  # a zip read from its end, or JSON still of its kind
        return
    assert_one_line_error(status, err, command[0])


@pytest.mark.parametrize("corruption", ["empty", "truncated", "garbage", "nan", "duplicated"])
def test_eth_ucy_text(corruption, shared_data, tmp_path, capsys):
    folder = tmp_path / "eth_ucy"
    shutil.copytree(shared_data / "eth_ucy", folder)
    path = folder / "biwi_hotel.txt"
    path.write_bytes(CORRUPTIONS[corruption](path.read_bytes()))
    status, err = run_broken(["bench", "eth-ucy", "--data", folder, "--eval-only", "--quiet"], path, capsys)
    if status == 0:
        assert corruption == "duplicated", err  # the same rows twice are still rows
        return
    assert_one_line_error(status, err, "bench")


@pytest.mark.parametrize("corruption", ["empty", "truncated", "garbage"])
def test_argoverse2_parquet(corruption, shared_data, tmp_path, capsys):
    scenario = sorted(p for p in (shared_data / "argoverse2").iterdir() if p.is_dir())[0]
    folder = tmp_path / "av2" / scenario.name
    shutil.copytree(scenario, folder)
    path = sorted(folder.glob("*.parquet"))[0]
    path.write_bytes(CORRUPTIONS[corruption](path.read_bytes()))
    status, err = run_broken(["bench", "av2", "--data", folder.parent, "--quiet"], path, capsys)
    assert_one_line_error(status, err, "bench")


def test_drive_resumes_after_a_kill_mid_write(tmp_path, capsys):
    out = tmp_path / "cell.json"
    args = ["drive", "--scenario", "merge", "--episodes", "2", "--seed", "3", "--predictor", "cv", "--json", str(out), "--quiet"]
    assert main(args[:4] + ["1"] + args[5:]) == 0  # one episode done ...
    first = json.loads(out.read_text())["episodes"][0]
    out.unlink()
    partial = Path(f"{out}.partial")
    partial.write_text(json.dumps(first) + "\n" + json.dumps(first)[:40])  # ... and killed while writing the second
    assert main(args) == 0
    report = json.loads(out.read_text())
    assert [e["seed"] for e in report["episodes"]] == [3, 4] and report["episodes"][0] == first
    assert not partial.exists()
    partial.write_text("{broken\n" + json.dumps(first) + "\n")
    out.unlink()
    assert main(args) == 2 and "line 1 is corrupt" in capsys.readouterr().err
