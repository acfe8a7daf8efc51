"""tnt-plan plot episode: one episode's trace drawn, and the mistakes a user can make refused in one line."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.image import imread

from tnt_plan.cli import main
from tnt_plan.evaluate.loop.drive_cell import DriveCell, drive_cell
from tnt_plan.evaluate.report.plots.episode import episode_figure


def trace(steps: int, junction: list) -> dict:
    t = np.arange(steps + 1) * 0.1
    return {"dt": 0.1, "time": t.tolist(), "speed": (10 - t).tolist(), "gap_ahead": [None] * (steps + 1), "ttc": [2.0] * (steps + 1),
            "acceleration": [-1.0] * steps, "steering": [0.0] * steps, "junction": junction, "fallback": [False] * (steps - 1) + [True]}  # fmt: skip


def test_a_drive_reports_episode_is_drawn(tmp_path, capsys):
    out = tmp_path / "merge.json"
    drive_cell(DriveCell("merge", "idm", "none"), 1, 7, out=out, progress=False)
    figure = tmp_path / "episode.png"
    assert main(["plot", "episode", str(out), "--seed", "7", "--out", str(figure)]) == 0
    assert imread(figure).shape[1] >= 1000  # a figure, at the results page's resolution
    for argv, message in [([str(out), "--out", str(figure)], "takes --seed"), ([str(out), "--seed", "9", "--out", str(figure)], "no trace of seed 9")]:
        assert main(["plot", "episode", *argv]) == 2
        assert message in capsys.readouterr().err
    assert main(["plot", "latency", str(out), "--seed", "7", "--out", str(figure)]) == 2
    assert "--seed names the episode" in capsys.readouterr().err


def test_the_decisions_are_shaded_and_the_end_named(tmp_path):
    report = {"scenario": "intersection", "policy": "mpc", "predictor": "tnt",
              "episodes": [{"seed": 1, "collision": True, "collision_at_fault": False, "arrived": False, "off_road": False}]}  # fmt: skip
    path = episode_figure(report, 1, trace(20, ["go"] * 5 + ["yield"] * 10 + [""] * 5), tmp_path / "e.png")
    image = imread(path)[..., :3]
    yield_shade = np.array([0xF6, 0xD0, 0xCC]) / 255
    assert (np.abs(image - yield_shade).max(axis=2) < 0.02).sum() > 1000  # the yield span is drawn
    with pytest.raises(ValueError, match="no episode of seed 2"):
        episode_figure(report, 2, trace(20, []), tmp_path / "e.png")
    with pytest.raises(ValueError, match="acceleration must be a list of at most 21"):
        episode_figure(report, 1, {**trace(20, []), "acceleration": [0.0] * 30}, tmp_path / "e.png")
