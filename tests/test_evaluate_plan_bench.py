"""``tnt-plan bench plan``'s measurement, on a few steps (the figures themselves are in BENCHMARKS.md)."""

from tnt_plan.evaluate.plan_bench import plan_latency


def test_the_tree_is_timed_beside_the_single_plan_on_the_same_steps():
    result = plan_latency(agents=10, modes=6, steps=6, warmup=2, closed_loop_steps=0, branches=(1, 2))
    assert list(result["tree"]) == ["2"]  # max_branches = 1 is the single plan itself
    tree, single = result["tree"]["2"], result["scene"]["plan"]
    assert tree["plan"]["count"] == single["count"] == 6
    assert 0 < tree["tree_steps"] <= 6 and tree["plan"]["median_ms"] > 0
    assert "closed_loop" not in result
