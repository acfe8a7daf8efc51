"""The busy road's controls against a recording: a change that means to move plans may move them this far, no farther.

The road (``tnt_plan.evaluate.bench.plan.BusyRoad``: 11 cars x 6 modes around the ego on four lanes) is driven by
the recorded controls, so every step plans on the recorded scene; the planner keeps its own warm start and
linearisation point. The recording is of 0ed8030, whose plans are b13bf45's to the bit. Write it again, after a
change that moves plans within the tolerance on purpose, with ``python tests/test_planner_busy_road.py``.
"""

import json
import sys
from pathlib import Path

import numpy as np

from planner import Planner
from tnt_plan.evaluate.bench.plan import BusyRoad, _Given

RECORDING = Path(__file__).parent / "data" / "busy_road_controls.json"
STEPS = 150
TOLERANCE = np.array([0.05, 0.002])  # applied acceleration [m/s^2] and steering [rad], every step


def applied_controls(recorded: np.ndarray | None) -> np.ndarray:
    """(STEPS, 2) the first control of each step's plan; the road advances by ``recorded`` (None: by the plans')."""
    planner, road, applied = Planner(_Given(), strict=True), BusyRoad(seed=0, modes=6), []
    for step in range(STEPS):
        scene, forecasts = road.scene()
        applied.append(planner.plan(scene, forecasts).controls[0])
        road.advance(planner.model, applied[-1] if recorded is None else recorded[step])
    return np.array(applied)


def test_the_busy_roads_controls_stay_within_the_tolerance_of_the_recording():
    recorded = np.array(json.loads(RECORDING.read_text())["controls"])
    gap = np.abs(applied_controls(recorded) - recorded).max(axis=0)
    assert np.all(gap <= TOLERANCE), f"largest gap: acceleration {gap[0]:.4f} m/s^2, steering {gap[1]:.5f} rad; tolerance {TOLERANCE}"


if __name__ == "__main__":
    RECORDING.parent.mkdir(exist_ok=True)
    RECORDING.write_text(json.dumps({"steps": STEPS, "controls": applied_controls(None).tolist()}) + "\n")
    print(f"wrote {RECORDING}", file=sys.stderr)
