"""Store maintenance: removing an artifact, collecting garbage, verifying the store.

:func:`rm`, :func:`gc` and :func:`verify` implement :meth:`ArtifactStore.rm
<hoflon_cli.store.ArtifactStore.rm>`, :meth:`~hoflon_cli.store.ArtifactStore.gc` and
:meth:`~hoflon_cli.store.ArtifactStore.verify`, which delegate here; call those methods, not
these functions. They take the same (plant, kind) lock as a commit, so they are safe while other
processes write to the store.
"""

from __future__ import annotations

import contextlib
import os
import socket
import time
from typing import TYPE_CHECKING

from hoflon_cli.errors import ArtifactError, StoreError
from hoflon_cli.store.artifact import GcResult, RemoveResult, VerifyResult
from hoflon_cli.store.files import (
    _JSON_TEMP_PATTERN,
    _fsync_dir,
    _newest_mtime,
    _pid_alive,
    _write_json_atomic,
)
from hoflon_cli.store.layout import _HIGHWATER_FILE, _TAGS_FILE, _TEMP_DIR
from hoflon_cli.store.manifest import artifact_id
from hoflon_cli.store.refs import _short_list, check_kind, check_plant_id

if TYPE_CHECKING:
    from hoflon_cli.store.store import ArtifactStore

__all__ = ["DEFAULT_GC_MAX_AGE_SECONDS", "rm", "gc", "verify"]

DEFAULT_GC_MAX_AGE_SECONDS = 24 * 3600
"""A temporary directory untouched this long is removed by ``gc`` even if its owner seems alive."""


def rm(
    store: ArtifactStore,
    ref: str,
    kind: str | None = None,
    plant: str | None = None,
    *,
    force: bool = False,
) -> RemoveResult:
    """Remove one artifact and its tags; see :meth:`ArtifactStore.rm`."""
    plant_, kind_, version = store.locate(ref, kind, plant)
    target = artifact_id(plant_, kind_, version)
    children = store.children(target)
    if children and not force:
        raise StoreError(
            f"{target} is a parent of {_short_list(children)}; use --force to remove it anyway"
        )
    trash = store._make_temp_dir("rm")
    try:
        with store._locked(plant_, kind_) as folder:
            slot = store._slot(plant_, kind_, version)
            os.rename(slot, trash / slot.name)
            _fsync_dir(folder)
            highwater = max(store._highwater(plant_, kind_), version)
            _write_json_atomic(folder / _HIGHWATER_FILE, highwater)
            tags = store.tags(kind_, plant_)
            removed = sorted(n for n, v in tags.items() if v == version)
            if removed:
                kept = {n: v for n, v in tags.items() if v != version}
                _write_json_atomic(folder / _TAGS_FILE, kept)
    except PermissionError:
        raise StoreError(
            f"store {store.display_root} is not writable (permission denied)"
        ) from None
    finally:
        store._discard(trash)
    return RemoveResult(id=target, removed_tags=removed, children=children)


def gc(store: ArtifactStore, *, max_age_seconds: float = DEFAULT_GC_MAX_AGE_SECONDS) -> GcResult:
    """Remove abandoned temporary files and dangling tags; see :meth:`ArtifactStore.gc`."""
    removed_temp: list[str] = []
    kept_temp: list[str] = []
    temp_root = store.root / _TEMP_DIR
    host = socket.gethostname()
    now = time.time()
    if temp_root.is_dir():
        for entry in sorted(temp_root.iterdir()):
            parts = entry.name.split(".", 3)
            owner_dead = (
                len(parts) == 4
                and parts[1].isdigit()
                and parts[3] == host
                and not _pid_alive(int(parts[1]))
            )
            try:
                too_old = now - _newest_mtime(entry) > max_age_seconds
            except FileNotFoundError:  # finished (committed or discarded) meanwhile
                continue
            if owner_dead or too_old:
                if entry.is_dir() and not entry.is_symlink():
                    store._discard(entry)
                else:
                    entry.unlink(missing_ok=True)
                removed_temp.append(entry.name)
            else:
                kept_temp.append(entry.name)
    removed_tags: list[str] = []
    for plant, kind in store._combos():
        # half-written tags/high-water files of a writer killed inside _write_json_atomic
        for entry in sorted(store._kind_dir(plant, kind).iterdir()):
            match = _JSON_TEMP_PATTERN.match(entry.name)
            if match is None:
                continue
            with contextlib.suppress(FileNotFoundError):
                too_old = now - entry.lstat().st_mtime > max_age_seconds
                if too_old or not _pid_alive(int(match.group(1))):
                    entry.unlink()
                    removed_temp.append(f"{plant}/{kind}/{entry.name}")
        tags = store.tags(kind, plant)
        versions = store._versions(plant, kind)
        if all(v in versions for v in tags.values()):
            continue
        with store._locked(plant, kind) as folder:
            tags = store.tags(kind, plant)
            versions = store._versions(plant, kind)
            dangling = sorted(n for n, v in tags.items() if v not in versions)
            kept = {n: v for n, v in tags.items() if v in versions}
            _write_json_atomic(folder / _TAGS_FILE, kept)
        removed_tags += [f"{plant}/{kind}:{n}" for n in dangling]
    return GcResult(removed_temp=removed_temp, kept_temp=kept_temp, removed_tags=removed_tags)


def verify(
    store: ArtifactStore,
    ref: str | None = None,
    kind: str | None = None,
    plant: str | None = None,
) -> list[VerifyResult]:
    """Check one artifact or every artifact and tag; see :meth:`ArtifactStore.verify`."""
    if ref is not None:
        plant_, kind_, version = store.locate(ref, kind, plant)
        return [_verify_one(store, plant_, kind_, version)]
    kind = check_kind(kind) if kind else None
    plant = check_plant_id(plant) if plant else None
    results: list[VerifyResult] = []
    for p, k in store._combos():
        if (plant and p != plant) or (kind and k != kind):
            continue
        for version in store._slots(p, k):
            results.append(_verify_one(store, p, k, version))
        try:
            tags = store.tags(k, p)
        except StoreError as err:
            results.append(VerifyResult(f"{p}/{k}:tags", False, str(err)))
            continue
        versions = store._versions(p, k)
        for name, version in tags.items():
            if version not in versions:
                problem = f"tag '{name}' points at missing v{version} (run: hoflon store gc)"
                results.append(VerifyResult(f"{p}/{k}:{name}", False, problem))
    return results


def _verify_one(store: ArtifactStore, plant: str, kind: str, version: int) -> VerifyResult:
    """Load (plant, kind, version) with every hash checked; a problem is returned, not raised."""
    target = artifact_id(plant, kind, version)
    try:
        store._load(plant, kind, version, verify=True)
    except ArtifactError as err:
        return VerifyResult(target, False, str(err))
    except OSError as err:
        return VerifyResult(target, False, f"cannot read {target}: {err.strerror or err}")
    return VerifyResult(target, True, None)
