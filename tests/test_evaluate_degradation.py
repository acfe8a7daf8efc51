"""Degradation curves: cells matched to their fault levels, the table, the goals, the figure, and a real (tiny) sweep."""

import json

import pytest

from tnt_plan.cli import main
from tnt_plan.evaluate.loop import degradation
from tnt_plan.evaluate.loop.faults import FaultSettings
from tnt_plan.evaluate.report.degradation import degradation_table
from tnt_plan.evaluate.report.plots import closed_loop


def _report(scenario, predictor, level_name, collision_rate, episodes=30):
    faults = degradation.level(level_name).faults.to_dict()
    aggregate = {"episodes": episodes, "collision_rate": collision_rate, "off_road_rate": 0.0}
    return {"scenario": scenario, "predictor": predictor, "faults": faults, "aggregate": aggregate}


def test_levels_are_unique_and_every_curve_starts_clean():
    assert len(set(degradation.LEVEL_NAMES)) == len(degradation.LEVELS)
    assert len({tuple(sorted(lv.faults.to_dict().items())) for lv in degradation.LEVELS}) == len(degradation.LEVELS)
    for xs, names in degradation.CURVES.values():
        assert names[0] == "clean" and len(xs) == len(names) and all(degradation.level(n) for n in names)
    with pytest.raises(ValueError, match="unknown fault level"):
        degradation.level("noise9")


def test_goals_follow_the_measured_rates():
    reports = [
        _report("highway", "tnt", "clean", 0.0), _report("highway", "tnt", "noise0.5+drop0.1", 0.0),
        _report("highway", "tnt", "noise1.0+drop0.3", 0.1), _report("highway", "tnt", "latency3", 0.05),
        _report("highway", "tnt", "latency3-ignored", 0.1), _report("highway", "cv", "clean", 0.04),
    ]  # fmt: skip
    checks = {c["goal"]: c["met"] for c in degradation.goals(reports)}
    assert checks == {
        "noise 0.5 m + dropout 0.1: collisions <= clean": True,
        "noise 1.0 m + dropout 0.3: collisions <= clean + 5 points": False,
        "latency 3: shifted to now <= used as if fresh": True,
    }
    table = degradation_table(reports)
    assert "| highway | tnt | 0 % | 0 % | 10 % |" in table and "| highway | cv | 4 % |" in table
    fewer = degradation_table(reports + [{**_report("merge", "cv", "clean", 0.1, episodes=10), "aggregate": {
        "episodes": 10, "collision_rate": 0.1, "off_road_rate": 0.2}}])  # fmt: skip
    assert "| merge | cv | 10 % / 20 % (10) |" in fewer


def test_a_report_of_no_level_or_twice_the_same_cell_is_refused():
    odd = _report("highway", "tnt", "clean", 0.0)
    odd["faults"] = FaultSettings(position_noise=0.3).to_dict()
    with pytest.raises(ValueError, match="no sweep level"):
        degradation_table([odd])
    with pytest.raises(ValueError, match="two reports"):
        degradation_table([_report("merge", "cv", "clean", 0.0)] * 2)


def test_figure_tells_the_predictors_apart_shows_intervals_and_hides_no_line(tmp_path, monkeypatch):
    figures = []
    save = closed_loop.save_figure
    monkeypatch.setattr(closed_loop, "save_figure", lambda figure, path: figures.append(figure) or save(figure, path))
    reports = [_report(s, p, n, r if s == "roundabout" else 0.0) for s in ("highway", "roundabout") for p in ("tnt", "cv")
               for n, r in (("clean", 0.0), ("noise0.2", 0.03), ("drop0.1", 0.1))]  # fmt: skip
    path = closed_loop.degradation_figure(reports, tmp_path / "curves.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    (figure,) = figures
    (legend,) = [ax.get_legend() for ax in figure.axes if ax.get_legend()]
    legend = {text.get_text(): handle for handle, text in zip(legend.legend_handles, legend.get_texts())}
    assert set(legend) == {"highway", "roundabout", "MPC + tnt", "MPC + cv"}
    assert legend["MPC + cv"].get_linestyle() == "--" and legend["MPC + tnt"].get_linestyle() == "-"  # as the lines are drawn
    noise = figure.axes[0]
    lines = [line for line in noise.get_lines() if len(line.get_xdata()) > 1 and line.get_linestyle() in ("-", "--")]
    assert len(lines) == 4  # four series; highway's two and roundabout's TNT all sit at 0 %
    at_clean = [line.get_xdata()[0] for line in lines]
    assert len(set(at_clean)) == 4, "series at the same rate are set apart, not drawn over each other"
    assert noise.collections, "each point has its interval"


def test_a_tiny_sweep_runs_its_cells_and_resumes(tmp_path, capsys):
    args = ["fault-sweep", "--work", str(tmp_path / "cells"), "--scenarios", "merge", "--predictors", "cv", "--levels", "clean", "drop0.1",
            "--episodes", "1", "--seed", "5", "--json", str(tmp_path / "sweep.json"), "--quiet"]  # fmt: skip
    assert main(args) == 0
    summary = json.loads((tmp_path / "sweep.json").read_text())
    assert [c["faults"]["dropout"] for c in summary["cells"]] == [0.0, 0.1]
    cell = json.loads((tmp_path / "cells" / "merge_cv_drop0.1.json").read_text())
    assert cell["faults"]["dropout"] == 0.1 and cell["aggregate"]["fault_counts"]["missed"] > 0 and cell["tracker"]
    before = (tmp_path / "cells" / "merge_cv_clean.json").stat().st_mtime_ns
    capsys.readouterr()
    assert main(args) == 0  # every cell is there: nothing reruns
    assert (tmp_path / "cells" / "merge_cv_clean.json").stat().st_mtime_ns == before
    assert main(args[:-1] + ["--levels", "noise7"]) == 2
    assert main(args + ["--no-tracker"]) == 2 and "another --work" in capsys.readouterr().err


def test_the_figure_reads_at_the_readmes_width(tmp_path, monkeypatch):
    """At ~800 px wide (a README column) every text is at least 9 px high: big enough fonts on a narrow enough figure."""
    figures = []
    save = closed_loop.save_figure
    monkeypatch.setattr(closed_loop, "save_figure", lambda figure, path: figures.append(figure) or save(figure, path))
    reports = [_report(s, p, n, 0.1) for s in ("highway", "intersection", "roundabout") for p in ("tnt", "cv") for n in degradation.LEVEL_NAMES]
    closed_loop.degradation_figure(reports, tmp_path / "curves.png")
    (figure,) = figures
    figure.canvas.draw()
    width_in = figure.get_size_inches()[0]
    texts = [t for t in figure.findobj(lambda a: hasattr(a, "get_fontsize") and hasattr(a, "get_text")) if t.get_text().strip() and t.get_visible()]
    smallest = min(texts, key=lambda t: t.get_fontsize())
    assert smallest.get_fontsize() / 72 * 800 / width_in >= 9, f"{smallest.get_text()!r}: {smallest.get_fontsize()} pt on a {width_in:g} in figure"
