"""tnt-plan: prediction-aware motion planning with TNT forecasts and an MPC planner."""

from tnt_plan.forecast import AgentForecast, Predictor, TargetSelection
from tnt_plan.scene import Lane, Scene

__all__ = ["AgentForecast", "Lane", "Predictor", "Scene", "TargetSelection"]
__version__ = "0.1.0"
