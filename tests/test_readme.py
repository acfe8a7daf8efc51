"""The README runs: every Python and shell block is executed here, or marked as not run with its reason.

A marker on the line before a block says how it is run:
- ``<!-- not run: REASON -->``: skipped, and REASON says why (a long recipe, data a clone lacks, a cluster);
- ``<!-- run: with --episodes 1 -->``: its commands run with these option values in place of theirs.

Python blocks run in order in one namespace, as a reader pastes them one after another. Shell blocks run
in order, line by line, in one scratch folder that holds the repository's ``docs/results`` (read only)
and nothing else, as a user's clone would, so a later command sees what an earlier one wrote there
(``drive-report runs/drive/*.json`` after the drives).
"""

from __future__ import annotations

import glob
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]
BLOCK = re.compile(r"(?:^(?P<marker><!--.*?-->)\n)?^```(?P<language>[a-z]*)\n(?P<body>.*?)^```$", re.M | re.S)
MARKER = re.compile(r"<!-- (?:(not run): (?P<reason>.+)|(run): with (?P<options>.+)) -->")


def readme_blocks(text: str) -> list[dict]:
    """Each fenced block: its language ("" for shell), body, and how its marker says to run it."""
    blocks = []
    for match in BLOCK.finditer(text):
        marker = match["marker"]
        parsed = MARKER.fullmatch(marker) if marker else None
        if marker and parsed is None:
            raise ValueError(f"README marker {marker!r} is neither 'not run: REASON' nor 'run: with OPTIONS'")
        line = text[: match.start("body")].count("\n")
        blocks.append({
            "line": line, "language": match["language"], "body": match["body"],
            "skip": parsed["reason"] if parsed and parsed["reason"] else None,
            "options": shlex.split(parsed["options"]) if parsed and parsed["options"] else [],
        })  # fmt: skip
    return blocks


def shell_commands(body: str) -> list[str]:
    """The commands of a shell block: continuations joined, comments and [optional parts] dropped."""
    commands = []
    for line in body.replace("\\\n", " ").splitlines():
        line = re.sub(r"\s+#.*$", "", line)  # a trailing comment; no command here has a '#' of its own
        line = re.sub(r"\s*\[[^\]]*\]", "", line).strip()
        if line:
            commands.append(line)
    return commands


def with_options(arguments: list[str], options: list[str]) -> list[str]:
    """``arguments`` with each of ``options``' values (``--episodes 1``) in place of the command's own."""
    arguments = list(arguments)
    for name, value in zip(options[::2], options[1::2]):
        if name in arguments:
            arguments[arguments.index(name) + 1] = value
    return arguments


BLOCKS = readme_blocks((ROOT / "README.md").read_text())


def test_the_readme_has_blocks_of_both_kinds_and_every_skip_says_why():
    assert {b["language"] for b in BLOCKS} == {"", "python"}, "python blocks and plain (shell) blocks only"
    run = [b for b in BLOCKS if b["skip"] is None]
    assert len([b for b in run if b["language"] == "python"]) >= 4 and len([b for b in run if b["language"] == ""]) >= 4
    assert all(len(b["skip"]) > 15 for b in BLOCKS if b["skip"] is not None)
    with pytest.raises(ValueError, match="neither"):
        readme_blocks("<!-- run later -->\n```\ntnt-plan drive\n```\n")
    assert shell_commands("tnt-plan a --x 1 [--y 2]   # why\nmake b \\\n  c\n") == ["tnt-plan a --x 1", "make b    c"]
    assert with_options(["drive", "--episodes", "20", "--seed", "3"], ["--episodes", "1"]) == ["drive", "--episodes", "1", "--seed", "3"]


def test_the_python_blocks_run_in_order(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # model.save("my.pt") and the like land here
    namespace: dict = {"__name__": "readme"}
    for block in (b for b in BLOCKS if b["language"] == "python" and b["skip"] is None):
        exec(compile(block["body"], f"README.md, the block at line {block['line'] + 1}", "exec"), namespace)
    assert "forecasts" in namespace and namespace["plan"] is not None
    # A reader who calls plan() is shown how its physical controls become env.step's [-1, 1] action
    assert "continuous_action(*plan.controls[0], env)" in "".join(b["body"] for b in BLOCKS if b["skip"] is None)
    assert namespace["action"].shape == (2,) and abs(namespace["action"]).max() <= 1.0


def test_the_quickstart_puts_the_commands_on_path():
    """The block after ``make demo`` runs as one shell in the clone with nothing of ours on PATH: a new user's shell."""
    block = next(b for b in BLOCKS if "source .venv/bin/activate" in b["body"])
    venv = ROOT / ".venv"
    if not (venv / "bin" / "activate").is_file():
        pytest.skip(f"no {venv}: this checkout was not set up by make, so the quickstart's environment is not here")
    path = os.pathsep.join(p for p in os.environ["PATH"].split(os.pathsep) if Path(p).resolve() != (venv / "bin").resolve())
    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "PYTHONPATH")}
    env.update(PATH=path, SDL_VIDEODRIVER="offscreen")
    script = "set -e\n" + "\n".join(shell_commands(block["body"]))
    done = subprocess.run(["bash", "-c", script], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, f"the quickstart's environment block failed:\n{done.stdout[-2000:]}\n{done.stderr[-3000:]}"
    assert done.stdout.startswith("tnt-plan ") and "--scenario" in done.stdout


def _command(line: str, options: list[str], cwd: Path) -> list[str]:
    program, *arguments = shlex.split(line)
    arguments = [match for a in arguments for match in (sorted(glob.glob(a, root_dir=cwd)) or [a] if "*" in a else [a])]
    if program == "tnt-plan":
        return [sys.executable, "-m", "tnt_plan.cli", *with_options(arguments, options)]
    raise AssertionError(f"README runs `{line}`, which this test cannot run: mark its block 'not run: REASON' or give the command its own block")


def test_the_shell_blocks_run_in_order_in_a_fresh_folder(tmp_path):
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "results").symlink_to(ROOT / "docs" / "results", target_is_directory=True)
    env = dict(os.environ, SDL_VIDEODRIVER="offscreen")
    for block in (b for b in BLOCKS if b["language"] == "" and b["skip"] is None):
        for line in shell_commands(block["body"]):
            command = _command(line, block["options"], tmp_path)
            done = subprocess.run(command, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
            assert done.returncode == 0, f"README line {block['line'] + 1} block: `{line}` exited {done.returncode}:\n{done.stderr[-3000:]}"
    assert (tmp_path / "docs" / "figures" / "scoreboard.png").is_file()
    assert sorted(p.name for p in (tmp_path / "runs" / "drive").glob("*.json")) == [
        "roundabout_idm.json", "roundabout_idm.timings.json", "roundabout_idm.traces.json",
        "roundabout_tnt.json", "roundabout_tnt.timings.json", "roundabout_tnt.traces.json",
    ]  # fmt: skip
    assert (tmp_path / "runs" / "episode.png").is_file()
