"""Filesystem helpers of the store: durable atomic writes, fsync, and tree inspection.

Nothing here knows the store's layout; these are the primitives the store builds on: a JSON
file replaced atomically and durably (:func:`_write_json_atomic`, whose temporary files match
:data:`_JSON_TEMP_PATTERN`), an fsync of a directory, a check whether a process is alive, the
newest mtime in a tree, the nearest existing parent of a path, and making a read-only tree
deletable. The names are private to the store package.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import secrets
from pathlib import Path
from typing import Any

_JSON_TEMP_PATTERN = re.compile(r"^\..+\.(\d+)\.[0-9a-f]{8}\.tmp$")
"""Name of a temporary file of :func:`_write_json_atomic`; group 1 is the writer's pid."""


def _fsync_dir(path: Path) -> None:
    """Flush a directory's entries to disk (best effort: errors are ignored)."""
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _write_json_atomic(path: Path, data: Any) -> None:
    """Replace ``path`` with ``data`` as JSON: written to a sibling, fsynced, then renamed."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    try:
        with open(tmp, "w", encoding="utf-8") as handle:
            json.dump(data, handle, indent=2, sort_keys=True)
            handle.write("\n")
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
    _fsync_dir(path.parent)


def _pid_alive(pid: int) -> bool:
    """True when process ``pid`` exists on this host (also when owned by someone else)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    except OSError:
        return False
    return True


def _newest_mtime(path: Path) -> float:
    """The newest mtime of ``path`` and everything under it (symlinks not followed)."""
    newest = path.lstat().st_mtime
    for folder, dirnames, filenames in os.walk(path):
        for name in [*dirnames, *filenames]:
            with contextlib.suppress(OSError):
                newest = max(newest, os.lstat(os.path.join(folder, name)).st_mtime)
    return newest


def _nearest_existing(path: Path) -> Path:
    """``path`` or its nearest existing parent."""
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


def _make_writable(path: Path) -> None:
    """Make every file under ``path`` writable again (committed payload files are 0o444)."""
    for folder, _, filenames in os.walk(path):
        for name in filenames:
            with contextlib.suppress(OSError):
                os.chmod(os.path.join(folder, name), 0o644)
