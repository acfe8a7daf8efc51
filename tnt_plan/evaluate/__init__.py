"""Closed-loop and open-loop evaluation: runners, metrics, benchmarks, reports."""
