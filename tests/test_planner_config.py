"""planner.config: validation, defaults and immutability of the settings; planner's import hygiene."""

import ast
import dataclasses
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from planner.config import BoundSettings, CollisionSettings, CostWeights, JunctionSettings, LaneChoiceSettings, PlannerConfig, SolverSettings

PLANNER_DIR = Path(__file__).resolve().parents[1] / "planner"


@pytest.mark.parametrize(
    "make, field",
    [
        (lambda: CostWeights(lateral=-1.0), "CostWeights.lateral"),
        (lambda: CostWeights(steering_rate=np.nan), "CostWeights.steering_rate"),
        (lambda: CostWeights(terminal=np.inf), "CostWeights.terminal"),
        (lambda: CollisionSettings(mode_epsilon=1.0), "CollisionSettings.mode_epsilon"),
        (lambda: CollisionSettings(gate=0.0), "CollisionSettings.gate"),
        (lambda: CollisionSettings(hard_probability=1.5), "CollisionSettings.hard_probability"),
        (lambda: CollisionSettings(rows_per_step=2.5), "CollisionSettings.rows_per_step"),
        (lambda: CollisionSettings(margin=-0.1), "CollisionSettings.margin"),
        (lambda: LaneChoiceSettings(headway=0), "LaneChoiceSettings.headway"),
        (lambda: LaneChoiceSettings(check_probability=-0.1), "LaneChoiceSettings.check_probability"),
        (lambda: LaneChoiceSettings(dwell_time=-1.0), "LaneChoiceSettings.dwell_time"),
        (lambda: SolverSettings(max_iter=0), "SolverSettings.max_iter"),
        (lambda: SolverSettings(eps_abs=0.0), "SolverSettings.eps_abs"),
        (lambda: SolverSettings(backend="no-such-solver"), "SolverSettings.backend"),
        (lambda: PlannerConfig(horizon=0), "PlannerConfig.horizon"),
        (lambda: PlannerConfig(substeps=1.5), "PlannerConfig.substeps"),
        (lambda: PlannerConfig(dt=-0.1), "PlannerConfig.dt"),
        (lambda: PlannerConfig(min_acceleration=1.0), "PlannerConfig.min_acceleration"),
        (lambda: PlannerConfig(min_acceleration=-np.inf), "PlannerConfig.min_acceleration"),
        (lambda: PlannerConfig(collision=3), "PlannerConfig.collision"),
        (lambda: PlannerConfig(lanes=CollisionSettings()), "PlannerConfig.lanes"),
    ],
    ids=lambda value: value if isinstance(value, str) else "bad",
)
def test_a_bad_value_is_a_value_error_naming_the_field(make, field):
    """Each settings class rejects an out-of-range value with a ValueError that names Class.field."""
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        make()


def test_boundary_values_are_accepted():
    """The edges of the ranges are valid: epsilon 0, probability 1, zero weights, one iteration."""
    assert CollisionSettings(mode_epsilon=0.0, hard_probability=1.0, rows_per_step=0).rows_per_step == 0
    assert CostWeights(lateral=0.0).lateral == 0.0
    assert LaneChoiceSettings(change_cost=0.0, check_probability=1.0).change_cost == 0.0
    assert SolverSettings(max_iter=1).max_iter == 1
    assert PlannerConfig(horizon=1, min_acceleration=-0.5).horizon == 1


def test_defaults_compose():
    """PlannerConfig's parts default to their own classes' defaults."""
    config = PlannerConfig()
    assert config.collision.rows_per_step == 12
    assert config.collision == CollisionSettings() and config.weights == CostWeights()
    assert config.lanes == LaneChoiceSettings() and config.solver == SolverSettings()
    assert (config.horizon, config.dt, config.solver.backend) == (30, 0.1, "osqp")
    custom = PlannerConfig(collision=CollisionSettings(rows_per_step=4))
    assert custom.collision.rows_per_step == 4 and PlannerConfig().collision.rows_per_step == 12


@pytest.mark.parametrize(
    "settings, field",
    [(CostWeights(), "lateral"), (CollisionSettings(), "rows_per_step"), (LaneChoiceSettings(), "headway"),
     (SolverSettings(), "max_iter"), (PlannerConfig(), "horizon")],
)  # fmt: skip
def test_settings_are_frozen(settings, field):
    """Assigning to a field raises FrozenInstanceError and leaves the value."""
    before = getattr(settings, field)
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(settings, field, 7)
    assert getattr(settings, field) == before


