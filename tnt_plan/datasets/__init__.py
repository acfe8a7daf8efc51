"""Real-data loaders into the Scene contract: Argoverse 2 scenarios and ETH/UCY pedestrian windows.

Imports only the vocabulary (``tnt_plan.scene``) and third-party libraries (numpy, pyarrow).
"""

from tnt_plan.datasets.argoverse2 import Av2Scenario, load_scenario
from tnt_plan.datasets.eth_ucy import (
    SPLITS,
    Windows,
    load_windows,
    split_files,
    test_windows,
    train_val_windows,
)

__all__ = [
    "SPLITS", "Av2Scenario", "Windows", "load_scenario", "load_windows", "split_files",
    "test_windows", "train_val_windows",
]  # fmt: skip
