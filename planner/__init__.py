"""Receding-horizon MPC planner with probability-weighted collision constraints."""

from planner.planner import Plan, Planner, PlannerConfig

__all__ = ["Plan", "Planner", "PlannerConfig"]
