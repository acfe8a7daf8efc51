"""``tnt-plan bench plan``'s measurement, on a few steps (the figures themselves are in BENCHMARKS.md)."""

import numpy as np

from planner.model import BicycleModel
from tnt_plan.evaluate.bench.plan import plan_latency


def test_the_tree_is_timed_beside_the_single_plan_on_the_same_steps():
    result = plan_latency(agents=10, modes=6, steps=6, warmup=2, closed_loop_steps=0, branches=(1, 2))
    assert result["busy"]["warm"]["plan"]["count"] == 6
    assert list(result["tree"]) == ["2"]  # max_branches = 1 is the single plan itself
    tree, single = result["tree"]["2"], result["scene"]["plan"]
    assert tree["plan"]["count"] == single["count"] == 6
    assert 0 < tree["tree_steps"] <= 6 and tree["plan"]["median_ms"] > 0
    assert "closed_loop" not in result


def test_the_busy_road_keeps_cars_around_the_ego_and_is_timed_warm_and_cold():
    from tnt_plan.evaluate.bench.plan import BusyRoad, busy_road_latency

    road = BusyRoad(seed=1)
    scene, forecasts = road.scene()
    ego = scene.current(0)
    others = scene.history[1:, -1]
    lanes = np.round(others[:, 1] / BusyRoad.WIDTH).astype(int)
    assert sorted(set(lanes)) == [0, 1, 2, 3] and len(forecasts) == len(others) == 11
    assert np.any((others[:, 0] > ego[0]) & (lanes == 1) & (others[:, 2] < ego[2]))  # a slower car ahead in the ego's lane
    model = BicycleModel()
    for _ in range(300):  # 30 s at 25 m/s: cars leaving the window come back at its other end
        road.advance(model, np.zeros(2))
    scene, _ = road.scene()
    relative = scene.history[1:, -1, 0] - scene.current(0)[0]
    assert np.all((relative >= BusyRoad.WINDOW[0]) & (relative <= BusyRoad.WINDOW[1] + 5))

    result = busy_road_latency(steps=4, warmup=1)
    for name in ("warm", "cold"):
        assert result[name]["plan"]["count"] == 4 and result[name]["plan_over_qp"] > 1.0
