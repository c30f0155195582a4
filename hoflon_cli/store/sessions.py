"""Artifacts written over time: a staged artifact grows chunk by chunk, then becomes one artifact.

A long-lived job (``hoflon serve`` logs every sample it serves) cannot wait until its end to
write: a killed process would lose everything. It stages instead::

    <root>/.sessions/<kind>.<plant>.<pid>.<token>.<host>/
        staged.json          the artifact's manifest fields (config, seed, parents, extra)
        .lock                held (flock) by the writing process for as long as it lives
        chunks/000001.<ext>  each written under a temporary name, fsynced, then renamed

Each chunk appears whole or not at all. :meth:`StagedArtifact.finalise` commits the chunks as one
ordinary artifact (atomically, through :meth:`ArtifactStore.create`) and removes the staging
folder. A process killed meanwhile leaves its folder with its lock released:
:func:`abandoned` finds such folders (their lock can be taken), and the next run finalises them,
so a killed writer loses at most the chunk it was writing. The committed manifest carries the
staging token (``extra["staged_token"]``), so a writer killed between the commit and the
removal is never committed twice. ``gc`` leaves ``.sessions`` alone: a live session is never
deleted under its writer. Like the rest of the store this knows nothing about plants or about
what a chunk holds.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import secrets
import shutil
import socket
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

from hoflon_cli.errors import StoreError
from hoflon_cli.store.artifact import Artifact
from hoflon_cli.store.files import _fsync_dir, _write_json_atomic
from hoflon_cli.store.manifest import to_jsonable
from hoflon_cli.store.refs import check_kind, check_plant_id

__all__ = ["StagedArtifact", "stage", "abandoned", "SESSIONS_DIR"]

SESSIONS_DIR = ".sessions"
"""Where staged artifacts live under the store root."""
_INFO = "staged.json"
_LOCK = ".lock"
_CHUNKS = "chunks"


class StagedArtifact:
    """One staged artifact (module docstring); get it from :func:`stage` or :func:`abandoned`."""

    def __init__(self, store: Any, path: Path, info: dict[str, Any], lock: IO[bytes]) -> None:
        self.store, self.path, self.info, self._lock = store, path, info, lock
        self._count = len(self.chunks())

    @property
    def kind(self) -> str:
        """The artifact kind it will be committed as."""
        return str(self.info["kind"])

    @property
    def plant(self) -> str:
        """The plant id it will be committed under."""
        return str(self.info["plant"])

    @property
    def token(self) -> str:
        """The staging token (recorded in the committed manifest)."""
        return str(self.info["token"])

    def chunks(self) -> list[Path]:
        """The complete chunks, in the order they were written."""
        folder = self.path / _CHUNKS
        if not folder.is_dir():
            return []
        return sorted(p for p in folder.iterdir() if not p.name.startswith("."))

    def write_chunk(self, fill: Callable[[Path], None], suffix: str = "") -> Path:
        """Write the next chunk: ``fill(path)`` writes the file, which then appears atomically."""
        self._count += 1
        final = self.path / _CHUNKS / f"{self._count:06d}{suffix}"
        tmp = final.with_name(f".{final.name}.{secrets.token_hex(4)}.tmp")
        try:
            fill(tmp)
            with open(tmp, "rb") as handle:
                os.fsync(handle.fileno())
            os.replace(tmp, final)
        except BaseException:
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
            self._count -= 1
            raise
        _fsync_dir(final.parent)
        return final

    def finalise(
        self,
        fill: Callable[[Any, list[Path]], None],
        *,
        metrics: dict[str, Any] | None = None,
    ) -> Artifact:
        """Commit the chunks as one artifact: ``fill(writer, chunks)`` writes its payload.

        Parents that were removed meanwhile are left out (and listed in ``extra``).

        Raises:
            StoreError: The store cannot take the artifact (the staging folder is kept).
        """
        store, info = self.store, self.info
        done = _committed(store, self.kind, self.plant, self.token)
        if done is not None:  # committed by a writer killed before it could clean up
            self.discard()
            return done
        parents, missing = [], []
        for parent in info.get("parents", []):
            try:
                store.locate(parent)
                parents.append(parent)
            except StoreError:
                missing.append(parent)
        extra = {**info.get("extra", {}), "staged_token": self.token, "chunks": len(self.chunks())}
        if missing:
            extra["missing_parents"] = missing
        with store.create(self.kind, self.plant, config=info.get("config", {}),
                          seed=info.get("seed"), parents=parents, metrics=metrics,
                          extra=extra) as writer:  # fmt: skip
            fill(writer, self.chunks())
        self.discard()
        return writer.artifact

    def discard(self) -> None:
        """Remove the staging folder and release its lock."""
        shutil.rmtree(self.path, ignore_errors=True)
        self.release()

    def release(self) -> None:
        """Release the lock (a finished or abandoned writer)."""
        with contextlib.suppress(Exception):
            self._lock.close()


def _committed(store: Any, kind: str, plant: str, token: str) -> Artifact | None:
    for artifact in store.list(kind=kind, plant=plant):
        if artifact.manifest.get("extra", {}).get("staged_token") == token:
            return artifact
    return None


def _lock(path: Path, *, wait: bool) -> IO[bytes] | None:
    handle = open(path / _LOCK, "a+b")  # noqa: SIM115 - held for the writer's life
    try:
        fcntl.flock(handle.fileno(), fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
    except BlockingIOError:
        handle.close()
        return None
    return handle


def stage(
    store: Any,
    kind: str,
    plant: str,
    *,
    config: dict[str, Any],
    seed: int | None,
    parents: list[str],
    extra: dict[str, Any] | None = None,
) -> StagedArtifact:
    """Start a staged artifact of ``kind`` for ``plant`` (held by this process).

    Raises:
        StoreError: An unknown kind, a bad plant id, a store that is not writable.
    """
    kind, plant = check_kind(kind), check_plant_id(plant)
    store.check_writable(kind, plant)
    token = secrets.token_hex(6)
    path = (
        store.root / SESSIONS_DIR / f"{kind}.{plant}.{os.getpid()}.{token}.{socket.gethostname()}"
    )
    info = {
        "kind": kind, "plant": plant, "token": token, "config": to_jsonable(config, "config"),
        "seed": seed, "parents": list(parents), "extra": to_jsonable(extra or {}, "extra"),
    }  # fmt: skip
    try:
        (path / _CHUNKS).mkdir(parents=True)
        lock = _lock(path, wait=True)
        assert lock is not None
        _write_json_atomic(path / _INFO, info)
    except PermissionError:
        raise StoreError(
            f"store {store.display_root} is not writable (permission denied)"
        ) from None
    except OSError as err:
        raise StoreError(f"store {store.display_root} is not writable: {err.strerror}") from None
    return StagedArtifact(store, path, info, lock)


def abandoned(
    store: Any, kind: str | None = None, plant: str | None = None
) -> list[StagedArtifact]:
    """Staged artifacts whose writer is gone (their lock is free), now held by the caller.

    Folders without a readable ``staged.json`` (a writer killed while creating it) are removed.
    """
    root = store.root / SESSIONS_DIR
    if not root.is_dir():
        return []
    found = []
    for path in sorted(root.iterdir()):
        if not path.is_dir():
            continue
        if (kind and not path.name.startswith(f"{kind}.")) or (
            plant and path.name.split(".")[1:2] != [plant]
        ):
            continue
        lock = _lock(path, wait=False)
        if lock is None:
            continue  # its writer is alive
        try:
            info = json.loads((path / _INFO).read_text(encoding="utf-8"))
            if not isinstance(info, dict) or not {"kind", "plant", "token"} <= set(info):
                raise ValueError(path)
        except (OSError, ValueError):
            shutil.rmtree(path, ignore_errors=True)
            lock.close()
            continue
        found.append(StagedArtifact(store, path, info, lock))
    return found
