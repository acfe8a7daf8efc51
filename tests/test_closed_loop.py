import hashlib
import json

import imageio.v3 as iio
import numpy as np
import pytest

from tnt_plan.cli import main
from tnt_plan.evaluate.loop.aggregate import aggregate
from tnt_plan.evaluate.loop.closed_loop import EpisodeTask, run_episode
from tnt_plan.evaluate.report.episode_video import Video
from tnt_plan.evaluate.report.video import blank_frames
from tnt_plan.highway import find_scenario

SHORT = {"duration": 1.5}


@pytest.mark.parametrize("predictor", ["tnt", "cv", "oracle", "none"])
def test_one_short_highway_episode_per_predictor(predictor):
    result = run_episode(EpisodeTask("highway", 0, "mpc", predictor, config=SHORT))
    assert result["steps"] == 15 and not result["collision"] and not result["off_road"]
    assert result["mean_speed"] > 10 and result["planner_time_median"] > 0
    assert result["fallbacks"] == 0, result.get("fallback_reasons")
    if predictor != "oracle":
        assert result["prediction"]["forecasts_scored"] >= 0


@pytest.mark.parametrize("scenario", ["merge", "roundabout", "intersection", "exit"])
def test_one_short_episode_per_scenario(scenario):
    result = run_episode(EpisodeTask(scenario, 1, "mpc", "cv", config=SHORT))
    assert result["steps"] >= 1 and np.isfinite(result["mean_speed"])
    assert not result["collision"]


def test_idm_reference_policy_and_aggregate():
    results = [run_episode(EpisodeTask("merge", seed, "idm", "none", config={"duration": 2.0})) for seed in (0, 1)]
    summary = aggregate(results)
    assert summary["episodes"] == 2 and summary["collision_rate"] == 0.0 and summary["mean_speed"] > 15
    assert summary["planner_time_median"] is None and results[0]["prediction"] is None
    # 2 s end long before the merge is passed: no arrival, not completed (the merge's goal)
    assert summary["arrival_rate"] == 0.0 and summary["completion_rate"] == 0.0 and summary["time_to_arrive_median"] is None
    highway = aggregate([run_episode(EpisodeTask("highway", 0, "idm", "none", steps=5))])
    assert highway["arrival_rate"] is None and highway["completion_rate"] == 1.0, "no goal: running to the step limit completes"
    assert highway["ttc_below_bound_episode_rate"] in (0.0, 1.0) and highway["ttc_below_bound_step_rate"] is not None
    old = [{k: v for k, v in r.items() if k not in ("arrived", "time_to_arrive", "ttc_below_bound_step_share")} for r in results]
    before = aggregate(old)  # episodes from before the arrival and the bounded TTC: unknown, not figures over some
    assert before["arrival_rate"] is None and before["ttc_below_bound_episode_rate"] is None and before["min_ttc"] is None


def test_video_shows_the_plan(tmp_path):
    path = tmp_path / "episode.gif"
    run_episode(EpisodeTask("highway", 2, "mpc", "cv", video=Video(str(path)), config={"duration": 0.5}))
    frames = iio.imread(path, index=None)
    assert frames.shape[0] == 5 and frames.shape[2] == find_scenario("highway").screen["screen_width"]
    assert not blank_frames(frames), "the road is drawn, not a blank frame"
    assert np.any(np.all(frames[0][..., :3] == [30, 90, 255], axis=-1)), "the ego plan is drawn in blue"


