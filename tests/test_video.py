"""Closed-loop video frames (real highway-env rendering, real TNT forecasts) and video files."""

import imageio.v3 as iio
import numpy as np
import pytest

from planner import Planner, PlannerConfig
from predictor import TNT
from tnt_plan.evaluate.report.video import (
    BRANCH_COLOURS,
    EGO_PLAN,
    EXPLAINED,
    blank_frames,
    check_explain,
    draw_frame,
    save_video,
)
from tnt_plan.highway import Driver, find_scenario, make_env


BAND_ROWS = 80  # more than either band: one line on top, two of legend below


def colour_pixels(frame, colour, tolerance=12):
    """Pixels of ``colour`` on the road: the rows between the bands (the legend has every colour)."""
    road = frame[BAND_ROWS:-BAND_ROWS]
    return int((np.abs(road.astype(int) - np.array(colour)).max(axis=2) <= tolerance).sum())


@pytest.fixture(scope="module")
def planned_env():
    env = make_env("highway", seed=0, lanes_count=4, vehicles_density=2.0, **find_scenario("highway").screen)
    env.reset(seed=0)
    driver = Driver(Planner(predictor=TNT(explain_targets=True)))
    for _ in range(3):
        env.step(driver.act(env))
    driver.act(env)
    yield env, driver.last_plan
    env.close()


def test_frame_shows_the_plan_the_explained_agent_and_the_heads_up_line(planned_env):
    env, plan = planned_env
    frame = draw_frame(env, plan, predictor="TNT", fallbacks=2)
    assert frame.dtype == np.uint8 and frame.shape[1] == 1280 and frame.shape[0] % 16 == 0
    assert frame.shape[0] > env.render().shape[0]  # the bands
    assert not blank_frames([frame])
    assert colour_pixels(frame, EGO_PLAN) > 50
    assert colour_pixels(frame, EXPLAINED) > 20
    none = draw_frame(env, plan, predictor="TNT", explain="none")
    assert colour_pixels(none, EXPLAINED) == 0
    every = draw_frame(env, plan, predictor="TNT", explain="all")
    assert colour_pixels(every, EXPLAINED) > colour_pixels(frame, EXPLAINED)
    # The heads-up band differs when what it reports differs.
    other = draw_frame(env, plan, predictor="TNT", fallbacks=7)
    assert not np.array_equal(other[:20], frame[:20])


def test_an_agent_id_picks_whom_to_explain_and_bad_choices_are_refused(planned_env):
    env, plan = planned_env
    agent = sorted(plan.forecasts)[-1]
    frame = draw_frame(env, plan, explain=agent)
    assert colour_pixels(frame, EXPLAINED) > 0
    for bad in ("nobody", 1.5j, None):
        with pytest.raises(ValueError, match="explain"):
            check_explain(bad)
    with pytest.raises(ValueError, match="explain"):
        draw_frame(env, plan, explain="nobody")


def test_blank_frames_finds_a_uniform_rendering():
    drawn = np.zeros((64, 64, 3), np.uint8)
    drawn[20:44, ::3] = 255
    assert blank_frames([np.full((64, 64, 3), 100, np.uint8), drawn]) == [0]


@pytest.mark.parametrize("suffix", [".gif", ".mp4"])
def test_save_video_round_trip(tmp_path, suffix):
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 255, (96, 128, 3), dtype=np.uint8) for _ in range(5)]
    path = tmp_path / f"clip{suffix}"
    save_video(frames, path)
    read = iio.imread(path, index=None, **({"plugin": "FFMPEG"} if suffix == ".mp4" else {}))
    assert len(read) == 5 and read.shape[1:3] == (96, 128)
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]  # no temporary file left


def test_save_video_refuses_bad_paths_and_no_frames(tmp_path):
    with pytest.raises(ValueError, match="suffix"):
        save_video([np.zeros((16, 16, 3), np.uint8)], tmp_path / "clip.avi")
    with pytest.raises(ValueError, match="no frames"):
        save_video([], tmp_path / "clip.gif")


