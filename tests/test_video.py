"""Closed-loop video frames (real highway-env rendering, real TNT forecasts) and video files."""

import itertools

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


BAND_ROWS = 32  # more than either band: one line each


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
    assert [kind for kind, _, _ in legend(tree=False, explained=False)] == ["plan", "forecast"], "no tree, no candidates: not in the legend"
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


# A fake env: a grey road view at 10 px/m with its origin at world (0, 0), and no camera to move. What the frame
# draws on it is exactly what the plan holds.
GREY = (100, 100, 100)


class FakeVehicle:
    LENGTH, WIDTH = 5.0, 2.0

    def __init__(self, x, y):
        self.position, self.heading, self.speed = np.array([x, y], float), 0.0, 10.0


class FakeEnv:
    def __init__(self, width=1280, height=208, cars=()):
        self.unwrapped = self
        surface = type("Surface", (), {"scaling": 10.0, "pos2pix": lambda self, x, y: (int(round(10 * x)), int(round(10 * y)))})()
        self.viewer = type("Viewer", (), {"sim_surface": surface, "observer_vehicle": object()})()
        self.config = {"screen_width": width, "screen_height": height}
        self.vehicle = FakeVehicle(10.0, 10.0)
        self.road = type("Road", (), {"vehicles": [self.vehicle, *cars]})()
        self.time, self.size = 1.0, (width, height)

    def render(self):
        return np.full((self.size[1], self.size[0], 3), GREY, np.uint8)


def straight(start, velocity, steps=30):
    """(steps, 2) positions at dt, 2 dt, ... from ``start`` at ``velocity`` [m/s]."""
    from tnt_plan.scene import DT

    return np.asarray(start, float) + np.outer(np.arange(1, steps + 1) * DT, velocity)


def fake_plan(forecasts, ego=(10.0, 10.0), speed=5.0):
    from types import SimpleNamespace

    trajectory = np.zeros((31, 4))
    trajectory[:, :2] = np.concatenate([[ego], straight(ego, [speed, 0.0])])
    return SimpleNamespace(forecasts=forecasts, trajectory=trajectory, tree=None, status="solved")


def forecast(agent, paths, probabilities, explained=False):
    from tnt_plan.forecast import AgentForecast, TargetSelection

    paths = np.asarray(paths, float)
    selection = None
    if explained:
        ends = paths[:, -1]
        selection = TargetSelection(ends, np.full(len(ends), 1.0 / len(ends)), ends, np.full(len(ends), 1.0 / len(ends)))
    return AgentForecast(agent, paths, np.asarray(probabilities, float), target_selection=selection)


def road_of(frame, env):
    """The road view of a frame: the bands are BAND_COLOUR in the left margin, the fake road is grey."""
    margin = frame[:, 2]
    rows = np.flatnonzero((margin == GREY).all(axis=1))
    return frame[rows[0] : rows[-1] + 1], rows[0]


def test_forecasts_have_a_dot_each_second_and_are_drawn_thicker():
    from tnt_plan.evaluate.report.video import FORECAST

    env = FakeEnv()
    path = straight([20.0, 10.0], [10.0, 0.0])  # along y = 10 m (pixel row 100), 10 m a second
    frame = draw_frame(env, fake_plan({5: forecast(5, [path], [1.0])}, ego=(10.0, 15.0)), explain="none")
    road, _ = road_of(frame, env)

    def across(x):
        """Rows of forecast orange in pixel column ``x``."""
        return int((np.abs(road[:, x].astype(int) - FORECAST).max(axis=1) <= 40).sum())

    for second in (1, 2, 3):
        x = int(round(10 * (20.0 + 10.0 * second)))
        assert across(x) >= 6, f"a dot at {second} s"
        assert across(x - 50) >= 3, "the line half a second before, at least 3 px thick"
        assert across(x - 50) < across(x)


