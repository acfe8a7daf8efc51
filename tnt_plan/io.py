"""Atomic file writes, shared by every long job (data generation, feature caches, checkpoints), and JSON reads
that fail in one sentence naming the file.

Standard library only, so any package may use it.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO


def write_atomic(path: str | Path, write: Callable[[BinaryIO], object]) -> None:
    """Write through ``write(file)`` to a temporary name, then rename: readers never see half a file.
    The folder is made if missing, so that a long job's result is not lost at its end for want of one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as handle:
        write(handle)
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(tmp, path)


def write_json(path: str | Path, payload, indent: int = 2) -> None:
    """``payload`` as JSON, written atomically (``write_atomic``)."""
    data = json.dumps(payload, indent=indent).encode()
    write_atomic(path, lambda handle: handle.write(data))


def read_json(path: str | Path, what: str = "a JSON file"):
    """The JSON ``path`` holds, or a ValueError naming the file and ``what`` it should have been: missing, a folder,
    unreadable, empty or not JSON (json's own "Expecting value: line 1 column 1" names neither)."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ValueError(f"{path} does not exist (expected {what})") from None
    except IsADirectoryError:
        raise ValueError(f"{path} is a folder, not {what}") from None
    except (OSError, UnicodeDecodeError) as error:
        raise ValueError(f"{path} is not readable as {what} ({error})") from None
    if not text.strip():
        raise ValueError(f"{path} is empty: expected {what}")
    try:
        return json.loads(text)
    except json.JSONDecodeError as error:
        raise ValueError(f"{path} is not JSON ({error}): expected {what}") from None
