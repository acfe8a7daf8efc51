"""The one timing summary and machine description every benchmark and report uses."""

import pytest

from tnt_plan.evaluate.timing import machine, machine_summary, time_calls, timing_summary


def test_timing_summary_is_in_milliseconds_with_its_count():
    summary = timing_summary([0.001, 0.002, 0.003, 0.010])
    assert summary["median_ms"] == pytest.approx(2.5) and summary["count"] == 4
    assert summary["median_ms"] <= summary["p95_ms"] <= summary["p99_ms"] <= 10.0
    assert timing_summary([]) == {"median_ms": None, "p95_ms": None, "p99_ms": None, "count": 0}


def test_time_calls_times_only_the_repeats():
    calls = []
    summary = time_calls(lambda: calls.append(1), repeats=5, warmup=2)
    assert len(calls) == 7 and summary["count"] == 5


def test_the_machine_says_its_cpus_and_the_versions_asked_for():
    described = machine({"numpy"})
    assert described["cpu_count"] >= 1 and described["versions"]["numpy"] != "unknown"
    assert machine({"no-such-distribution"})["versions"] == {"no-such-distribution": "unknown"}
    assert machine_summary().endswith(f"{described['cpu_count']} cores")
