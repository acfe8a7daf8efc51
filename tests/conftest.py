import os
from pathlib import Path

import pytest

# pygame-ce 2.5's "dummy" video driver renders blank frames; SDL's "offscreen" driver draws them.
os.environ["SDL_VIDEODRIVER"] = "offscreen"

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


@pytest.fixture
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real data samples not found at {SHARED_DATA}")
    return SHARED_DATA


@pytest.fixture(scope="module")
def highway_scene():
    """A scene recorded as the planner records it: 4-lane highway, 30 vehicles, 1.2 s in."""
    import numpy as np

    from tnt_plan.highway import SceneRecorder, make_env

    env = make_env("highway", seed=4, lanes_count=4, vehicles_count=30)
    recorder = SceneRecorder()
    recorder.reset(env)
    for _ in range(12):
        env.step(np.array([0.0, 0.0], dtype=np.float32))
        recorder.record(env)
    return recorder.scene()


def recorded_scenes(seed: int, steps: int, lanes: int = 3, vehicles: int = 15) -> list:
    """``steps`` consecutive scenes of a highway recorded as the planner records them, the ego coasting."""
    import numpy as np

    from tnt_plan.highway import SceneRecorder, make_env

    env = make_env("highway", seed=seed, lanes_count=lanes, vehicles_count=vehicles)
    recorder = SceneRecorder()
    recorder.reset(env)
    scenes = []
    for _ in range(steps):
        env.step(np.zeros(2, dtype=np.float32))
        recorder.record(env)
        scenes.append(recorder.scene())
    return scenes
