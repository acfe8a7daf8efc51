import numpy as np
import pytest

from tnt_plan import AgentForecast, Lane, Scene
from tnt_plan.scene import resample_polyline


def make_scene(**overrides):
    fields = dict(
        time=1.0,
        dt=0.1,
        agent_ids=np.array([0, 7]),
        ego_id=0,
        history=np.zeros((2, 11, 5)),
        valid=np.ones((2, 11), dtype=bool),
        size=np.array([[5.0, 2.0], [5.0, 2.0]]),
        lanes=[Lane("a:b:0", np.stack([np.arange(10.0), np.zeros(10)], axis=1), 4.0)],
    )
    fields.update(overrides)
    return Scene(**fields)


def test_valid_scene_and_accessors():
    history = np.zeros((2, 11, 5))
    history[1, -1] = [3.0, 4.0, 1.0, 0.0, 0.2]
    scene = make_scene(history=history)
    assert scene.num_agents == 2 and scene.history_steps == 10
    assert scene.index_of(7) == 1
    np.testing.assert_allclose(scene.current(7), [3.0, 4.0, 1.0, 0.0, 0.2])
    with pytest.raises(ValueError, match="not in the scene"):
        scene.index_of(3)


@pytest.mark.parametrize(
    "overrides, field",
    [
        (dict(history=np.zeros((2, 11, 4))), "history"),
        (dict(history=np.zeros((3, 11, 5))), "history"),
        (dict(valid=np.ones((2, 10), dtype=bool)), "valid"),
        (dict(valid=np.ones((2, 11))), "valid"),
        (dict(size=np.ones((2, 3))), "size"),
        (dict(size=np.array([[5.0, 2.0], [0.0, 2.0]])), "size"),
        (dict(agent_ids=np.array([4, 4]), ego_id=4), "duplicate"),
        (dict(agent_ids=np.array([], dtype=int)), "agent_ids"),
        (dict(agent_ids=np.array([0.0, 1.0])), "agent_ids"),
        (dict(ego_id=3), "ego_id"),
        (dict(dt=0.0), "dt"),
        (dict(time=np.nan), "time"),
        (dict(lanes=["not a lane"]), "lanes"),
        (dict(ego_plan=np.zeros((30, 3))), "ego_plan"),
        (dict(ego_plan=np.zeros((0, 2))), "ego_plan"),
        (dict(ego_plan=np.zeros(30)), "ego_plan"),
        (dict(ego_plan=np.full((30, 2), np.nan)), "ego_plan"),
    ],
)
def test_bad_scene_names_the_field(overrides, field):
    with pytest.raises(ValueError, match=field):
        make_scene(**overrides)


def test_ego_plan_is_optional_and_kept_as_floats():
    assert make_scene().ego_plan is None
    plan = make_scene(ego_plan=[[1, 0], [2, 0]]).ego_plan
    assert plan.dtype == float and plan.shape == (2, 2)


def test_nan_only_matters_in_valid_entries():
    history = np.zeros((2, 11, 5))
    valid = np.ones((2, 11), dtype=bool)
    history[1, 0] = np.nan
    valid[1, 0] = False
    make_scene(history=history, valid=valid)  # masked NaN is fine
    valid[1, 0] = True
    with pytest.raises(ValueError, match="history"):
        make_scene(history=history, valid=valid)
    history[1, 0] = np.inf
    with pytest.raises(ValueError, match="history"):
        make_scene(history=history, valid=valid)


def test_agent_must_be_observed_now():
    valid = np.ones((2, 11), dtype=bool)
    valid[1, -1] = False
    with pytest.raises(ValueError, match="valid"):
        make_scene(valid=valid)


@pytest.mark.parametrize(
    "centerline, width, message",
    [
        (np.zeros((3, 3)), 4.0, "centerline"),
        (np.zeros((0, 2)), 4.0, "centerline"),
        (np.array([[0.0, 0.0], [np.nan, 1.0]]), 4.0, "centerline"),
        (np.zeros((3, 2)), -1.0, "width"),
    ],
)
def test_bad_lane(centerline, width, message):
    with pytest.raises(ValueError, match=message):
        Lane("x", centerline, width)


