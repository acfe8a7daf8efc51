import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from tnt_plan.evaluate.loop.reports import load_reports
from tnt_plan.evaluate.report.plots import benchmarks, closed_loop, prediction

DRIVE_REPORTS = sorted((Path(__file__).resolve().parents[1] / "docs" / "results" / "drive").glob("*.json"))  # reports and their timings files
LATENCY = Path(__file__).resolve().parents[1] / "docs" / "results" / "latency.json"


def pixels(path: Path) -> np.ndarray:
    """The PNG's RGB pixels, after checking it is a real, sensibly sized picture with something drawn on it."""
    assert path.is_file() and path.stat().st_size > 0
    assert not path.with_name(path.name + ".tmp").exists()
    with Image.open(path) as image:
        assert image.format == "PNG"
        width, height = image.size
        rgb = np.asarray(image.convert("RGB"))
    assert 500 <= width <= 3000 and 300 <= height <= 2500, image.size
    colours = np.unique(rgb.reshape(-1, 3), axis=0)
    assert len(colours) > 20, "the image is (nearly) a single colour"
    assert (rgb < 100).all(axis=2).mean() > 0.002, "no dark pixels: no text or axes were drawn"
    # Text and axes are grey; only the data are drawn in colour, so empty axes fail here.
    saturated = (rgb.max(axis=2).astype(int) - rgb.min(axis=2)) > 60
    assert saturated.mean() > 0.005, "almost no coloured pixels: the data were not drawn"
    return rgb


def episode(median: float | None, p99: float | None, collision=False) -> dict:
    return {"planner_time_median": median, "planner_time_p99": p99, "collision": collision}


def report(scenario: str, policy: str, predictor: str, episodes: int = 10, collision=0.1, speed=15.0, times=None) -> dict:
    rng = np.random.default_rng(len(scenario) + len(predictor))
    if times is None and policy == "mpc":
        times = rng.uniform(0.005, 0.03, episodes)
    runs = [episode(None, None) for _ in range(episodes)] if times is None else [episode(t, 3 * t) for t in times]
    return {
        "machine": "test machine",
        "scenario": scenario,
        "policy": policy,
        "predictor": predictor,
        "aggregate": {"episodes": episodes, "collision_rate": collision, "off_road_rate": 0.0,
                      "completion_rate": 1 - collision, "mean_speed": speed},  # fmt: skip
        "episodes": runs,
    }


@pytest.fixture
def small_reports() -> list[dict]:
    return [
        report("highway", "idm", "none", collision=0.0),
        report("highway", "mpc", "tnt", episodes=20, collision=0.05),
        report("highway", "mpc", "cv", collision=0.2),
        report("merge", "mpc", "tnt", speed=None),  # no speed: a gap, not a crash
        report("merge", "mpc", "my-new-predictor", collision=1.0),
    ]


@pytest.fixture
def drive_reports() -> list[dict]:
    if not DRIVE_REPORTS:
        pytest.skip("no docs/results/drive reports")
    return load_reports(DRIVE_REPORTS)  # each report with its timings


def latency_result() -> dict:
    """Shaped like bench.predict_latency's return value: int agent counts."""
    return {
        "machine": "test machine",
        "scene_agents": 37,
        "tnt": {n: {"median_ms": 3.0 * n, "p95_ms": 3.6 * n, "repeats": 5} for n in (1, 8, 32)},
        "constant_velocity": {n: {"median_ms": 0.02 * n, "p95_ms": 0.03 * n, "repeats": 5} for n in (1, 8, 32)},
    }


def history(epochs: int = 6) -> list[dict]:
    records = []
    for epoch in range(1, epochs + 1):
        fde = 3.0 / epoch + 0.3 * max(0, epoch - 4)  # best at epoch 4, then over-fitting
        records.append({
            "epoch": epoch, "lr": 1e-3, "loss_total": 10 / epoch, "loss_s1": 4 / epoch, "loss_s1_cls": 3 / epoch,
            "loss_s1_offset": 1 / epoch, "loss_s2": 5 / epoch, "loss_s3": 1 / epoch,
            "val_min_ade_k1": 2 * fde, "val_min_fde_k1": 4 * fde, "val_miss_rate_k1": 0.8,
            "val_min_ade_k6": fde / 2, "val_min_fde_k6": fde, "val_miss_rate_k6": 0.5 / epoch, "seconds": 12.5,
        })  # fmt: skip
    return records