def test_drive_command_writes_json_and_resumes(tmp_path, capsys):
    out = tmp_path / "drive.json"
    partial = tmp_path / "drive.json.partial"
    partial.write_text(json.dumps({**run_episode(EpisodeTask("u-turn", 5, "mpc", "cv", config={"duration": 0.3})), "marker": "kept"}) + "\n")
    assert main(["drive", "--scenario", "u-turn", "--episodes", "2", "--seed", "5", "--predictor", "cv", "--json", str(out), "--quiet"]) == 0
    report = json.loads(out.read_text())
    assert [e["seed"] for e in report["episodes"]] == [5, 6] and report["episodes"][0]["marker"] == "kept"
    assert report["aggregate"]["episodes"] == 2 and not partial.exists()
    assert "u-turn mpc+cv" in capsys.readouterr().out
    # A finished report is extended, not rerun: seed 5 keeps its marker while seed 7 is added.
    assert main(["drive", "--scenario", "u-turn", "--episodes", "3", "--seed", "5", "--predictor", "cv", "--json", str(out), "--quiet"]) == 0
    report = json.loads(out.read_text())
    assert [e["seed"] for e in report["episodes"]] == [5, 6, 7] and report["episodes"][0]["marker"] == "kept"
    assert main(["drive", "--scenario", "u-turn", "--episodes", "3", "--seed", "5", "--predictor", "none", "--json", str(out), "--quiet"]) == 2
    assert "holds another cell" in capsys.readouterr().err


def test_drive_with_a_weights_file_writes_it_into_the_report(tmp_path, capsys):
    from predictor.tnt import SHIPPED_WEIGHTS, TNT

    out = tmp_path / "drive.json"
    done = run_episode(EpisodeTask("u-turn", 5, "mpc", "tnt", config={"duration": 0.3}))
    (tmp_path / "drive.json.partial").write_text(json.dumps(done) + "\n")
    args = ["drive", "--scenario", "u-turn", "--episodes", "1", "--seed", "5", "--weights", str(SHIPPED_WEIGHTS), "--json", str(out), "--quiet"]
    assert main(args) == 0
    report = json.loads(out.read_text())
    assert report["weights"] == str(SHIPPED_WEIGHTS)
    assert report["weights_sha256"] == hashlib.sha256(SHIPPED_WEIGHTS.read_bytes()).hexdigest()[:16]
    assert main(args) == 0, "the same cell again: the report is kept"
    # Other weights under the same path: the report is not extended with their episodes.
    other = tmp_path / "other.pt"
    TNT(weights=None).save(other)
    report["weights"] = str(other)
    out.write_text(json.dumps(report))
    assert main([*args[:-5], "--weights", str(other), "--json", str(out), "--quiet"]) == 2
    assert "other weights" in capsys.readouterr().err


def test_exit_counts_as_completed_only_once_the_ego_took_the_exit():
    from tnt_plan.evaluate.loop.goals import GOALS, completed, reached_exit
    from tnt_plan.highway import make_env

    env = make_env("exit")
    env.reset(seed=0)
    ego = env.unwrapped.vehicle
    assert not reached_exit(env) and not GOALS["exit"].test(env)
    assert not completed("exit", crashed=False, off_road=False, timed_out=True, arrived=False), "driving past the ramp to the time limit"
    exit_lane = env.unwrapped.road.network.get_lane(("1", "2", env.unwrapped.config["lanes_count"]))
    ego.position = exit_lane.position(50.0, 0.0)
    ego.heading = exit_lane.heading_at(50.0)
    ego.on_state_update()
    assert reached_exit(env) and GOALS["exit"].test(env)
    assert completed("exit", crashed=False, off_road=False, timed_out=True, arrived=True)
    assert not completed("exit", crashed=True, off_road=False, timed_out=True, arrived=True)
    highway = make_env("highway", vehicles_count=5)
    highway.reset(seed=0)
    assert not reached_exit(highway)
    env.close()


def test_every_scenario_says_what_completed_and_arrived_mean():
    from tnt_plan.evaluate.loop.goals import GOALS, completed, completed_means
    from tnt_plan.highway import SCENARIOS

    assert set(GOALS) == set(SCENARIOS)
    for scenario, goal in GOALS.items():
        assert "time limit" in completed_means(scenario)
        if goal is None:  # no goal: running to the time limit is the task
            assert completed(scenario, crashed=False, off_road=False, timed_out=True, arrived=None)
            assert not completed(scenario, crashed=False, off_road=True, timed_out=True, arrived=None)
        else:  # a goal: the time limit without arriving is no success
            assert goal.arrived and not completed(scenario, crashed=False, off_road=False, timed_out=True, arrived=False)
            assert completed(scenario, crashed=False, off_road=False, timed_out=False, arrived=True)


