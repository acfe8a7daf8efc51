"""The tracker: smooths noisy detections, coasts missed ones, passes exact ones through, refuses bad input."""

import numpy as np
import pytest
from conftest import recorded_scenes

from tnt_plan.evaluate.loop.faults import Faults, FaultSettings
from tnt_plan.tracking import Tracker


@pytest.fixture(scope="module")
def scenes():
    """40 consecutive recorded highway scenes (IDM traffic, the ego coasting)."""
    return recorded_scenes(seed=3, steps=40)


def _position_errors(tracked, truth):
    """Current position errors of the non-ego agents both scenes have."""
    errors = []
    for agent in tracked.agent_ids:
        if agent != truth.ego_id and agent in truth.agent_ids:
            errors.append(tracked.current(agent)[:2] - truth.current(agent)[:2])
    return np.array(errors)


def test_noisy_positions_come_out_closer_to_the_truth(scenes):
    faults, tracker = Faults(FaultSettings(position_noise=1.0), 1000), Tracker(position_sigma=1.0)
    raw, filtered = [], []
    for scene in scenes:
        perceived = faults.perceive(scene)
        tracked = tracker.update(perceived)
        if scene.time >= 2.0:  # the filter has converged
            raw.append(_position_errors(perceived, scene))
            filtered.append(_position_errors(tracked, scene))
    raw_rms, filtered_rms = np.sqrt(np.mean(np.concatenate(raw) ** 2)), np.sqrt(np.mean(np.concatenate(filtered) ** 2))
    assert 0.85 < raw_rms < 1.15
    assert filtered_rms < 0.5 * raw_rms, (raw_rms, filtered_rms)


def test_a_missed_agent_is_coasted_on_its_track_then_dropped(scenes):
    tracker = Tracker(position_sigma=0.0, max_coast=3)
    for scene in scenes[:10]:
        tracker.update(scene)
    truth = scenes[10]
    agent = int(next(a for a in truth.agent_ids if a != truth.ego_id))
    keep = truth.agent_ids != agent
    missing = type(truth)(truth.time, truth.dt, truth.agent_ids[keep], truth.ego_id, truth.history[keep], truth.valid[keep], truth.size[keep],
                          truth.lanes, truth.lane_region)  # fmt: skip
    tracked = tracker.update(missing)
    assert agent in tracked.agent_ids and tracker.coasted == 1
    # Carried at its velocity: within centimetres of where it really is after 0.1 s of IDM driving.
    assert np.linalg.norm(tracked.current(agent)[:2] - truth.current(agent)[:2]) < 0.1
    assert tracked.valid[tracked.index_of(agent)].all()
    later = scenes[11:16]
    for scene in later:
        keep = scene.agent_ids != agent
        tracked = tracker.update(type(scene)(scene.time, scene.dt, scene.agent_ids[keep], scene.ego_id, scene.history[keep], scene.valid[keep],
                                             scene.size[keep], scene.lanes, scene.lane_region))  # fmt: skip
    assert agent not in tracked.agent_ids, "dropped after max_coast steps unseen"


def test_exact_detections_pass_through_almost_unchanged(scenes):
    tracker = Tracker(position_sigma=0.0)
    for scene in scenes:
        tracked = tracker.update(scene)
    assert set(tracked.agent_ids.tolist()) == set(scene.agent_ids.tolist())
    assert np.abs(_position_errors(tracked, scene)).max() < 0.05
    ego = scene.index_of(scene.ego_id)
    np.testing.assert_array_equal(tracked.history[tracked.index_of(scene.ego_id)], scene.history[ego])


def test_a_repeated_step_gives_the_same_scene_and_time_going_back_starts_over(scenes):
    tracker = Tracker(position_sigma=0.5)
    first = tracker.update(scenes[5])
    assert tracker.update(scenes[5]) is first
    tracker.update(scenes[6])
    restarted = tracker.update(scenes[0])
    assert restarted.time == scenes[0].time and tracker.coasted == 0


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="position_sigma"):
        Tracker(position_sigma=float("nan"))
    with pytest.raises(ValueError, match="max_coast"):
        Tracker(position_sigma=0.5, max_coast=-1)
    with pytest.raises(ValueError, match="Scene"):
        Tracker(position_sigma=0.5).update("not a scene")


def test_the_tracked_scene_carries_each_tracks_covariance(scenes):
    noisy, faults = Tracker(position_sigma=1.0), Faults(FaultSettings(position_noise=1.0), 1000)
    for scene in scenes[:20]:
        tracked = noisy.update(faults.perceive(scene))
    cov = tracked.state_cov
    ego = tracked.index_of(tracked.ego_id)
    np.testing.assert_array_equal(cov[ego], 0.0)
    others = np.delete(np.arange(tracked.num_agents), ego)
    position_var = cov[others][:, [0, 1], [0, 1]]
    # Filtered: less than the detections' 1 m^2, far from none; x and y tracked alike.
    assert np.all((position_var > 0.05) & (position_var < 1.0)), position_var
    # Exact detections: zero for an agent seen now, growing for one coasted.
    exact = Tracker(position_sigma=0.0)
    for scene in scenes[:10]:
        exact.update(scene)
    truth = scenes[10]
    agent = int(next(a for a in truth.agent_ids if a != truth.ego_id))
    keep = truth.agent_ids != agent
    tracked = exact.update(type(truth)(truth.time, truth.dt, truth.agent_ids[keep], truth.ego_id, truth.history[keep], truth.valid[keep],
                                       truth.size[keep], truth.lanes, truth.lane_region))  # fmt: skip
    seen = [tracked.index_of(a) for a in tracked.agent_ids if a not in (agent, tracked.ego_id)]
    np.testing.assert_array_equal(tracked.state_cov[seen], 0.0)
    assert tracked.state_cov[tracked.index_of(agent), 0, 0] > 0.0
