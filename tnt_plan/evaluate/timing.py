"""How the benchmarks time things and say where: one timing summary, one machine description."""

from __future__ import annotations

import os
import platform
import time
from importlib import metadata

import numpy as np


def timing_summary(seconds) -> dict:
    """Median, p95 and p99 [ms] and the count of some durations [s] (the keys every report uses)."""
    ms = np.asarray(seconds, dtype=float) * 1000.0
    if not len(ms):
        return {"median_ms": None, "p95_ms": None, "p99_ms": None, "count": 0}
    return {"median_ms": float(np.median(ms)), "p95_ms": float(np.percentile(ms, 95)), "p99_ms": float(np.percentile(ms, 99)), "count": int(len(ms))}


def time_calls(function, repeats: int, warmup: int = 3) -> dict:
    """``timing_summary`` of ``repeats`` calls of ``function()``, after ``warmup`` untimed ones."""
    for _ in range(warmup):
        function()
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        samples.append(time.perf_counter() - start)
    return timing_summary(samples)


def _cpu_model() -> str | None:
    try:  # platform.processor() is only the architecture on Linux
        with open("/proc/cpuinfo") as cpuinfo:
            return next((line.split(":", 1)[1].strip() for line in cpuinfo if line.startswith("model name")), None)
    except OSError:
        return None


def machine(packages=()) -> dict:
    """The machine a measurement ran on: CPU model and count, platform, Python, and the versions of ``packages``."""
    versions = {}
    for name in sorted(packages):
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "unknown"
    return {"processor": platform.processor() or platform.machine(), "cpu_model": _cpu_model(), "cpu_count": os.cpu_count(),
            "platform": platform.platform(), "python": platform.python_version(), "versions": versions}  # fmt: skip


def machine_summary() -> str:
    """``machine()`` in one line, as reports print it: "CPU model, N cores"."""
    return f"{_cpu_model() or platform.processor() or platform.machine()}, {os.cpu_count()} cores"