def _place_ego(env, lane_index, s):
    ego = env.unwrapped.vehicle
    lane = env.unwrapped.road.network.get_lane(lane_index)
    ego.position, ego.heading = lane.position(s, 0.0), lane.heading_at(s)
    ego.on_state_update()


def test_the_roundabout_and_the_merge_arrive_where_their_egos_are_going():
    from tnt_plan.evaluate.loop.goals import GOALS, MERGE_END
    from tnt_plan.highway import ego_destination, make_env

    roundabout = make_env("roundabout", seed=0)
    assert ego_destination(roundabout) == "nxr" and not GOALS["roundabout"].test(roundabout)
    _place_ego(roundabout, ("nx", "ne", 0), 5.0)  # on the ring, past the exit's start
    assert not GOALS["roundabout"].test(roundabout)
    _place_ego(roundabout, ("nxs", "nxr", 0), 10.0)
    assert GOALS["roundabout"].test(roundabout)
    merge = make_env("merge", seed=0)
    assert not GOALS["merge"].test(merge)
    _place_ego(merge, ("c", "d", 1), MERGE_END + 1.0 - 310.0)  # c-d starts at x = 310 m
    assert GOALS["merge"].test(merge)


def test_a_timed_out_intersection_episode_is_neither_arrived_nor_completed():
    """Issue 40: seed 401's IDM ego drove all 150 steps (highway-env ends the episode on arrival) and counted as completed."""
    timed_out = run_episode(EpisodeTask("intersection", 401, "idm", "none"))
    assert timed_out["steps"] == 150 and not timed_out["collision"] and not timed_out["off_road"]
    assert timed_out["arrived"] is False and timed_out["time_to_arrive"] is None and not timed_out["completed"]
    cut = run_episode(EpisodeTask("intersection", 407, "idm", "none", steps=20))  # the step limit ends it as the time limit does
    assert cut["steps"] == 20 and cut["arrived"] is False and not cut["completed"]
    arrived = run_episode(EpisodeTask("intersection", 407, "idm", "none"))
    assert arrived["arrived"] is True and arrived["completed"] and arrived["time_to_arrive"] == pytest.approx(arrived["steps"] * 0.1)
    assert arrived["steps"] < 150, "highway-env ends the episode as the ego arrives"
    summary = aggregate([timed_out, cut, arrived])
    assert summary["completion_rate"] == pytest.approx(1 / 3) and summary["arrival_rate"] == pytest.approx(1 / 3)
    assert summary["time_to_arrive_median"] == summary["time_to_arrive_mean"] == arrived["time_to_arrive"]
    for result in (timed_out, arrived):
        assert 0.0 <= result["ttc_below_bound_step_share"] <= 1.0 and "mean_min_ttc" not in summary


def test_a_dense_highway_episode_with_the_scenario_tree():
    result = run_episode(EpisodeTask("highway", 2, "mpc", "tnt", steps=20, planner={"max_branches": 4}))
    assert result["max_branches"] == 4 and result["tree_steps"] > 0
    assert result["fallbacks"] == 0 and not result["collision"] and result["plan_time_median"] > 0


def test_a_report_reproduces_from_its_recorded_planner_config(tmp_path, capsys):
    """A drive report records the whole PlannerConfig it ran with; that and its cell alone drive its episodes again."""
    from tnt_plan.evaluate.loop.faults import FaultSettings

    config = tmp_path / "planner.toml"
    config.write_text("desired_speed = 12.0\n[collision]\nmargin = 0.4\n")
    out = tmp_path / "r.json"
    args = ["drive", "--scenario", "u-turn", "--episodes", "1", "--seed", "5", "--predictor", "cv", "--quiet", "--json", str(out)]
    assert main([*args, "--planner-config", str(config), "--set", "lanes.headway=1.4"]) == 0
    report = json.loads(out.read_text())
    recorded = report["planner_config"]
    assert (recorded["desired_speed"], recorded["collision"]["margin"], recorded["lanes"]["headway"]) == (12.0, 0.4, 1.4)
    episode = report["episodes"][0]
    task = EpisodeTask(report["scenario"], episode["seed"], report["policy"], report["predictor"], faults=FaultSettings(**report["faults"]),
                       tracker=report["tracker"], planner=recorded)  # fmt: skip
    again = json.loads(json.dumps(run_episode(task)))
    assert {key: again[key] for key in episode} == episode  # the report keeps everything but the timings
    default = run_episode(EpisodeTask("u-turn", 5, "mpc", "cv"))
    assert default["mean_speed"] > episode["mean_speed"] + 1.0  # the recorded config is what drove it (12 m/s wanted)
    # the same --json with other planner settings is another cell: refused, not extended
    assert main([*args, "--episodes", "2", "--set", "lanes.headway=1.5"]) == 2
    assert "planner settings" in capsys.readouterr().err