def test_paths_out_of_view_draw_nothing_and_paths_leaving_it_are_cut():
    env = FakeEnv()
    empty = draw_frame(env, fake_plan({}), explain="all")
    # Agent 7 sits 100 m ahead of the 128 m view and agent 8 100 m behind it, heading further away (no mode in
    # view), and agent 9 20 m below the view, driving across it (its car is never seen); all explained ("all").
    away = {
        7: forecast(7, [straight([228.0, 10.0], [10.0, 0.0]), straight([228.0, 10.0], [10.0, 3.0])], [0.6, 0.4], explained=True),
        8: forecast(8, [straight([-100.0, 10.0], [-10.0, 0.0])], [1.0], explained=True),
        9: forecast(9, [straight([60.0, 40.8], [0.0, -10.0])], [1.0], explained=True),
    }
    frame = draw_frame(env, fake_plan(away), explain="all")
    np.testing.assert_array_equal(road_of(frame, env)[0], road_of(empty, env)[0])
    # Known cars: one just behind the view (its front half a metre out of it) driving in is not drawn, one whose
    # front is in view is.
    hidden, showing = FakeVehicle(-3.0, 5.0), FakeVehicle(-2.0, 15.0)
    entering = {1: forecast(1, [straight([-3.0, 5.0], [20.0, 0.0])], [1.0]), 2: forecast(2, [straight([-2.0, 15.0], [20.0, 0.0])], [1.0])}
    frame = draw_frame(env, fake_plan(entering), explain="none", agents={1: hidden, 2: showing})
    road, top = road_of(frame, env)
    changed = np.abs(road.astype(int) - road_of(empty, env)[0].astype(int)).max(axis=2) > 0
    assert not changed[40:60].any() and changed[140:160].any(), "car 1's lane (row 50) empty, car 2's (row 150) drawn"
    # A car in view whose mode leaves it: drawn up to the border, its probability not tagged at the border.
    leaving = draw_frame(env, fake_plan({3: forecast(3, [straight([100.0, 5.0], [15.0, 0.0])], [1.0], explained=True)}), explain="all")
    road, _ = road_of(leaving, env)
    changed = np.abs(road.astype(int) - road_of(empty, env)[0].astype(int)).max(axis=2) > 0
    assert changed[:, 1270:].any(), "the path reaches the right border"
    assert not (road[:, 1200:].min(axis=2) > 230).any(), "no white probability tag at the border"


def test_the_scale_bar_reads_on_a_white_road_edge():
    from PIL import Image, ImageDraw

    from tnt_plan.evaluate.report.video import _draw_scale

    white = Image.new("RGBA", (300, 60), (255, 255, 255, 255))
    overlay = Image.new("RGBA", white.size, (0, 0, 0, 0))
    _draw_scale(ImageDraw.Draw(overlay), type("Surface", (), {"scaling": 10.0})(), 60)
    pixels = np.asarray(Image.alpha_composite(white, overlay).convert("RGB")).astype(int)
    bar = pixels[40:, 10:115]  # the bar's own rows and columns, left of its "10 m"
    assert (bar.max(axis=2) < 120).sum() > 100, "a dark box or outline around the white bar"
    assert (bar.min(axis=2) > 230).sum() > 100, "the bar itself, white"


@pytest.mark.parametrize("size", [(1280, 208), (896, 640)])
def test_the_legend_takes_a_tenth_of_the_frame_at_most(size):
    env = FakeEnv(*size)
    plan = fake_plan({4: forecast(4, [straight([40.0, 5.0], [10.0, 0.0])], [1.0], explained=True)})
    for tree in (False, True):
        frame = draw_frame(env, plan, explain="all", tree=tree, predictor="tnt")
        _, top = road_of(frame, env)
        legend_rows = len(frame) - top - size[1]
        assert 0 < legend_rows <= 0.1 * len(frame), (tree, legend_rows, len(frame))
        assert top <= 0.1 * len(frame), "the heads-up band"


def test_a_crowded_frame_places_every_label_once_and_none_over_another(monkeypatch):
    import tnt_plan.evaluate.report.labels as labels_module
    from tnt_plan.evaluate.report.labels import overlaps

    placed = []

    def spy(labels, bounds, obstacles=()):
        boxes = place_labels(labels, bounds, obstacles)
        placed.append((labels, boxes, list(obstacles)))
        return boxes

    place_labels = labels_module.place_labels
    monkeypatch.setattr(labels_module, "place_labels", spy)
    # Five cars beside and ahead of the ego, close together, their six modes each ending within a few metres of
    # each other and of the ego's 1 s, 2 s and 3 s marks (the ego at 10 m/s from x = 10 m).
    cars = {agent: FakeVehicle(14.0 + 4 * agent, 10.0 + (-1) ** agent * 2.5) for agent in range(1, 6)}
    forecasts = {
        agent: forecast(agent, [straight(car.position, [speed, 0.3 * (mode - 2.5)]) for mode, speed in enumerate(np.linspace(2, 7, 6))],
                        np.linspace(6, 1, 6) / 21, explained=True)
        for agent, car in cars.items()
    }  # fmt: skip
    env = FakeEnv(cars=list(cars.values()))
    draw_frame(env, fake_plan(forecasts, speed=10.0), explain="all", agents={0: env.vehicle, **cars})
    (labels, boxes, obstacles), = placed
    texts = len(labels)
    assert texts == 3 + 6 + 5 * 6, "the ego's seconds, six ids and every mode's probability, placed together"
    kept = [box for box in boxes if box is not None]
    assert len(kept) >= 0.8 * texts
    for a, b in itertools.combinations(kept + obstacles, 2):
        assert not (overlaps(a, b) and (a in kept or b in kept)), (a, b)
    # Only probabilities are dropped, never the ego's seconds or an id.
    assert all(box is not None for label, box in zip(labels, boxes) if label.priority > 1)
