"""The cerebellum's memory across a restart: one small JSON file, replaced atomically.

What is kept is `logic.SavedRun` (mission, plan, sub-task index, step count, request and command
ids). The file is written to a temporary name in the same folder, flushed and fsynced, then
renamed over the old one, so a kill at any moment leaves either the previous state or the new
one, never half of either. A file that does not read back as a `SavedRun` is an error the caller
logs; the cerebellum then starts without memory (the mission can be sent again).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from services.cerebellum.logic import SavedRun
from shared.wire import WireError, from_plain, to_jsonable

STATE_FILE = "state.json"
FORMAT = 1


class StateError(ValueError):
    """The state file exists but cannot be used."""


def state_path(state_dir: str) -> Path:
    return Path(state_dir) / STATE_FILE


def save_state(path: Path, state: SavedRun) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    data = json.dumps(
        {"format": FORMAT, "state": to_jsonable(state)}, ensure_ascii=False, separators=(",", ":")
    )
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    try:  # the rename itself survives a power cut only once the folder is synced
        fd = os.open(path.parent, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass  # some filesystems do not sync folders; the rename is still atomic
    finally:
        os.close(fd)


def load_state(path: Path) -> SavedRun | None:
    """The saved run, None if there is no file; StateError if there is one that does not read."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return None
    except OSError as e:
        raise StateError(f"{path}: {e}") from None
    try:
        data = json.loads(text)
    except ValueError as e:
        raise StateError(f"{path}: not JSON ({e})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT or not isinstance(data.get("state"), dict):
        raise StateError(f"{path}: not a cerebellum state of format {FORMAT}")
    try:
        return from_plain(SavedRun, data["state"])
    except (WireError, TypeError) as e:
        raise StateError(f"{path}: {e}") from None
