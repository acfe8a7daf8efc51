import hashlib
import json

import imageio.v3 as iio
import numpy as np
import pytest

from tnt_plan.cli import main
from tnt_plan.evaluate.loop.closed_loop import EpisodeTask, aggregate, run_episode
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


def test_video_shows_the_plan(tmp_path):
    path = tmp_path / "episode.gif"
    run_episode(EpisodeTask("highway", 2, "mpc", "cv", video=str(path), config={"duration": 0.5}))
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
    from tnt_plan.evaluate.loop.closed_loop import completed, reached_exit
    from tnt_plan.highway import make_env

    env = make_env("exit")
    env.reset(seed=0)
    ego = env.unwrapped.vehicle
    assert not reached_exit(env)
    assert not completed(env, crashed=False, off_road=False, truncated=True, terminated=False, exited=False)
    exit_lane = env.unwrapped.road.network.get_lane(("1", "2", env.unwrapped.config["lanes_count"]))
    ego.position = exit_lane.position(50.0, 0.0)
    ego.heading = exit_lane.heading_at(50.0)
    ego.on_state_update()
    assert reached_exit(env)
    assert completed(env, crashed=False, off_road=False, truncated=True, terminated=False, exited=True)
    highway = make_env("highway", vehicles_count=5)
    highway.reset(seed=0)
    assert not reached_exit(highway)
    env.close()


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
