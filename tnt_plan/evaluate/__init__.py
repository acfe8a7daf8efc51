"""Closed-loop and open-loop evaluation: baselines, metrics, reports."""
