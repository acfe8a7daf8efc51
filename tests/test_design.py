"""docs/design.md's import rules hold: every module imports only what its layer's row allows, even lazily."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]
PACKAGES = ("tnt_plan", "predictor", "planner")
MARKER = "<!-- import rules: tests/test_design.py parses the rows below -->"
NO_SIMULATOR = ("torch", "gymnasium", "highway_env", "pygame")  # what planner must never import


def import_rules(text: str) -> dict[str, tuple[str, list[str]]]:
    """{layer prefix: (kind, names)} from the table after MARKER; kind is "only" (names allowed), "but" (names barred) or "all"."""
    table = text.split(MARKER, 1)[1].strip().split("\n\n", 1)[0].splitlines()[2:]  # past the header and its rule
    rules = {}
    for row in table:
        layer, _, allowed = (cell.strip() for cell in row.strip("|").split("|"))
        names = re.findall(r"`([\w.]+)`", allowed)
        kind = "all" if allowed == "everything" else "but" if allowed.startswith("everything but") else "only"
        if kind == "only" and allowed != "nothing" and not names:
            raise ValueError(f"design.md's row {layer!r} allows {allowed!r}: name modules, 'nothing' or 'everything [but ...]'")
        for prefix in re.findall(r"`([\w.]+)`", layer):
            rules[prefix] = (kind, names)
    return rules


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports_of(path: Path, module: str | None = None) -> set[str]:
    """Every module an import statement in ``path`` names, inside functions and TYPE_CHECKING blocks too.

    :param module: the module ``path`` is (default: by its place under ROOT), for relative imports
    """
    names, here = set(), module or module_name(path)
    package = here if path.name == "__init__.py" else here.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: resolved against this module's package
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            # from x import y: y may be a submodule of x
            names |= {f"{base}.{a.name}" if (ROOT / Path(*base.split("."), a.name)).exists() or (ROOT / Path(*base.split("."), f"{a.name}.py")).exists() else base
                      for a in node.names}  # fmt: skip
    return names


def layer_of(module: str, rules: dict) -> str:
    matches = [prefix for prefix in rules if module == prefix or module.startswith(prefix + ".")]
    if not matches:
        raise AssertionError(f"{module} is in no layer of docs/design.md's import rules")
    return max(matches, key=len)


def project_modules() -> list[tuple[str, Path]]:
    return [(module_name(path), path) for package in PACKAGES for path in sorted((ROOT / package).rglob("*.py"))]


def violations(rules: dict, modules: list[tuple[str, Path]]) -> list[str]:
    """What each of ``modules`` (name, path) imports that its layer's row does not allow."""
    found = []
    for module, path in modules:
        layer = layer_of(module, rules)
        kind, names = rules[layer]
        matches = lambda name, prefixes: any(name == p or name.startswith(p + ".") for p in prefixes)  # noqa: E731
        for name in sorted(imports_of(path, module)):
            if name.split(".")[0] not in PACKAGES or matches(name, [layer]):
                continue
            if name == "tnt_plan":  # the package's own names are the vocabulary's (tnt_plan/__init__.py)
                ok = kind == "all" or (kind == "only" and {"tnt_plan.scene", "tnt_plan.forecast"} <= set(names)) or kind == "but"
            else:
                ok = kind == "all" or (matches(name, names) if kind == "only" else not matches(name, names))
            if not ok:
                found.append(f"{module} ({layer}) imports {name}")
    return found


RULES = import_rules((ROOT / "docs" / "design.md").read_text())


def test_the_rules_cover_every_layer_the_design_names():
    assert {"tnt_plan.scene", "planner", "predictor", "tnt_plan.evaluate.loop", "tnt_plan.cli"} <= set(RULES)
    assert RULES["tnt_plan.scene"] == ("only", [])
    assert RULES["tnt_plan.evaluate.loop"][0] == "but" and "tnt_plan.evaluate.report" in RULES["tnt_plan.evaluate.loop"][1]
    assert layer_of("tnt_plan.evaluate.loop.closed_loop", RULES) == "tnt_plan.evaluate.loop"
    assert layer_of("tnt_plan.evaluate.report.plots", RULES) == "tnt_plan.evaluate"


def test_the_checker_finds_a_barred_import(tmp_path):
    """The checker itself: a lazy import inside a function counts, and a relative import resolves (a module of its own
    in tmp_path, named as if in planner: the tree is not written to, as other test processes read it)."""
    path = tmp_path / "probe.py"
    path.write_text("def f():\n    from tnt_plan.highway import Driver\n    from .lanes import LaneGraph\n")
    assert imports_of(path, "planner.probe") == {"tnt_plan.highway", "planner.lanes"}
    assert violations(RULES, [("planner.probe", path)]) == ["planner.probe (planner) imports tnt_plan.highway"]
    with pytest.raises(ValueError, match="name modules"):
        import_rules(f"{MARKER}\n| a | b | c |\n|---|---|---|\n| `x` | y | some things |\n")


def test_every_module_imports_only_what_its_layer_allows():
    assert violations(RULES, project_modules()) == []


def test_planner_imports_no_simulator_and_no_torch():
    """Not even lazily inside a function: the planner knows no simulator, and runs without torch."""
    for path in (ROOT / "planner").rglob("*.py"):
        barred = [name for name in imports_of(path) if name.split(".")[0] in NO_SIMULATOR]
        assert not barred, f"{path.relative_to(ROOT)} imports {barred}"


def test_every_module_the_concept_table_names_exists():
    """docs/design.md's "Where each concept lives" names files that are there (a move updates the page)."""
    text = (ROOT / "docs" / "design.md").read_text()
    table = text.split("## Where each concept lives", 1)[1].split("\n## ", 1)[0]
    named = re.findall(r"`((?:tnt_plan|planner|predictor|report|loop)[\w/.]*)`", table)
    assert len(named) > 20
    missing = []
    for name in named:
        path = name if "/" in name or name.endswith(".py") else name.replace(".", "/") + ".py"
        if name.startswith(("report/", "loop/")):
            path = "tnt_plan/evaluate/" + name
        if not (ROOT / path).exists():
            missing.append(name)
    assert missing == []


def test_no_source_file_is_over_500_lines():
    """Issue 44's house rule: a module that outgrows 500 lines is split by concept (the settings' one file aside)."""
    allowed = {Path("planner/config.py")}  # every planner setting with its unit and reason: one concept, one file
    long = [f"{path.relative_to(ROOT)} ({count} lines)" for package in (*PACKAGES, "examples", "scripts")
            for path in sorted((ROOT / package).rglob("*.py"))
            if path.relative_to(ROOT) not in allowed and (count := len(path.read_text().splitlines())) > 500]  # fmt: skip
    assert long == []
