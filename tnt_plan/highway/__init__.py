"""highway-env adapter: env factory, SceneRecorder, the planner's Driver, lane sampling and training data."""

from tnt_plan.highway.driver import Driver, drive_seeds
from tnt_plan.highway.envs import DT, SCENARIOS, Scenario, continuous_action, ego_destination, ego_route, find_scenario, hand_ego_to_idm, make_env
from tnt_plan.highway.lanes import LaneMap, sample_lane
from tnt_plan.highway.recorder import EGO_ID, SceneRecorder

__all__ = [
    "DT", "EGO_ID", "SCENARIOS", "Driver", "LaneMap", "Scenario", "SceneRecorder", "continuous_action", "drive_seeds", "ego_destination",
    "ego_route", "find_scenario", "hand_ego_to_idm", "make_env", "sample_lane",
]  # fmt: skip
