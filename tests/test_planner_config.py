"""planner.config: validation, defaults and immutability of the settings; planner's import hygiene."""

import ast
import dataclasses
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from planner.config import CollisionSettings, CostWeights, LaneChoiceSettings, PlannerConfig, SolverSettings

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

    config = PlannerConfig(desired_speed=25.0, lanes=LaneChoiceSettings(headway=1.4, entry_lookahead=1.5), max_branches=3)
    assert PlannerConfig.from_dict(config.to_dict()) == config
    assert PlannerConfig.from_dict(json.loads(json.dumps(config.to_dict()))) == config
    path = tmp_path / "planner.toml"
    path.write_text("desired_speed = 25.0\nmax_branches = 3\n[lanes]\nheadway = 1.4\nentry_lookahead = 1.5\n")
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
