"""The QP solver benchmark on a tiny closed loop: structure and sanity of its numbers."""

import json

import numpy as np
import pytest

from tnt_plan.evaluate.bench.qp import FEASIBLE, SixModes, format_qp_table, qp_benchmark


@pytest.fixture(scope="module")
def result():
    qpsolvers = pytest.importorskip("qpsolvers")
    if "piqp" not in qpsolvers.available_solvers:
        pytest.skip("qpsolvers has no piqp here")
    return qp_benchmark(steps=5, seeds=(1,), solvers=["osqp", "qpsolvers:piqp"], progress=False)


def test_the_result_has_every_field_and_is_json(result):
    assert result["qps"] == 5 and result["episode_steps"] == [5] and result["seeds"] == [1]
    assert result["qp_size"]["variables"] > 0 and result["qp_size"]["rows"] > 0
    assert {"osqp", "qpsolvers", "piqp"} <= set(result["machine"]["versions"])
    assert result["machine"]["cpu_count"] >= 1 and len(result["load_average_before"]) == 3
    assert "qp_benchmark(steps=5" in result["command"]
    assert list(result["solvers"]) == ["osqp", "qpsolvers:piqp"]
    assert json.loads(json.dumps(result)) == result


def test_the_numbers_are_sane(result):
    rows = result["solvers"]
    for name, row in rows.items():
        assert row["failures"] == 0, name
        assert 0 < row["median_ms"] <= row["p99_ms"] < 1e3, name
        assert len(row["times_ms"]) == result["qps"] and np.median(row["times_ms"]) == pytest.approx(row["median_ms"], abs=1e-3)
        assert row["max_violation"] < 1e-4, name  # solved QPs hold their rows
        assert row["gap_median"] <= row["gap_max"] < 1e-3, name
    # With two solvers on 5 QPs one of them is the reference on at least 3: its median gap is 0.
    assert min(row["gap_median"] for row in rows.values()) == 0.0
    assert all(row["gap_median"] >= 0 for row in rows.values() if row["max_violation"] <= FEASIBLE)
    assert rows["osqp"]["iterations_median"] > 0 and rows["qpsolvers:piqp"]["iterations_max"] >= 1
    assert result["recording_fallbacks"] == 0 and result["qps_without_reference"] == 0
    assert 0 < result["plan_qp_ms"]["median_ms"] < result["plan_ms"]["median_ms"]
    assert result["forecast_modes_median"] % 6 == 0 and result["forecast_modes_median"] > 0


def test_the_table_has_a_row_per_solver(result):
    table = format_qp_table(result)
    lines = table.splitlines()
    header = next(i for i, line in enumerate(lines) if line.startswith("| solver |"))
    assert lines[header + 2].startswith("| `osqp`") and lines[header + 3].startswith("| `qpsolvers:piqp` |")
    assert len(lines[header + 3].split("|")) == len(lines[header].split("|"))
    assert f"{result['solvers']['qpsolvers:piqp']['median_ms']:.2f}" in lines[header + 3]
    assert "`plan()` without prediction" in table


def test_an_unknown_solver_fails_before_recording():
    with pytest.raises(ValueError, match="unknown QP backend 'qpsolvers:nonexistent'"):
        qp_benchmark(steps=5, solvers=["osqp", "qpsolvers:nonexistent"], progress=False)


def test_six_modes_forecasts_the_agents_asked_for():
    from tnt_plan.highway import SceneRecorder, make_env

    env = make_env("highway", seed=1, lanes_count=4, vehicles_density=2.0)
    recorder = SceneRecorder()
    recorder.reset(env)
    scene = recorder.scene()
    others = [int(a) for a in scene.agent_ids if a != scene.ego_id]
    forecasts = SixModes().predict(scene, others[:2])
    assert sorted(forecasts) == sorted(others[:2])
    forecast = forecasts[others[0]]
    assert forecast.trajectories.shape == (6, 30, 2) and forecast.probabilities.sum() == pytest.approx(1.0)
    start = scene.current(others[0])[:2]
    # Keep speed, accelerate, brake go straight; the two drifts end a lane (4 m) either side.
    offsets = forecast.trajectories[:, -1] - forecast.trajectories[0, -1]
    heading = scene.current(others[0])[4]
    normal = np.array([-np.sin(heading), np.cos(heading)])
    np.testing.assert_allclose(offsets[[3, 4]] @ normal, [4.0, -4.0], atol=1e-9)
    assert np.linalg.norm(forecast.trajectories[5, -1] - start) <= np.linalg.norm(forecast.trajectories[0, -1] - start)
    assert set(SixModes().predict(scene)) == set(others)
