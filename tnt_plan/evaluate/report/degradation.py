"""A fault sweep as text: the markdown table of its cells' collisions and the goals' lines that ``tnt-plan fault-sweep``
prints. The sweep, its levels and the goals' checks are ``tnt_plan.evaluate.loop.degradation``'s."""

from __future__ import annotations

from collections.abc import Sequence

from tnt_plan.evaluate.loop.degradation import LEVEL_NAMES, cells_of


def degradation_table(reports: Sequence[dict]) -> str:
    """A markdown table: a row per scenario and predictor, a column per level; collisions in % of the
    cell's episodes, off-road after a slash where any, the episode count in brackets where a cell has
    fewer than the most."""
    cells = cells_of(reports)
    rows = sorted({(s, p) for s, p, _ in cells}, key=lambda r: (r[0], r[1] != "tnt", r[1]))
    levels = [name for name in LEVEL_NAMES if any((s, p, name) in cells for s, p in rows)]
    most = max(a["episodes"] for a in cells.values())
    lines = ["| scenario | MPC + | " + " | ".join(levels) + " |", "|---|---|" + "---|" * len(levels)]
    for scenario, predictor in rows:
        entries = []
        for name in levels:
            a = cells.get((scenario, predictor, name))
            if a is None:
                entries.append("-")
                continue
            text = f"{100 * a['collision_rate']:.0f} %"
            if a["off_road_rate"]:
                text += f" / {100 * a['off_road_rate']:.0f} %"
            if a["episodes"] < most:
                text += f" ({a['episodes']})"
            entries.append(text)
        lines.append(f"| {scenario} | {predictor} | " + " | ".join(entries) + " |")
    return "\n".join(lines)


def goal_lines(checks: list[dict]) -> list[str]:
    """One line per goal checked (``loop.degradation.goals``): its scenario, the two rates compared and whether it was met."""
    return [f"{c['scenario']}: {c['goal']}: {100 * c['faulty']:.0f} % against {100 * c['clean']:.0f} % -> {'met' if c['met'] else 'NOT met'}"
            for c in checks]  # fmt: skip
