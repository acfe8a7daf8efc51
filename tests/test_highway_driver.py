"""The Driver: a Planner in short closed loops in highway-env (real OSQP solves)."""


import numpy as np
import pytest

from planner import Planner, PlannerConfig
from planner.lanes import parse_lane_id
from tnt_plan.forecast import ConstantVelocity
from tnt_plan.highway import Driver, drive_seeds, make_env


def test_highway_closed_loop_without_collision_or_fallbacks():
    env = make_env("highway", seed=0)
    driver = Driver(Planner(ConstantVelocity(), strict=True))  # a fallback would raise PlanningError
    fallbacks, speeds = 0, []
    for _ in range(50):
        action = driver.act(env)
        assert action.shape == (2,) and action.dtype == np.float32 and np.all(np.abs(action) <= 1.0)
        fallbacks += driver.last_plan.fallback
        env.step(action)
        assert not env.unwrapped.vehicle.crashed
        speeds.append(env.unwrapped.vehicle.speed)
    assert fallbacks == 0
    assert np.mean(speeds) > 18.0
    assert driver.recorder.step == 49  # the first call starts the recording


def test_drive_seeds_splits_the_steps_over_fresh_episodes():
    driver = Driver(Planner(ConstantVelocity(), strict=True))
    starts, episodes = {}, []
    for episode in drive_seeds(driver, "highway", seeds=(3, 4), steps=7):
        episodes.append(episode)
        starts.setdefault(episode, driver.recorder.vehicle(0).position.copy())
        assert not driver.last_plan.fallback
    assert episodes == [0, 0, 0, 0, 1, 1, 1]
    # Each seed is its own episode from its own first state: the recording restarted.
    first = make_env("highway", seed=4).unwrapped.vehicle.position
    assert np.allclose(starts[1], first) and not np.allclose(starts[0], starts[1])


@pytest.mark.parametrize("scenario", ["merge", "roundabout", "intersection", "exit"])
def test_one_step_at_each_junction_follows_the_route(scenario):
    env = make_env(scenario, seed=0)
    driver = Driver(Planner(ConstantVelocity(), strict=True))
    action = driver.act(env)
    assert action.shape == (2,) and np.all(np.abs(action) <= 1.0)
    plan = driver.last_plan
    assert not plan.fallback, plan.status
    route = driver.route(env)
    assert route and parse_lane_id(plan.lane_id)[:2] in {(e.start, e.end) for e in route}
    env.step(action)
    assert not env.unwrapped.vehicle.crashed


def test_act_starts_over_when_the_env_is_reset_underneath():
    env = make_env("highway", seed=1)
    driver = Driver(Planner(ConstantVelocity()))
    for _ in range(3):
        env.step(driver.act(env))
    assert driver.recorder.step == 2
    env.reset(seed=2)
    driver.act(env)
    assert driver.recorder.step == 0


def test_act_checks_the_env_matches_the_model():
    env = make_env("highway", seed=0, simulation_frequency=20)
    with pytest.raises(ValueError, match="substeps=2"):
        Driver(Planner(ConstantVelocity())).act(env)
    action = Driver(Planner(ConstantVelocity(), PlannerConfig(substeps=2))).act(env)
    assert np.all(np.abs(action) <= 1.0)
    with pytest.raises(ValueError, match="plan"):
        Driver(ConstantVelocity())


def test_a_predictor_failing_every_other_step_does_not_end_the_episode():
    class Flaky(ConstantVelocity):
        calls = 0

        def predict(self, scene, agent_ids=None):
            self.calls += 1
            if self.calls % 2:
                raise RuntimeError("dropped frame")
            return super().predict(scene, agent_ids)

    env = make_env("highway", seed=3)
    driver = Driver(Planner(Flaky()))
    faults = []
    for _ in range(20):
        env.step(driver.act(env))
        faults.append(driver.last_plan.prediction_fault)
        assert not driver.last_plan.fallback, driver.last_plan.status
    assert faults.count("RuntimeError: dropped frame") == 10 and faults.count("") == 10
    assert not env.unwrapped.vehicle.crashed
