"""Branches of the lane graph (predictor.branches) and branch coverage in stage 3 (predictor.selection)."""

import numpy as np
import pytest
from dataclasses import replace

from predictor.branches import NO_BRANCH, NO_PATH, RoadGraph, branches
from predictor.selection import cover_branches, target_branches


def test_road_graph_reads_highway_env_lane_ids_and_nothing_else():
    graph = RoadGraph.from_lane_ids(["a:b:0", "a:b:1", "b:c:0", "b:d:0", "b:a:0"])
    roads = [f"{s}:{e}" for s, e in zip(graph.starts, graph.ends)]
    assert roads == ["a:b", "b:a", "b:c", "b:d"]
    assert graph.lane_roads.tolist() == [0, 0, 2, 3, 1]  # parallel lanes are one road
    assert sorted(roads[j] for j in graph.successors[0]) == ["b:c", "b:d"]  # not straight back to a
    assert RoadGraph.from_lane_ids(["lane-17", "a:b:0"]) is None  # Argoverse-style ids name no nodes


def fork():
    """a:b, then b:c (goes on to c:e) or b:d: the road tree of an agent on a:b."""
    graph = RoadGraph.from_lane_ids(["a:b:0", "b:c:0", "b:d:0", "c:e:0", "x:y:0"])
    roads = {f"{s}:{e}": i for i, (s, e) in enumerate(zip(graph.starts, graph.ends))}
    return graph, roads


def test_paths_name_each_road_and_its_ancestors():
    graph, roads = fork()
    candidate_roads = np.array([roads[r] for r in ("a:b", "b:c", "b:d", "c:e", "x:y")])
    paths = graph.paths(roads["a:b"], candidate_roads)
    a, c, d, e = (int(p) for p in paths[:4])
    assert a == 1 and c & a and d & a and e & c  # each includes the roads before it
    assert bin(c).count("1") == 2 and bin(e).count("1") == 3 and c & d == a
    assert paths[4] == NO_PATH  # x:y cannot be reached from a:b


def test_branches_are_the_leaves_that_hold_the_mass():
    graph, roads = fork()
    on = ["a:b"] * 2 + ["b:c"] * 2 + ["c:e"] * 2 + ["b:d"] * 2
    paths = graph.paths(roads["a:b"], np.array([roads[r] for r in on]))
    p = np.array([0.1, 0.1, 0.2, 0.1, 0.05, 0.05, 0.3, 0.1])
    branch, masses = branches(paths, p, mass=0.05)
    leaf_ce, leaf_bd = int(branch[4]), int(branch[6])
    assert leaf_ce != leaf_bd and NO_BRANCH not in (leaf_ce, leaf_bd)
    assert branch[:2].tolist() == [NO_BRANCH] * 2  # a:b is shared by both ways
    assert branch[2:6].tolist() == [leaf_ce] * 4  # b:c and the c:e beyond it are one way
    assert masses[leaf_ce] == pytest.approx(0.4) and masses[leaf_bd] == pytest.approx(0.4)
    # With c:e lighter than the mass, b:c is the leaf and c:e lies past it, on the same branch.
    branch, masses = branches(paths, p, mass=0.2)
    assert branch[2] == branch[4] != branch[6] and masses[branch[2]] == pytest.approx(0.4)
    # With b:d too light, one branch is left: nothing to cover.
    assert np.count_nonzero(branches(paths, np.array([0.2, 0.2, 0.2, 0.2, 0.1, 0.06, 0.02, 0.02]), 0.05)[1]) == 1


def test_cover_branches_gives_a_heavy_branch_without_a_mode_one_in_place_of_a_duplicate():
    graph, roads = fork()
    # Five candidates, three on b:c and two on b:d; one sample.
    paths = graph.paths(roads["a:b"], np.array([roads["b:c"]] * 3 + [roads["b:d"]] * 2))[None]
    probabilities = np.array([[0.3, 0.3, 0.25, 0.1, 0.05]])
    mask = np.ones((1, 5), bool)
    # Eight trajectories: six to targets from b:c's candidates (better scored), two from b:d's.
    origins = np.array([[0, 1, 2, 0, 1, 2, 3, 4]])
    scores = np.array([[0.3, 0.2, 0.15, 0.1, 0.08, 0.07, 0.06, 0.04]])
    nms = np.array([[0, 1, 2]])  # all on b:c
    covered = cover_branches(nms, scores, *target_branches(scores, origins, mask, probabilities, paths, 0.1))
    assert covered[0].tolist() == [0, 1, 6]  # the weakest b:c mode gave way to the best b:d one, best first
    # b:d below the mass: NMS's choice stands; and without paths (no graph) too.
    assert cover_branches(nms, scores, *target_branches(scores, origins, mask, probabilities, paths, 0.2)).tolist() == nms.tolist()
    assert cover_branches(nms, scores, *target_branches(scores, origins, mask, probabilities, np.zeros((1, 5), np.int64), 0.1)).tolist() == nms.tolist()
    # A padded candidate does not count, whatever its path says.
    assert cover_branches(nms, scores, *target_branches(scores, origins, np.array([[1, 1, 1, 0, 0]], bool), probabilities, paths, 0.1)).tolist() == nms.tolist()


