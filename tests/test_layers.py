"""The import rules between the evaluation's layers: the closed loop (``tnt_plan/evaluate/loop``) writes data and
imports nothing from what draws and tabulates it (``tnt_plan/evaluate/report``), not even inside a function."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LOOP = sorted((ROOT / "tnt_plan" / "evaluate" / "loop").rglob("*.py"))
REPORT = "tnt_plan.evaluate.report"


def imported_modules(source: str, package: str) -> list[tuple[int, str]]:
    """(line, module) of every import in ``source``, at any depth, relative ones resolved against ``package``;
    ``from a import b`` counts as importing both ``a`` and ``a.b`` (b may be a module)."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            parts = package.split(".")
            base = parts[: len(parts) - node.level + 1] if node.level else []
            module = ".".join([*base, *([node.module] if node.module else [])])
            found += [(node.lineno, module)] + [(node.lineno, f"{module}.{alias.name}") for alias in node.names]
    return found


def reports_imports(source: str, package: str) -> list[str]:
    return [f"line {line}: {module}" for line, module in imported_modules(source, package) if module == REPORT or module.startswith(REPORT + ".")]


def test_the_rule_sees_imports_inside_functions_and_relative_ones():
    package = "tnt_plan.evaluate.loop"
    assert "line 2: tnt_plan.evaluate.report.video" in reports_imports("def f():\n    from ..report import video\n", package)
    assert reports_imports("if True:\n    import tnt_plan.evaluate.report.plots as p\n", package)
    assert reports_imports("from tnt_plan.evaluate import report\n", package)
    assert not reports_imports("from tnt_plan.evaluate.loop import metrics\nfrom . import faults\nimport tnt_plan.evaluate.reporting\n", package)


@pytest.mark.parametrize("path", LOOP, ids=[p.name for p in LOOP])
def test_the_loop_imports_nothing_from_report(path):
    package = ".".join(path.relative_to(ROOT).with_suffix("").parts[:-1])
    offending = reports_imports(path.read_text(), package)
    assert not offending, f"{path.relative_to(ROOT)} imports the report layer: {'; '.join(offending)}"