def test_importing_the_module_leaves_pyplot_and_the_backend_alone():
    modules = "; ".join(f"import tnt_plan.evaluate.report.plots.{m}" for m in ("style", "inputs", "closed_loop", "prediction", "benchmarks"))
    code = f"import matplotlib; {modules}; import sys; print('matplotlib.pyplot' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


def test_scoreboard_from_hand_made_reports(small_reports, tmp_path):
    rgb = pixels(closed_loop.scoreboard_figure(small_reports, tmp_path / "sub" / "scoreboard.png"))
    assert rgb.shape[1] > rgb.shape[0]  # landscape, like the README's other figures


def test_scoreboard_hatches_the_at_fault_collisions(small_reports, tmp_path):
    unknown = pixels(closed_loop.scoreboard_figure(small_reports, tmp_path / "unknown.png"))  # reports from before the split: "?"
    for r in small_reports:
        r["aggregate"]["at_fault_collision_rate"] = r["aggregate"]["collision_rate"] / 2
    hatched = pixels(closed_loop.scoreboard_figure(small_reports, tmp_path / "hatched.png"))
    assert unknown.shape == hatched.shape and (unknown != hatched).any(axis=2).mean() > 0.002
    small_reports[1]["aggregate"]["at_fault_collision_rate"] = "half"
    with pytest.raises(ValueError, match="at_fault_collision_rate of report 1"):
        closed_loop.scoreboard_figure(small_reports, tmp_path / "bad.png")


def test_scoreboard_marks_completion_from_before_arrival(small_reports, tmp_path):
    """Issue 40: a report of a scenario with a goal from before arrival was recorded counted timed-out episodes: starred."""
    before = pixels(closed_loop.scoreboard_figure(small_reports, tmp_path / "before.png"))  # merge has a goal: its old bars starred
    for r in small_reports:
        r["aggregate"]["arrival_rate"] = None if r["scenario"] == "highway" else r["aggregate"]["completion_rate"]
    after = pixels(closed_loop.scoreboard_figure(small_reports, tmp_path / "after.png"))
    assert before.shape == after.shape and (before != after).any(axis=2).mean() > 0.0005
    small_reports[3]["aggregate"]["arrival_rate"] = "most"
    with pytest.raises(ValueError, match="arrival_rate of report 3"):
        closed_loop.scoreboard_figure(small_reports, tmp_path / "bad.png")


def test_scoreboard_from_the_real_reports(drive_reports, tmp_path):
    pixels(closed_loop.scoreboard_figure(drive_reports, tmp_path / "scoreboard.png"))


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda reports: reports.clear(), "no drive reports"),
        (lambda reports: reports[0].pop("scenario"), "report 0 lacks 'scenario'"),
        (lambda reports: reports[1]["aggregate"].pop("off_road_rate"), "lacks 'off_road_rate'"),
        (lambda reports: reports[1]["aggregate"].update(collision_rate="high"), "collision_rate of report 1"),
        (lambda reports: reports[1].update(aggregate=[]), "is a list, not a dict"),
        (lambda reports: reports.append(dict(reports[1])), "two reports for scenario 'highway' and policy 'MPC \\+ tnt'"),
        (lambda reports: reports.append("not a report"), "is a str, not a dict"),
    ],
)
def test_scoreboard_rejects_bad_reports(small_reports, tmp_path, change, message):
    change(small_reports)
    with pytest.raises(ValueError, match=message):
        closed_loop.scoreboard_figure(small_reports, tmp_path / "bad.png")
    assert not (tmp_path / "bad.png").exists()


def test_planner_time_from_hand_made_and_real_reports(small_reports, drive_reports, tmp_path):
    pixels(closed_loop.planner_time_figure(small_reports, tmp_path / "small.png"))
    pixels(closed_loop.planner_time_figure(drive_reports, tmp_path / "real.png"))