def test_planner_imports_no_simulator_or_torch():
    """Importing planner loads none of torch, highway_env, gymnasium, pygame, predictor."""
    code = (
        "import planner, sys; "
        "print(sorted(m for m in sys.modules if m.split('.')[0] in {'torch','highway_env','gymnasium','pygame','predictor'}))"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=PLANNER_DIR.parent)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "[]"


def planner_import_graph() -> dict[str, set[str]]:
    """{module: planner modules it imports}, from every import statement in planner/*.py (TYPE_CHECKING blocks included)."""
    modules = {path.stem for path in PLANNER_DIR.glob("*.py")}
    name_of = lambda stem: "planner" if stem == "__init__" else f"planner.{stem}"
    graph = {}
    for path in PLANNER_DIR.glob("*.py"):
        edges = set()
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                edges |= {alias.name for alias in node.names if alias.name.startswith("planner.")}
            elif isinstance(node, ast.ImportFrom):
                # A relative import (from . / from .x) is within planner, flat as it is.
                base = (f"planner.{node.module}" if node.module else "planner") if node.level else node.module
                if base == "planner":  # from planner import x: the submodule x, else the package itself
                    edges |= {f"planner.{a.name}" if a.name in modules else "planner" for a in node.names}
                elif base and base.startswith("planner."):
                    edges.add(base)
        graph[name_of(path.stem)] = edges - {name_of(path.stem)}
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """A cycle in the graph as a list of nodes, or None (depth-first search)."""
    state, stack = {}, []

    def visit(node):
        state[node] = "open"
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == "open":
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        state[node] = "done"
        stack.pop()
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def test_cycle_finder_finds_cycles():
    """The checker itself: it reports a 3-cycle and passes a DAG."""
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b", "c"}, "b": {"c"}, "c": set()}) is None


