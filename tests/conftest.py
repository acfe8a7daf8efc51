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


def two_lane_scene(agents: dict, ego_speed=25.0):
    """Lanes a:b:0 (y = 0) and a:b:1 (y = 4) along +x; the ego (id 0) at the origin in lane 0, every
    vehicle 5 x 2 m, with 1 s of constant-velocity history.

    :param agents: {id: (x, y, vx, vy, heading)}
    """
    import numpy as np

    from tnt_plan.scene import DT, Lane, Scene

    ids = [0, *agents]
    states = [(0.0, 0.0, ego_speed, 0.0, 0.0), *agents.values()]
    history = np.zeros((len(ids), 11, 5))
    for row, (x, y, vx, vy, heading) in enumerate(states):
        back = (np.arange(11) - 10)[:, None] * DT
        history[row] = np.hstack([np.array([x, y]) + back * np.array([vx, vy]), np.tile([vx, vy, heading], (11, 1))])
    x = np.arange(-50.0, 300.0)
    lanes = [Lane(f"a:b:{i}", np.stack([x, np.full_like(x, 4.0 * i)], axis=1), 4.0, 30.0) for i in range(2)]
    return Scene(0.0, DT, np.array(ids), 0, history, np.ones(history.shape[:2], bool), np.tile([5.0, 2.0], (len(ids), 1)), lanes)