def test_planner_time_rejects_reports_without_times(small_reports, tmp_path):
    with pytest.raises(ValueError, match="no report has planner times"):
        closed_loop.planner_time_figure([r for r in small_reports if r["policy"] == "idm"], tmp_path / "idm.png")
    broken = [dict(small_reports[1], episodes=[{"collision": False}])]
    with pytest.raises(ValueError, match="lacks 'planner_time_median'"):
        closed_loop.planner_time_figure(broken, tmp_path / "broken.png")
    negative = [dict(small_reports[1], episodes=[episode(-0.01, 0.02)])]
    with pytest.raises(ValueError, match="not a positive finite number"):
        closed_loop.planner_time_figure(negative, tmp_path / "negative.png")
    with pytest.raises(ValueError, match="no drive reports"):
        closed_loop.planner_time_figure([], tmp_path / "empty.png")


def test_latency_int_and_json_string_keys_draw_the_same_figure(tmp_path):
    result = latency_result()
    from_ints = pixels(benchmarks.latency_figure(result, tmp_path / "ints.png"))
    from_json = pixels(benchmarks.latency_figure(json.loads(json.dumps(result)), tmp_path / "strings.png"))
    assert np.array_equal(from_ints, from_json)


def test_latency_from_the_real_benchmark(tmp_path):
    if not LATENCY.is_file():
        pytest.skip("no docs/results/latency.json")
    pixels(benchmarks.latency_figure(json.loads(LATENCY.read_text()), tmp_path / "latency.png"))


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda r: [r.pop("tnt"), r.pop("constant_velocity")], "no series"),
        (lambda r: r.update(tnt={}), "'tnt' is empty"),
        (lambda r: r["tnt"][8].pop("p95_ms"), "tnt at 8 agents lacks 'p95_ms'"),
        (lambda r: r["tnt"].update({"many": {"median_ms": 1.0, "p95_ms": 2.0}}), "agent count 'many' is not an integer"),
        (lambda r: r["tnt"].update({0: {"median_ms": 1.0, "p95_ms": 2.0}}), "agent count is 0"),
        (lambda r: r["tnt"][1].update(median_ms=float("nan")), "median_ms of tnt at 1 agents"),
    ],
)
def test_latency_rejects_bad_results(tmp_path, change, message):
    result = latency_result()
    change(result)
    with pytest.raises(ValueError, match=message):
        benchmarks.latency_figure(result, tmp_path / "bad.png")
    with pytest.raises(ValueError, match="is a list, not a dict"):
        benchmarks.latency_figure([], tmp_path / "bad.png")


def test_qp_solver_figure_and_its_errors(tmp_path):
    rng = np.random.default_rng(0)
    result = {"solvers": {"osqp": {"times_ms": list(rng.lognormal(0, 0.5, 100)), "iterations": [1, 2]},
                          "ipopt": {"times_ms": [20.0, 31.0, 25.0]}}, "machine": "test machine"}  # fmt: skip
    pixels(benchmarks.qp_solver_figure(result, tmp_path / "qp.png"))
    with pytest.raises(ValueError, match="lacks 'solvers'"):
        benchmarks.qp_solver_figure({"machine": "x"}, tmp_path / "bad.png")
    with pytest.raises(ValueError, match="no solvers"):
        benchmarks.qp_solver_figure({"solvers": {}}, tmp_path / "bad.png")
    with pytest.raises(ValueError, match="'ipopt': times_ms must be a non-empty list"):
        benchmarks.qp_solver_figure({"solvers": {"ipopt": {"times_ms": []}}}, tmp_path / "bad.png")
    with pytest.raises(ValueError, match="a solve time of 'osqp'"):
        benchmarks.qp_solver_figure({"solvers": {"osqp": {"times_ms": [1.0, "fast"]}}}, tmp_path / "bad.png")


def test_learning_curve_and_its_errors(tmp_path):
    pixels(prediction.learning_curve_figure(history(), tmp_path / "curve.png", title="hand-made"))
    no_miss_rate = [{k: v for k, v in record.items() if k != "val_miss_rate_k6"} for record in history(2)]  # one y axis
    pixels(prediction.learning_curve_figure(no_miss_rate, tmp_path / "two.png"))
    with pytest.raises(ValueError, match="history is empty"):
        prediction.learning_curve_figure([], tmp_path / "bad.png")
    with pytest.raises(ValueError, match="no 'val_min_fde_k<K>' key"):
        prediction.learning_curve_figure([{"epoch": 1, "loss_total": 1.0}], tmp_path / "bad.png")
    broken = history()
    broken[3].pop("loss_s2")
    with pytest.raises(ValueError, match="epoch record 3 lacks 'loss_s2'"):
        prediction.learning_curve_figure(broken, tmp_path / "bad.png")