def test_a_tree_is_drawn_branch_by_branch_with_its_prefix():
    env = make_env("highway", seed=2, **find_scenario("highway").closed_loop, **find_scenario("highway").screen)
    env.reset(seed=2)
    driver = Driver(Planner(predictor=TNT(explain_targets=True), config=PlannerConfig(max_branches=4)))
    for _ in range(10):
        action = driver.act(env)
        if driver.last_plan.tree is not None:
            break
        env.step(action)
    plan = driver.last_plan
    assert plan.tree is not None, "the tree branches within the first second of this dense highway"
    frame = draw_frame(env, plan, predictor="tnt", explain="none")
    env.close()
    assert colour_pixels(frame, EGO_PLAN) > 0, "the shared prefix"
    for branch in range(1, plan.tree.count):
        assert colour_pixels(frame, BRANCH_COLOURS[branch], tolerance=8) > 0, f"branch {branch}"


def test_frames_of_different_heights_are_padded_to_one(tmp_path):
    frames = [np.full((64, 32, 3), 200, np.uint8), np.full((80, 32, 3), 100, np.uint8)]
    save_video(frames, tmp_path / "clip.gif")
    back = iio.imread(tmp_path / "clip.gif", index=None)
    assert back.shape[:3] == (2, 80, 32)


def test_a_frame_names_its_cars_shows_only_what_it_draws_and_keeps_dots_off_cars(planned_env):
    from tnt_plan.evaluate.report.video import _heads_up, _on_a_vehicle, legend

    env, plan = planned_env
    unwrapped = env.unwrapped
    assert [kind for kind, _, _ in legend(tree=False, explained=False)] == ["plan", "line"], "no tree, no candidates: not in the legend"
    assert len(legend(tree=True, explained=True)) == 6
    # The legend band of a plan without a tree has no branch colour; one of a tree episode has.
    def teal_in_legend(frame):
        return int((np.abs(frame[-30:].astype(int) - np.array(BRANCH_COLOURS[1])).max(axis=2) <= 8).sum())

    assert teal_in_legend(draw_frame(env, plan, explain="none")) == 0
    assert teal_in_legend(draw_frame(env, plan, explain="none", tree=True)) > 0
    # Every car is labelled with its agent id, in white above it.
    plain = draw_frame(env, plan, explain="none")
    labelled = draw_frame(env, plan, explain="none", agents={0: unwrapped.vehicle})
    changed = np.abs(plain.astype(int) - labelled.astype(int)).max(axis=2) > 0
    rows, cols = np.nonzero(changed)
    x, y = unwrapped.viewer.sim_surface.pos2pix(*unwrapped.vehicle.position)
    assert changed.sum() > 10 and abs(np.median(cols) - x) < 15 and np.median(rows) < y + 32  # above the ego (32: the top band)
    # A car hides no candidate dot; an id asked for that has no forecast says so.
    ego = unwrapped.vehicle
    points = np.array([ego.position, ego.position + [20.0, 0.0]])
    np.testing.assert_array_equal(_on_a_vehicle(points, [ego]), [True, False])
    assert "agent 999: no TNT forecast now" in " ".join(_heads_up(unwrapped, plan, "tnt", 0, [], "999"))


def test_the_wide_strip_follows_the_road_not_the_ego_across_it(planned_env):
    from tnt_plan.evaluate.report.video import RoadCamera

    env, _ = planned_env
    unwrapped = env.unwrapped
    lanes = unwrapped.road.network.lanes_list()
    middle = 0.5 * (min(lane.start[1] for lane in lanes) + max(lane.start[1] for lane in lanes))
    position = RoadCamera(unwrapped).position
    assert position[0] == unwrapped.vehicle.position[0] and abs(position[1] - middle) < 1e-9
    frame = draw_frame(env)
    road_rows = frame[32:-32].reshape(-1, frame.shape[1], 3)
    white = (road_rows.min(axis=2) > 200).sum(axis=1) > 0.3 * frame.shape[1]  # the solid road edges
    assert white[:30].any() and white[-30:].any(), "both edges of the road in view, near the strip's top and bottom"