def test_lane_crop_keeps_longest_run_in_order():
    # A U-shaped lane leaves the disc around its ends twice; the longest inside run is kept.
    theta = np.linspace(0, np.pi, 200)
    points = np.stack([10 * np.cos(theta), 10 * np.sin(theta)], axis=1)
    lane = Lane("u", points)
    cropped = lane.crop(np.array([10.0, 0.0]), 8.0)
    assert cropped is not None and 0 < len(cropped.centerline) < len(points)
    assert np.all(np.linalg.norm(cropped.centerline - [10.0, 0.0], axis=1) <= 8.0)
    np.testing.assert_array_equal(cropped.centerline, points[: len(cropped.centerline)])
    assert lane.crop(np.array([100.0, 100.0]), 5.0) is None


def test_resample_polyline_spacing():
    points = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 5.5]])
    resampled = resample_polyline(points, 1.0)
    gaps = np.linalg.norm(np.diff(resampled, axis=0), axis=1)
    np.testing.assert_allclose(gaps[:-1], 1.0, atol=0.3)  # corners shorten one chord
    np.testing.assert_allclose(resampled[[0, -1]], points[[0, -1]])
    with pytest.raises(ValueError, match="spacing"):
        resample_polyline(points, 0.0)


def make_forecast(**overrides):
    fields = dict(agent_id=3, trajectories=np.zeros((3, 30, 2)), probabilities=np.array([0.5, 0.3, 0.2]), dt=0.1)
    fields.update(overrides)
    return AgentForecast(**fields)


def test_valid_forecast():
    forecast = make_forecast()
    assert forecast.num_modes == 3 and forecast.horizon == 30


@pytest.mark.parametrize(
    "overrides, message",
    [
        (dict(trajectories=np.zeros((3, 30))), "trajectories"),
        (dict(trajectories=np.full((3, 30, 2), np.nan)), "trajectories"),
        (dict(probabilities=np.array([0.5, 0.5])), "probabilities"),
        (dict(probabilities=np.array([1.2, 0.0, -0.2])), "non-negative"),
        (dict(probabilities=np.array([0.5, 0.3, 0.1])), "sum to 1"),
        (dict(probabilities=np.array([0.2, 0.3, 0.5])), "sorted"),
        (dict(probabilities=np.array([np.nan, 0.5, 0.5])), "probabilities"),
        (dict(dt=-0.1), "dt"),
    ],
)
def test_bad_forecast_names_the_problem(overrides, message):
    with pytest.raises(ValueError, match=message):
        make_forecast(**overrides)


def test_top_level_imports():
    import tnt_plan
    from tnt_plan.forecast import Predictor

    assert tnt_plan.Scene is Scene and tnt_plan.Predictor is Predictor


def test_a_cut_lane_keeps_its_distance_along_the_map_lane():
    from tnt_plan.scene import Lane

    xs = np.arange(0.0, 50.0)
    lane = Lane("a:b:0", np.stack([xs, np.zeros_like(xs)], 1), start=100.0)
    cut = lane.crop(np.array([30.0, 0.0]), 5.0)
    assert cut.centerline[0, 0] == 25.0 and cut.start == pytest.approx(125.0)
    assert cut.crop(np.array([30.0, 0.0]), 2.0).start == pytest.approx(128.0)
    with pytest.raises(ValueError, match="start"):
        Lane("x", np.zeros((2, 2)) + [[0, 0], [1, 0]], start=np.nan)


def test_lane_region_says_what_the_lanes_cover():
    import dataclasses

    from tnt_plan.scene import Lane

    history = np.zeros((1, 1, 5))
    scene = Scene(0.0, 0.1, np.array([0]), 0, history, np.ones((1, 1), bool), np.ones((1, 2)), [Lane("l", np.array([[0.0, 0], [1, 0]]))])
    assert scene.covers(np.array([1e6, 0.0]), 100.0), "no region: the lanes are the whole map"
    scene = dataclasses.replace(scene, lane_region=(np.array([0.0, 0.0]), 150.0))
    assert scene.covers(np.array([50.0, 0.0]), 100.0) and not scene.covers(np.array([51.0, 0.0]), 100.0)
    for bad in ((np.zeros(3), 1.0), (np.zeros(2), -1.0), (np.zeros(2), np.nan), "everywhere"):
        with pytest.raises(ValueError, match="lane_region"):
            dataclasses.replace(scene, lane_region=bad)
