import numpy as np

from tnt_plan.highway import SceneRecorder, make_env
from tnt_plan.highway.oracle import Oracle


def test_oracle_matches_the_real_future_when_the_ego_repeats_its_action():
    env = make_env("highway", seed=3, vehicles_count=20)
    recorder = SceneRecorder()
    recorder.reset(env)
    oracle, everyone = Oracle(horizon=10), Oracle(horizon=10, copy_range=1e9)
    oracle.bind(env)
    everyone.bind(env)
    scene = recorder.scene()
    forecasts, exact = oracle.predict(scene), everyone.predict(scene)
    action = np.array([0.0, 0.0], dtype=np.float32)  # zero acceleration and steering, as the copy assumes
    for _ in range(10):
        env.step(action)
        recorder.record(env)
    assert oracle.predict(scene, []) == {}
    ego = scene.current(scene.ego_id)[:2]
    for agent, forecast in forecasts.items():
        np.testing.assert_allclose(exact[agent].trajectories[0, -1], recorder.vehicle(agent).position, atol=1e-9)
        if np.linalg.norm(scene.current(agent)[:2] - ego) <= 60.0:  # the planner's forecast range
            # Leaving out vehicles beyond 200 m of the ego changes the IDM decisions of those near it by millimetres.
            np.testing.assert_allclose(forecast.trajectories[0, -1], recorder.vehicle(agent).position, atol=0.05)
        assert forecast.position_std is not None and forecast.position_std.max() == 0.0  # the true future: no error
