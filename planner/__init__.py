"""Receding-horizon MPC planner with probability-weighted collision constraints."""

from planner.config import BoundSettings, CollisionSettings, CostWeights, JunctionSettings, LaneChoiceSettings, PlannerConfig, SolverSettings, TreeSettings
from planner.errors import PlanningError
from planner.planner import Plan, Planner

__all__ = ["BoundSettings", "CollisionSettings", "CostWeights", "JunctionSettings", "LaneChoiceSettings", "Plan", "Planner", "PlannerConfig", "PlanningError",
           "SolverSettings", "TreeSettings"]  # fmt: skip