def test_a_misspelt_planner_setting_is_refused_before_any_episode(tmp_path, capsys):
    out = tmp_path / "r.json"
    assert main(["drive", "--scenario", "u-turn", "--episodes", "1", "--predictor", "cv", "--quiet", "--json", str(out), "--set", "lanes.headwy=1"]) == 2
    assert "did you mean headway" in capsys.readouterr().err and not out.exists()


def test_a_crash_on_the_step_the_goal_is_reached_is_no_arrival():
    from types import SimpleNamespace

    from tnt_plan.evaluate.loop.closed_loop import _EpisodeEnd
    from tnt_plan.evaluate.loop.goals import Goal

    def env(crashed):
        return SimpleNamespace(unwrapped=SimpleNamespace(vehicle=SimpleNamespace(crashed=crashed, on_road=True)))

    at_goal = Goal("anywhere", lambda _: True)
    end = _EpisodeEnd(at_goal)
    assert end.update(env(True), False, False) and end.arrived is False
    end = _EpisodeEnd(at_goal)
    end.update(env(False), False, False)
    end.update(env(True), False, False)  # arrived first, crashed after: it did arrive (and is not completed)
    assert end.arrived is True and end.arrived_step == 1


def test_an_intersection_episode_reports_the_brakes_it_forced_on_others():
    results = [run_episode(EpisodeTask("intersection", seed, "idm", "none", steps=steps)) for seed, steps in ((0, 30), (1, 70))]
    assert results[1]["forced_brakes"] >= 1, "seed 1: a driver brakes hard at about 5 s, led by the IDM ego across the junction"
    for result in results:
        assert isinstance(result["forced_brakes"], int) and result["forced_brakes"] == len(result["forced_brake_events"])
        assert result["forced_brake"] is (result["forced_brakes"] > 0)
        for event in result["forced_brake_events"]:
            assert event["agent"] > 0 and np.isfinite(event["peak_deceleration"]) and event["peak_deceleration"] > 3.0
            assert set(event["conflicts"]) <= {"ttc", "leader", "yield"} and event["conflicts"]
    summary = aggregate(results)
    assert 0.0 <= summary["forced_brake_episode_rate"] <= 1.0 and np.isfinite(summary["forced_brakes_per_minute"])
    minutes = sum(r["steps"] for r in results) * 0.1 / 60
    assert summary["forced_brakes_per_minute"] == pytest.approx(sum(r["forced_brakes"] for r in results) / minutes)
    old = aggregate([{k: v for k, v in r.items() if not k.startswith("forced_brake")} for r in results])
    assert old["forced_brake_episode_rate"] is None and old["forced_brakes_per_minute"] is None, "an older report: unknown"


@pytest.mark.parametrize("video, explain, asked", [(None, "nearest", False), ("e.gif", "nearest", True), ("e.gif", "none", False)])
def test_tnt_explains_its_targets_only_for_a_video_that_draws_them(video, explain, asked):
    from planner import PlannerConfig
    from tnt_plan.evaluate.loop.closed_loop import _driver
    from tnt_plan.evaluate.loop.faults import Faults
    from tnt_plan.highway import make_env

    task = EpisodeTask("highway", 2, "mpc", "tnt", video=None if video is None else Video(video, explain=explain))
    env = make_env("highway", seed=2)
    driver, _ = _driver(task, env, PlannerConfig(), Faults(task.faults, task.seed), None)
    env.close()
    assert driver.planner.predictor.explain_targets is asked
