"""tnt_plan.io: atomic writes leave no temporary file, and write_json writes what json reads back."""

import json

from tnt_plan.io import write_atomic, write_json


def test_write_atomic_replaces_the_file_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "out.bin"
    path.write_bytes(b"old")
    write_atomic(path, lambda handle: handle.write(b"new"))
    assert path.read_bytes() == b"new" and [p.name for p in tmp_path.iterdir()] == ["out.bin"]


def test_write_json_round_trips_with_its_indent(tmp_path):
    payload = {"a": [1, 2.5], "b": {"c": None}}
    write_json(tmp_path / "two.json", payload)
    write_json(tmp_path / "one.json", payload, indent=1)
    assert json.loads((tmp_path / "two.json").read_text()) == payload
    assert (tmp_path / "two.json").read_text() == json.dumps(payload, indent=2)
    assert (tmp_path / "one.json").read_text() == json.dumps(payload, indent=1)