def _model(selection: str):
    from predictor.tnt import PATH_WEIGHTS, TNT

    model = TNT(PATH_WEIGHTS)
    model.config = replace(model.config, selection=selection, branch_mass=0.05)
    return model


def _leaf_names(model, scene, agent):
    """The branches of ``agent``'s candidates with their stage-1 mass, and each final mode's branch."""
    samples = model.featurizer(scene, [agent])
    result, _, _ = model.infer(scene, [agent])
    mask = result.candidate_mask[0]
    branch, masses = branches(samples.candidate_paths, result.candidate_probabilities[0][mask], model.config.branch_mass)
    # the candidate each target came from: stage 1's top M, likeliest first
    origins = np.argsort(-result.candidate_probabilities[0][mask], kind="stable")[: len(result.targets[0])]
    target_branch = branch[origins]
    return {int(b): float(masses[b]) for b in np.flatnonzero(masses)}, target_branch[result.selected[0]].tolist()


def test_a_roundabout_agent_gets_a_mode_on_every_way_that_holds_its_mass():
    """Seed 2, 3 s in: vehicle 3, on the ring before the north exit, can take it (61 % of stage 1's mass), stay on the
    ring past the west exit (17 %) or take that (6 %). Plain NMS puts no mode on the west exit; branch coverage does,
    and keeps one on each way."""
    from tnt_plan.highway import SceneRecorder, make_env

    env = make_env("roundabout", seed=2, neighbour_vehicles_connected_lanes=False)  # the traffic the scene was found in
    recorder = SceneRecorder()
    recorder.reset(env)
    for _ in range(30):
        env.step(np.zeros(2, dtype=np.float32))
        recorder.record(env)
    scene = recorder.scene()
    masses, nms_modes = _leaf_names(_model("nms"), scene, 3)
    assert len(masses) == 3 and min(masses.values()) >= 0.05
    assert set(masses) - set(nms_modes), "plain NMS covers every branch here: the scene no longer tests coverage"
    _, modes = _leaf_names(_model("branch"), scene, 3)
    assert set(masses) <= set(modes)


def test_a_straight_road_selects_as_plain_nms(highway_scene):
    branch, nms = _model("branch"), _model("nms")
    ours, theirs = branch.predict(highway_scene), nms.predict(highway_scene)
    for agent in theirs:
        np.testing.assert_array_equal(ours[agent].trajectories, theirs[agent].trajectories)
        np.testing.assert_array_equal(ours[agent].probabilities, theirs[agent].probabilities)


def straight_modes(travels):
    """(1, M, 30, 2) trajectories along x at constant speed covering ``travels`` metres in 3 s."""
    t = np.arange(1, 31) / 30
    return np.array([[np.stack([d * t, np.zeros(30)], axis=1) for d in travels]])


def test_braking_travel_stops_at_zero_speed():
    from predictor.selection import braking_travel

    assert np.allclose(braking_travel(np.array([10.0, 3.0, 0.0]), 3.0, 3.0), [30 - 13.5, 1.5, 0.0])


def test_a_slow_mode_replaces_the_lowest_scored_duplicate_where_no_mode_brakes():
    from predictor.selection import keep_slow_mode

    travels = [30, 27, 24, 21, 20, 18, 17, 12]  # agent at 10 m/s: braking at 3 m/s^2 covers 16.5 m
    scores = np.array([[0.3, 0.2, 0.15, 0.1, 0.09, 0.08, 0.05, 0.03]])
    labels = np.full((1, 8), NO_BRANCH)
    selected = np.array([[0, 1, 2, 3, 4]])  # every mode travels 20 m or more
    out = keep_slow_mode(selected, scores, straight_modes(travels), np.array([10.0]), labels, 3.0, 3.0)
    # the best-scored trajectory within 3 m of 16.5 m (18 m, index 5) replaces the lowest-scored mode (index 4)
    assert out[0].tolist() == [0, 1, 2, 3, 5]
    covered = np.array([[0, 1, 2, 3, 7]])  # 12 m: slower than braking at 3 m/s^2 already
    assert np.array_equal(keep_slow_mode(covered, scores, straight_modes(travels), np.array([10.0]), labels, 3.0, 3.0), covered)


def test_a_slow_mode_never_takes_a_branchs_only_mode():
    from predictor.selection import keep_slow_mode

    travels = [30, 27, 24, 21, 18, 15]
    scores = np.array([[0.4, 0.2, 0.15, 0.1, 0.1, 0.05]])
    labels = np.array([[1, 2, 3, 4, 1, 5]])  # every kept mode is alone on its branch
    selected = np.array([[0, 1, 2, 3]])
    out = keep_slow_mode(selected, scores, straight_modes(travels), np.array([10.0]), labels, 3.0, 3.0)
    assert np.array_equal(out, selected)