def test_planner_has_no_import_cycle():
    """The graph of imports between planner's modules is acyclic."""
    graph = planner_import_graph()
    # The parser sees the imports there are (guards against a graph that is empty by mistake).
    assert {"planner.lanes", "planner.modes", "planner.config", "planner.errors", "planner.route"} <= graph["planner.lane_choice"]
    assert "planner.planner" in graph["planner"]
    assert find_cycle(graph) is None, f"import cycle: {' -> '.join(find_cycle(graph))}"


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: PlannerConfig(horizon=30.0), "PlannerConfig.horizon must be an integer"),
        (lambda: PlannerConfig(horizon=float("inf")), "PlannerConfig.horizon must be an integer"),
        (lambda: PlannerConfig(horizon=True), "PlannerConfig.horizon must be a number"),
        (lambda: CollisionSettings(rows_per_step=None), "CollisionSettings.rows_per_step must be a number"),
        (lambda: CostWeights(lateral=None), "CostWeights.lateral must be a number"),
        (lambda: PlannerConfig(dt=float("nan")), "PlannerConfig.dt must be positive and finite"),
    ],
)
def test_wrong_types_are_value_errors_naming_the_field(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_a_config_round_trips_through_a_dict_json_and_toml(tmp_path):
    import json

    config = PlannerConfig(desired_speed=25.0, lanes=LaneChoiceSettings(headway=1.4), junction=JunctionSettings(entry_lookahead=1.5), max_branches=3)
    assert PlannerConfig.from_dict(config.to_dict()) == config
    assert PlannerConfig.from_dict(json.loads(json.dumps(config.to_dict()))) == config
    path = tmp_path / "planner.toml"
    path.write_text("desired_speed = 25.0\nmax_branches = 3\n[lanes]\nheadway = 1.4\n[junction]\nentry_lookahead = 1.5\n")
    assert PlannerConfig.from_toml(path) == config
    assert PlannerConfig.from_dict({}) == PlannerConfig()


def test_overrides_set_nested_fields_in_order_and_refuse_unknown_names():
    config = PlannerConfig().with_overrides(["lanes.headway=1.5", "solver.backend=casadi", "prediction_budget=0.05", "lanes.headway=1.2"])
    assert (config.lanes.headway, config.solver.backend, config.prediction_budget) == (1.2, "casadi", 0.05)
    assert config.with_overrides(["prediction_budget=none"]).prediction_budget is None
    for bad, match in [("lanes.headwy=1", "did you mean headway"), ("lane.headway=1", "did you mean lanes"), ("lanes=3", "table of settings"),
                       ("headway", "path.to.field=value"), ("lanes.headway=-1", "headway must be positive"),
                       ("horizon=1.5", "horizon must be an integer")]:  # fmt: skip
        with pytest.raises(ValueError, match=match):
            PlannerConfig().with_overrides([bad])


def test_a_config_file_that_is_missing_or_not_toml_is_a_value_error(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        PlannerConfig.from_toml(tmp_path / "none.toml")
    (tmp_path / "bad.toml").write_text("lanes = [\n")
    with pytest.raises(ValueError, match="not TOML"):
        PlannerConfig.from_toml(tmp_path / "bad.toml")
    (tmp_path / "unknown.toml").write_text("[lanes]\nheadwai = 1.0\n")
    with pytest.raises(ValueError, match="lanes.headwai"):
        PlannerConfig.from_toml(tmp_path / "unknown.toml")


def test_the_lane_graphs_and_trackers_thresholds_are_settings_too():
    from planner.config import LaneGraphSettings, TrackerSettings

    with pytest.raises(ValueError, match="LaneGraphSettings.aligned must be a cosine"):
        LaneGraphSettings(aligned=1.5)
    with pytest.raises(ValueError, match="TrackerSettings.min_lookahead"):
        TrackerSettings(min_lookahead=0.0)
    config = PlannerConfig().with_overrides(["lane_graph.join_distance=6.0", "tracker.max_lookahead=12"])
    assert (config.lane_graph.join_distance, config.tracker.max_lookahead) == (6.0, 12)


# -- the thresholds that were module constants (issue: step data, modes, active rows) ---------------------------------


@pytest.mark.parametrize(
    "make, field",
    [
        (lambda: BoundSettings(road_bound_every=0), "BoundSettings.road_bound_every"),
        (lambda: BoundSettings(road_bound_every=2.5), "BoundSettings.road_bound_every"),
        (lambda: BoundSettings(admit=-0.01), "BoundSettings.admit"),
        (lambda: BoundSettings(heading_now_margin=np.nan), "BoundSettings.heading_now_margin"),
        (lambda: BoundSettings(min_friction_speed=0.0), "BoundSettings.min_friction_speed"),
        (lambda: CollisionSettings(min_travel=-0.05), "CollisionSettings.min_travel"),
        (lambda: CollisionSettings(active_multiplier=np.inf), "CollisionSettings.active_multiplier"),
        (lambda: CollisionSettings(active_residual=None), "CollisionSettings.active_residual"),
        (lambda: PlannerConfig(bounds=CollisionSettings()), "PlannerConfig.bounds"),
    ],
    ids=lambda value: value if isinstance(value, str) else "bad",
)
def test_the_former_constants_are_checked_like_the_other_fields(make, field):
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        make()


def test_the_former_constants_keep_their_values_as_defaults():
    """The defaults are the constants they replace: plans stay the same to the bit."""
    config = PlannerConfig()
    assert (config.bounds.road_bound_every, config.bounds.admit, config.bounds.heading_now_margin, config.bounds.min_friction_speed) == (5, 0.01, 0.05, 0.1)
    assert (config.collision.min_travel, config.collision.active_multiplier, config.collision.active_residual) == (0.05, 1e-6, 1e-3)
    import planner.modes
    import planner.planner
    import planner.step_data

    for module, name in [(planner.step_data, "ROAD_BOUND_EVERY"), (planner.step_data, "ADMIT"), (planner.step_data, "HEADING_NOW_MARGIN"),
                         (planner.step_data, "MIN_FRICTION_SPEED"), (planner.modes, "MIN_TRAVEL"), (planner.planner, "ACTIVE_MULTIPLIER"),
                         (planner.planner, "ACTIVE_RESIDUAL")]:  # fmt: skip
        assert not hasattr(module, name), f"{module.__name__}.{name} is a second default"


def test_the_new_fields_round_trip_and_an_older_dict_without_them_reads_as_the_defaults(tmp_path):
    import json

    config = PlannerConfig(bounds=BoundSettings(road_bound_every=3, admit=0.02, heading_now_margin=0.1, min_friction_speed=0.5),
                           collision=CollisionSettings(min_travel=0.1, active_multiplier=1e-5, active_residual=2e-3))  # fmt: skip
    assert PlannerConfig.from_dict(config.to_dict()) == config
    assert PlannerConfig.from_dict(json.loads(json.dumps(config.to_dict()))) == config
    path = tmp_path / "planner.toml"
    path.write_text("[bounds]\nroad_bound_every = 3\nadmit = 0.02\nheading_now_margin = 0.1\nmin_friction_speed = 0.5\n"
                    "[collision]\nmin_travel = 0.1\nactive_multiplier = 1e-5\nactive_residual = 2e-3\n")  # fmt: skip
    assert PlannerConfig.from_toml(path) == config
    overridden = PlannerConfig().with_overrides(["bounds.road_bound_every=3", "bounds.admit=0.02", "bounds.heading_now_margin=0.1",
                                                 "bounds.min_friction_speed=0.5", "collision.min_travel=0.1",
                                                 "collision.active_multiplier=1e-5", "collision.active_residual=2e-3"])  # fmt: skip
    assert overridden == config
    with pytest.raises(ValueError, match="did you mean road_bound_every"):
        PlannerConfig().with_overrides(["bounds.road_bounds_every=2"])
    # A report recorded before these fields existed: its dict lacks them, and today's defaults fill in.
    older = PlannerConfig().to_dict()
    del older["bounds"]
    for name in ("min_travel", "active_multiplier", "active_residual"):
        del older["collision"][name]
    assert PlannerConfig.from_dict(older) == PlannerConfig()


def test_the_new_fields_are_read_where_they_are_used():
    """Each field reaches the code that used its constant: changing it changes what that code computes."""
    from conftest import two_lane_scene

    from planner import Planner
    from planner.modes import headings_along
    from tnt_plan.forecast import ConstantVelocity

    # A mode creeping at 0.03 m per step along +y: below min_travel it keeps its heading now, above it turns.
    creep = np.stack([np.zeros(5), 0.03 * np.arange(1, 6)], axis=1)[None]
    np.testing.assert_array_equal(headings_along(np.zeros((1, 2)), np.zeros(1), creep, CollisionSettings().min_travel), 0.0)
    np.testing.assert_allclose(headings_along(np.zeros((1, 2)), np.zeros(1), creep, 0.01), np.pi / 2)

    scene = two_lane_scene({1: (12.0, 0.0, 15.0, 0.0, 0.0), 2: (-2.0, 4.0, 25.0, 0.0, 0.0)})  # boxed in: rows bind

    class SmallMultipliers(Planner):  # every multiplier 1e-4: the multiplier test alone decides
        def solve_qp(self, qp, problem):
            solution = super().solve_qp(qp, problem)
            return dataclasses.replace(solution, y=np.full_like(solution.y, 1e-4))

    def planned(config, kind=Planner):
        return kind(ConstantVelocity(), config, strict=True).plan(scene)

    base = planned(PlannerConfig())
    assert 0 < base.constraints.active.sum() < base.constraints.count
    everything = planned(PlannerConfig(collision=CollisionSettings(active_residual=1e9)))
    assert everything.constraints.active.all()
    np.testing.assert_array_equal(everything.controls, base.controls)  # reporting only: the plan is the same
    assert planned(PlannerConfig(), SmallMultipliers).constraints.active.all()
    above = planned(PlannerConfig(collision=CollisionSettings(active_multiplier=1e-3)), SmallMultipliers)
    np.testing.assert_array_equal(above.constraints.active, base.constraints.active)  # the residual's rows remain

    # The bounds, at this plan: step_data reads each BoundSettings field.
    from planner.lanes import LaneGraph
    from planner.step_data import step_data

    planner = Planner(ConstantVelocity(), strict=True)
    plan = planner.plan(scene)
    graph, evaluated = LaneGraph(scene.lanes), []
    road_bounds = graph.road_bounds

    def counted(centre, *args):
        evaluated.append(len(centre))
        return road_bounds(centre, *args)

    graph.road_bounds = counted

    def data(**bounds):
        config = PlannerConfig(bounds=BoundSettings(**bounds))
        return step_data(planner.model, config, graph, plan.path, 20.0, plan.trajectory[0], np.array([5.0, 2.0]), plan.controls,
                         plan.trajectory, np.zeros(2))  # fmt: skip

    default = data()
    assert evaluated == [7]  # steps 0, 5, ..., 25 and the last
    data(road_bound_every=1)
    assert evaluated[-1] == PlannerConfig().horizon
    admit = data(admit=0.5)
    assert np.all(admit.road_bounds[0] <= default.lateral - 0.5) and np.all(admit.road_bounds[1] >= default.lateral + 0.5)
    assert np.all(admit.heading_bound >= np.abs(default.heading_error) + 0.5)
    assert np.all(data(heading_now_margin=1.0).heading_bound >= 1.0) and np.all(default.heading_bound < 1.0)
    friction = data(min_friction_speed=40.0).control_bounds[1, :, 1]
    assert np.all(friction <= default.control_bounds[1, :, 1]) and np.any(friction < default.control_bounds[1, :, 1])


def test_a_report_that_recorded_a_moved_setting_reads_it_in_its_new_place():
    from tnt_plan.evaluate.loop.drive_cell import recorded_planner_config

    old = PlannerConfig().to_dict()
    old["lanes"]["entry_lookahead"] = 1.5  # where it was before issue 42
    del old["junction"]["entry_lookahead"]
    assert recorded_planner_config({"planner_config": old})["junction"]["entry_lookahead"] == 1.5