def test_load_history_from_json_and_torch_state(tmp_path):
    torch = pytest.importorskip("torch")
    records = history(3)
    (tmp_path / "list.json").write_text(json.dumps(records))
    (tmp_path / "out.pt.history.json").write_text(json.dumps({"config": {"hidden": 64}, "history": records}))
    # What predictor.train writes to OUT.state, tensors included.
    torch.save({"model": {"w": torch.zeros(2)}, "history": records, "best": 1.0, "epoch": 3}, tmp_path / "out.pt.state")
    for name in ("list.json", "out.pt.history.json", "out.pt.state"):
        assert prediction.load_history(tmp_path / name) == records
    (tmp_path / "other.json").write_text(json.dumps({"epochs": records}))
    with pytest.raises(ValueError, match="without a 'history' key"):
        prediction.load_history(tmp_path / "other.json")
    (tmp_path / "numbers.json").write_text("[1, 2]")
    with pytest.raises(ValueError, match="not a list of per-epoch dicts"):
        prediction.load_history(tmp_path / "numbers.json")
    (tmp_path / "garbage.state").write_bytes(b"\x00not a torch file")
    with pytest.raises(ValueError, match="neither JSON nor a readable torch state"):
        prediction.load_history(tmp_path / "garbage.state")
    with pytest.raises(ValueError, match="does not exist"):
        prediction.load_history(tmp_path / "missing.state")


def drawn(monkeypatch, module, draw) -> "Figure":  # noqa: F821
    """The matplotlib figure ``draw()`` saves through ``module.save_figure``."""
    figures = []
    save = module.save_figure
    monkeypatch.setattr(module, "save_figure", lambda figure, path: figures.append(figure) or save(figure, path))
    draw()
    (figure,) = figures
    return figure


def test_the_scoreboard_title_counts_one_episode_in_the_singular(small_reports, monkeypatch, tmp_path):
    for r in small_reports:
        r["aggregate"]["episodes"] = 1
    figure = drawn(monkeypatch, closed_loop, lambda: closed_loop.scoreboard_figure(small_reports, tmp_path / "one.png"))
    title = figure.get_suptitle()
    assert "1 episode per bar" in title and "1 episodes" not in title, title


def test_planner_time_p99_swatch_is_drawn_as_its_ticks(small_reports, monkeypatch, tmp_path):
    """The legend's p99 entry shows the ticks as they are drawn: one per predictor, in its colour, the ticks' size."""
    import colorsys

    from matplotlib.colors import to_rgb

    figure = drawn(monkeypatch, closed_loop, lambda: closed_loop.planner_time_figure(small_reports, tmp_path / "p99.png"))
    figure.canvas.draw()  # at the figure's own dpi, which the extents below are in
    renderer = figure.canvas.get_renderer()
    (legend,) = figure.legends
    (text,) = [t for t in legend.get_texts() if t.get_text() == "per-episode p99"]
    box = text.get_window_extent(renderer)
    swatch_px = legend.handlelength * legend.prop.get_size_in_points() * figure.dpi / 72
    rgb = np.asarray(figure.canvas.buffer_rgba())[..., :3].astype(float) / 255
    height = rgb.shape[0]
    region = rgb[int(height - box.y1): int(height - box.y0) + 1, int(box.x0 - swatch_px - 8): int(box.x0)]
    hues = np.array([colorsys.rgb_to_hsv(*p)[0] for p in region.reshape(-1, 3) if p.max() - p.min() > 0.15])
    expected = {"tnt": "C0", "cv": "C2", "my-new-predictor": "C3"}  # the predictors drawn: small_reports' MPC rows
    for name, colour in expected.items():
        apart = np.abs(hues - colorsys.rgb_to_hsv(*to_rgb(colour))[0])
        assert (np.minimum(apart, 1 - apart) < 0.03).any(), f"the p99 swatch lacks {name}'s colour"  # hue is circular
