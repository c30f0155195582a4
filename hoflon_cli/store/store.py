"""A versioned, content-hashed artifact store on a plain directory tree.

Layout under the store root (default ``./artifacts``)::

    <plant>/<kind>/v0001/manifest.json   one committed artifact: its manifest ...
    <plant>/<kind>/v0001/<payload...>    ... and its payload files (read-only)
    <plant>/<kind>/tags.json             user tags of that plant and kind: {"name": version}
    <plant>/<kind>/.highwater            highest version ever committed (never reused)
    <plant>/<kind>/.lock                 fcntl lock serialising commits, tags and removals
    .tmp/                                writes in progress and removals under way

How a write stays atomic: the payload is written into a private directory under ``.tmp/`` (same
filesystem as the slots), every file is hashed, ``manifest.json`` is written last, and then,
holding the (plant, kind) lock, the next free version number is claimed and the whole directory
is renamed into its slot with one ``os.rename``. A reader therefore sees either nothing or a
complete artifact; ``latest`` is derived (the highest complete version), never stored, so it
cannot go stale. A crash leaves at most a directory under ``.tmp/``, which :meth:`gc` removes
once its owner is dead or it is old.
"""

from __future__ import annotations

import builtins
import contextlib
import errno
import fcntl
import json
import os
import re
import secrets
import shutil
import socket
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

from hoflon_cli import __version__
from hoflon_cli.errors import ArtifactError, PlantError, StoreError
from hoflon_cli.store.manifest import (
    KINDS,
    MANIFEST_FILE,
    PLANT_ID_PATTERN,
    artifact_id,
    build_manifest,
    hash_file,
    parse_artifact_id,
    read_manifest,
    scan_payload,
    to_jsonable,
    verify_payload,
    write_manifest,
)

__all__ = [
    "DEFAULT_GC_MAX_AGE_SECONDS",
    "TAG_PATTERN",
    "Artifact",
    "ArtifactWriter",
    "ArtifactStore",
    "GcResult",
    "RemoveResult",
    "VerifyResult",
    "canonical_plant",
    "check_kind",
    "check_tag_name",
]

DEFAULT_GC_MAX_AGE_SECONDS = 24 * 3600
"""A temporary directory untouched this long is removed by ``gc`` even if its owner seems alive."""

TAG_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")
_VERSION_SELECTOR = re.compile(r"^[vV]?0*(\d+)$")
_SLOT_PATTERN = re.compile(r"^v(\d{4,})$")
_TEMP_DIR = ".tmp"
_TAGS_FILE = "tags.json"
_HIGHWATER_FILE = ".highwater"
_LOCK_FILE = ".lock"
_MAX_CLAIM_ATTEMPTS = 1000
_JSON_TEMP_PATTERN = re.compile(r"^\..+\.(\d+)\.[0-9a-f]{8}\.tmp$")
# short names of the known plants, used when hoflon_cli.plants is not importable
_PLANT_ALIASES = {"poly": "polymerization-cstr", "paper": "paper-machine"}


def _quote(text: str) -> str:
    """``'text'`` for messages; control characters escaped so a message stays one line."""
    return f"'{text}'" if str(text).isprintable() else repr(str(text))


def canonical_plant(name: str) -> str:
    """The long plant id for ``name`` ("poly" -> "polymerization-cstr"; long ids pass through).

    Uses the plant registry when it is importable, else a small alias table. The store is
    plant-agnostic: any kebab-case id is accepted.

    Raises:
        StoreError: if ``name`` is not a valid kebab-case id.
    """
    text = str(name).strip()
    try:
        from hoflon_cli.plants.registry import get_plant_spec
    except ImportError:
        pass
    else:
        try:
            return str(get_plant_spec(text).id)
        except PlantError:
            pass
    text = _PLANT_ALIASES.get(text, text)
    if not PLANT_ID_PATTERN.match(text):
        raise StoreError(
            f"invalid plant id {_quote(name)} (use a kebab-case id like polymerization-cstr)"
        )
    return text


def check_kind(kind: str) -> str:
    """Return ``kind`` if it is one of the artifact kinds, else raise a one-line StoreError."""
    if kind not in KINDS:
        raise StoreError(f"unknown artifact kind {_quote(kind)} (known: {', '.join(KINDS)})")
    return kind


def check_tag_name(name: str) -> str:
    """Validate a user tag: ``[A-Za-z0-9][A-Za-z0-9._-]{0,63}``, not ``latest``, not ``vN``."""
    if not TAG_PATTERN.match(name):
        raise StoreError(
            f"invalid tag name {_quote(name)} (letters, digits, '.', '_', '-'; up to 64; "
            "starting with a letter or digit)"
        )
    if name.lower() == "latest" or _VERSION_SELECTOR.match(name):
        raise StoreError(f"tag name '{name}' is reserved (it would read as a version or 'latest')")
    return name


def _display(root: Path) -> str:
    text = str(root)
    if not root.is_absolute() and not text.startswith("."):
        text = f"./{text}"
    return text


def _short_list(items: Sequence[str], limit: int = 10) -> str:
    if len(items) <= limit:
        return ", ".join(items)
    return ", ".join([*items[:3], "...", *items[-3:]])


def _fsync_dir(path: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _write_json_atomic(path: Path, data: Any) -> None:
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
    for folder, _, filenames in os.walk(path):
        for name in filenames:
            with contextlib.suppress(OSError):
                os.chmod(os.path.join(folder, name), 0o644)


@dataclass(frozen=True)
class Artifact:
    """A committed artifact: an immutable directory of payload files and its manifest.

    Attributes:
        path: The artifact directory.
        manifest: The parsed ``manifest.json`` (see :mod:`hoflon_cli.store.manifest`).
    """

    path: Path
    manifest: dict[str, Any] = field(repr=False, compare=False)

    @property
    def id(self) -> str:
        """``"{plant}/{kind}/v{version}"``."""
        return str(self.manifest["id"])

    @property
    def kind(self) -> str:
        """One of dataset, critic, aae, iql, rollout, report."""
        return str(self.manifest["kind"])

    @property
    def plant(self) -> str:
        """Long plant id, e.g. ``polymerization-cstr``."""
        return str(self.manifest["plant"])

    @property
    def version(self) -> int:
        """Version number within (plant, kind), from 1."""
        return int(self.manifest["version"])

    @property
    def created_at(self) -> str:
        """UTC ISO-8601 commit time."""
        return str(self.manifest.get("created_at", ""))

    @property
    def config(self) -> dict[str, Any]:
        """The full configuration the artifact was made with."""
        return dict(self.manifest.get("config") or {})

    @property
    def seed(self) -> int | None:
        """The root seed, if any."""
        return self.manifest.get("seed")

    @property
    def parents(self) -> list[str]:
        """Ids of the artifacts this one was made from."""
        return list(self.manifest.get("parents") or [])

    @property
    def metrics(self) -> dict[str, Any]:
        """Results recorded at commit time."""
        return dict(self.manifest.get("metrics") or {})

    @property
    def extra(self) -> dict[str, Any]:
        """Further manifest fields (feature spec, library versions, ...)."""
        return dict(self.manifest.get("extra") or {})

    @property
    def files(self) -> dict[str, dict[str, Any]]:
        """``{relative path: {"sha256", "size"}}`` of every payload file."""
        return dict(self.manifest["files"])

    @property
    def size(self) -> int:
        """Total payload bytes."""
        return sum(int(entry["size"]) for entry in self.manifest["files"].values())

    def file(self, name: str) -> Path:
        """Path of payload file ``name`` (relative POSIX path as listed in the manifest).

        Raises:
            ArtifactError: if the manifest does not list ``name``.
        """
        if name not in self.manifest["files"]:
            have = ", ".join(sorted(self.manifest["files"])) or "no files"
            raise ArtifactError(f"artifact {self.id} has no file '{name}' (has: {have})")
        return self.path / name

    def summary(self) -> dict[str, Any]:
        """A JSON-able one-row description (for listings)."""
        return {
            "id": self.id,
            "plant": self.plant,
            "kind": self.kind,
            "version": self.version,
            "created_at": self.created_at,
            "size": self.size,
            "n_files": len(self.manifest["files"]),
            "seed": self.seed,
            "parents": self.parents,
            "metrics": self.metrics,
            "path": str(self.path),
        }


@dataclass(frozen=True)
class VerifyResult:
    """The outcome of checking one artifact (or one tag) of the store.

    Attributes:
        id: The artifact id, or ``"{plant}/{kind}:{tag}"`` for a tag.
        ok: True when every check passed.
        problem: One line describing the first problem found, or None.
    """

    id: str
    ok: bool
    problem: str | None = None


@dataclass(frozen=True)
class RemoveResult:
    """What :meth:`ArtifactStore.rm` did.

    Attributes:
        id: The removed artifact.
        removed_tags: Tags that pointed at it and were removed with it.
        children: Artifacts that name it as a parent (their lineage now dangles).
    """

    id: str
    removed_tags: list[str]
    children: list[str]


@dataclass(frozen=True)
class GcResult:
    """What :meth:`ArtifactStore.gc` did.

    Attributes:
        removed_temp: Names of abandoned temporary directories that were removed.
        kept_temp: Temporary directories left alone (their writer is still running).
        removed_tags: ``"{plant}/{kind}:{tag}"`` of tags that pointed at missing versions.
    """

    removed_temp: list[str]
    kept_temp: list[str]
    removed_tags: list[str]


class ArtifactWriter:
    """Context manager that builds one artifact and commits it atomically on a clean exit.

    Write payload files into :attr:`path`, fill :attr:`metrics` and :attr:`extra`; after the
    ``with`` block :attr:`artifact` is the committed artifact. An exception inside the block
    removes the temporary directory, leaves the store unchanged and propagates.
    """

    def __init__(
        self,
        store: ArtifactStore,
        *,
        kind: str,
        plant: str,
        config: dict[str, Any],
        seed: int | None,
        parents: list[str],
        metrics: dict[str, Any],
        extra: dict[str, Any],
    ) -> None:
        self._store = store
        self.kind = kind
        self.plant = plant
        self.config = config
        self.seed = seed
        self.parents = parents
        self.metrics: dict[str, Any] = metrics
        self.extra: dict[str, Any] = extra
        self._path: Path | None = None
        self._artifact: Artifact | None = None

    @property
    def path(self) -> Path:
        """The private temporary directory to write payload files into."""
        if self._path is None:
            raise StoreError("the artifact writer is not open; use it as 'with store.create(...)'")
        return self._path

    @property
    def artifact(self) -> Artifact:
        """The committed artifact (available after the ``with`` block ends without error)."""
        if self._artifact is None:
            raise StoreError(f"the {self.kind} artifact for {self.plant} is not committed yet")
        return self._artifact

    def __enter__(self) -> ArtifactWriter:
        if self._path is not None or self._artifact is not None:
            raise StoreError("an artifact writer can be used only once")
        self._path = self._store._make_temp_dir("write")
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        path = self.path
        if exc_type is not None:
            self._store._discard(path)
            return
        try:
            self._artifact = self._store._commit(self, path)
        except BaseException:
            self._store._discard(path)
            raise


class ArtifactStore:
    """Versioned artifacts per (plant, kind) with aliases, lineage and verified reads.

    Args:
        root: The store directory (created on the first write).
        create: Allow creating ``root`` when it does not exist; with False a missing root is an
            error.

    Raises:
        StoreError: if ``root`` is an existing file, or is missing and ``create`` is False.
    """

    def __init__(self, root: str | os.PathLike[str], create: bool = True) -> None:
        self._root = Path(root)
        self._create = create
        if self._root.exists() and not self._root.is_dir():
            raise StoreError(f"store path {_display(self._root)} is a file, not a directory")
        if not create and not self._root.is_dir():
            raise StoreError(f"no artifact store at {_display(self._root)}")

    def __repr__(self) -> str:
        return f"ArtifactStore({str(self._root)!r})"

    @property
    def root(self) -> Path:
        """The store directory."""
        return self._root

    @property
    def display_root(self) -> str:
        """The root as shown in messages (``./artifacts`` for a relative ``artifacts``)."""
        return _display(self._root)

    # ------------------------------------------------------------------ writing

    def check_writable(self, kind: str, plant: str) -> None:
        """Fail now if a new ``kind`` artifact of ``plant`` could not be committed.

        Called before minutes of work, so that a read-only store fails first, not after it.
        Creates nothing: every directory a commit writes into (the scratch area, the kind's
        folder with its lock and counters) must exist and be writable, or else its nearest
        existing parent must be.

        Raises:
            StoreError: the store path is a file, or the user may not write there.
        """
        if self._root.exists() and not self._root.is_dir():
            raise StoreError(f"store path {self.display_root} is a file, not a directory")
        folder = self._kind_dir(canonical_plant(plant), check_kind(kind))
        needed = [_nearest_existing(self._root / _TEMP_DIR), _nearest_existing(folder)]
        if (folder / _LOCK_FILE).exists():  # opened for appending (the counters and tags are
            needed.append(folder / _LOCK_FILE)  # replaced, which needs the folder only)
        for path in needed:
            mode = os.W_OK | (os.X_OK if path.is_dir() else 0)
            if not os.access(path, mode):
                raise StoreError(f"store {self.display_root} is not writable (permission denied)")

    def create(
        self,
        kind: str,
        plant: str,
        *,
        config: dict[str, Any] | Any | None = None,
        seed: int | None = None,
        parents: Sequence[str | Artifact] = (),
        metrics: dict[str, Any] | None = None,
        extra: dict[str, Any] | None = None,
    ) -> ArtifactWriter:
        """Start writing a new artifact; use the result as a context manager.

        Args:
            kind: One of dataset, critic, aae, iql, rollout, report.
            plant: Plant id (short names such as ``poly`` are mapped to the long id).
            config: The full configuration (a dict or a config dataclass), copied verbatim.
            seed: The root seed of the work.
            parents: Artifacts (or their ids) this one is made from; each must exist.
            metrics: Initial metrics (the writer's ``metrics`` dict can be filled later).
            extra: Initial extra manifest fields.

        Raises:
            StoreError: unknown kind, invalid plant, unknown parent, or a config JSON cannot hold.
        """
        kind = check_kind(kind)
        plant = canonical_plant(plant)
        config_dict = to_jsonable(config or {}, "config")
        if not isinstance(config_dict, dict):
            raise StoreError("config must be a mapping or a config dataclass")
        seed_value = to_jsonable(seed, "seed")
        if seed_value is not None and (
            isinstance(seed_value, bool) or not isinstance(seed_value, int)
        ):
            raise StoreError(f"seed must be an integer or None, not {seed!r}")
        parent_ids = [self._check_parent(parent) for parent in parents]
        return ArtifactWriter(
            self,
            kind=kind,
            plant=plant,
            config=config_dict,
            seed=seed_value,
            parents=parent_ids,
            metrics=dict(metrics or {}),
            extra=dict(extra or {}),
        )

    def _check_parent(self, parent: str | Artifact) -> str:
        text = parent.id if isinstance(parent, Artifact) else str(parent)
        parsed = parse_artifact_id(text)
        if parsed is None:
            raise StoreError(
                f"parent '{text}' is not an artifact id like polymerization-cstr/dataset/v1"
            )
        plant, kind, version = parsed
        if not (self._slot(plant, kind, version) / MANIFEST_FILE).is_file():
            raise StoreError(f"parent '{text}' is not in store {self.display_root}")
        return artifact_id(plant, kind, version)

    def _ensure_root(self) -> None:
        if self._root.is_dir():
            return
        if self._root.exists():
            raise StoreError(f"store path {self.display_root} is a file, not a directory")
        if not self._create:
            raise StoreError(f"no artifact store at {self.display_root}")
        try:
            self._root.mkdir(parents=True, exist_ok=True)
        except PermissionError:
            raise StoreError(
                f"cannot create store {self.display_root}: permission denied"
            ) from None
        except OSError as err:
            raise StoreError(f"cannot create store {self.display_root}: {err.strerror}") from None

    def _make_temp_dir(self, purpose: str) -> Path:
        self._ensure_root()
        name = f"{purpose}.{os.getpid()}.{secrets.token_hex(6)}.{socket.gethostname()}"
        path = self._root / _TEMP_DIR / name
        try:
            path.parent.mkdir(exist_ok=True)
            path.mkdir()
        except PermissionError:
            raise StoreError(
                f"store {self.display_root} is not writable (permission denied)"
            ) from None
        except OSError as err:
            raise StoreError(f"store {self.display_root} is not writable: {err.strerror}") from None
        return path

    def _discard(self, path: Path) -> None:
        if path.exists():
            _make_writable(path)
            shutil.rmtree(path, ignore_errors=True)

    def _kind_dir(self, plant: str, kind: str) -> Path:
        return self._root / plant / kind

    def _slot(self, plant: str, kind: str, version: int) -> Path:
        return self._kind_dir(plant, kind) / f"v{version:04d}"

    @contextlib.contextmanager
    def _locked(self, plant: str, kind: str) -> Iterator[Path]:
        folder = self._kind_dir(plant, kind)
        try:
            folder.mkdir(parents=True, exist_ok=True)
            handle = open(folder / _LOCK_FILE, "a+b")  # noqa: SIM115 - closed below
        except PermissionError:
            raise StoreError(
                f"store {self.display_root} is not writable (permission denied)"
            ) from None
        try:
            fcntl.flock(handle.fileno(), fcntl.LOCK_EX)
            yield folder
        finally:
            handle.close()  # closing releases the lock

    def _highwater(self, plant: str, kind: str) -> int:
        try:
            value = json.loads((self._kind_dir(plant, kind) / _HIGHWATER_FILE).read_text())
        except (OSError, ValueError):
            return 0
        return value if isinstance(value, int) and not isinstance(value, bool) else 0

    def _slots(self, plant: str, kind: str) -> dict[int, Path]:
        """Every version slot directory (complete or not) of (plant, kind)."""
        folder = self._kind_dir(plant, kind)
        slots: dict[int, Path] = {}
        try:
            entries = list(os.scandir(folder))
        except (FileNotFoundError, NotADirectoryError):
            return slots
        for entry in entries:
            match = _SLOT_PATTERN.match(entry.name)
            if match and entry.is_dir(follow_symlinks=False):
                slots[int(match.group(1))] = Path(entry.path)
        return dict(sorted(slots.items()))

    def _versions(self, plant: str, kind: str) -> dict[int, Path]:
        """Complete versions (slot with a manifest) of (plant, kind), ascending."""
        return {
            v: path
            for v, path in self._slots(plant, kind).items()
            if (path / MANIFEST_FILE).is_file()
        }

    def _commit(self, writer: ArtifactWriter, path: Path) -> Artifact:
        plant, kind = writer.plant, writer.kind
        where = f"the new {kind} artifact for {plant}"
        if not path.is_dir():
            raise StoreError(f"the temporary directory of {where} vanished: {path}")
        if (path / MANIFEST_FILE).exists():
            raise StoreError(f"{where} may not contain a payload file named {MANIFEST_FILE}")
        try:
            names = scan_payload(path, where)
        except ArtifactError as err:
            raise StoreError(str(err)) from None
        files: dict[str, dict[str, Any]] = {}
        for name in names:
            digest, size = hash_file(path / name, sync=True)
            files[name] = {"sha256": digest, "size": size}
            os.chmod(path / name, 0o444)
        metrics = to_jsonable(writer.metrics, "metrics")
        extra = to_jsonable(writer.extra, "extra")
        try:
            with self._locked(plant, kind) as folder:
                version = max(
                    max(self._slots(plant, kind), default=0), self._highwater(plant, kind)
                )
                for _ in range(_MAX_CLAIM_ATTEMPTS):
                    version += 1
                    manifest = build_manifest(
                        plant=plant,
                        kind=kind,
                        version=version,
                        config=writer.config,
                        seed=writer.seed,
                        parents=writer.parents,
                        metrics=metrics,
                        extra=extra,
                        files=files,
                        hoflon_version=__version__,
                    )
                    write_manifest(path, manifest)
                    slot = self._slot(plant, kind, version)
                    try:
                        # rename(2) is atomic and refuses a non-empty target; the lock already
                        # keeps writers apart, this also holds where flock is a no-op (some NFS)
                        os.rename(path, slot)
                        break
                    except OSError as err:
                        if err.errno not in (errno.ENOTEMPTY, errno.EEXIST):
                            raise
                else:
                    raise StoreError(f"could not claim a version slot for {where}")
                _fsync_dir(folder)
                # The rename committed the artifact. The high-water mark only keeps a number from
                # being reused after an rm, and rm records it itself, so a full disk here must
                # not turn a committed write into a reported failure.
                with contextlib.suppress(OSError):
                    _write_json_atomic(
                        folder / _HIGHWATER_FILE, max(version, self._highwater(plant, kind))
                    )
        except PermissionError:
            raise StoreError(
                f"store {self.display_root} is not writable (permission denied)"
            ) from None
        return Artifact(slot, manifest)

    # ------------------------------------------------------------------ reading

    def _combos(self) -> list[tuple[str, str]]:
        """Every (plant, kind) folder of the store, sorted."""
        combos: list[tuple[str, str]] = []
        if not self._root.is_dir():
            return combos
        for plant_dir in sorted(self._root.iterdir()):
            if not plant_dir.is_dir() or not PLANT_ID_PATTERN.match(plant_dir.name):
                continue
            for kind in KINDS:
                if (plant_dir / kind).is_dir():
                    combos.append((plant_dir.name, kind))
        return combos

    def _load(self, plant: str, kind: str, version: int, *, verify: bool) -> Artifact:
        path = self._slot(plant, kind, version)
        expected = artifact_id(plant, kind, version)
        manifest = read_manifest(path, expected)
        if (
            manifest.get("id") != expected
            or manifest.get("plant") != plant
            or manifest.get("kind") != kind
            or manifest.get("version") != version
        ):
            raise ArtifactError(
                f"manifest in the slot of {expected} describes '{manifest.get('id')}' (moved or copied?)"
            )
        if verify:
            verify_payload(path, manifest, expected)
        return Artifact(path, manifest)

    def tags(self, kind: str, plant: str) -> dict[str, int]:
        """The user tags of (plant, kind): ``{name: version}`` (may point at removed versions).

        Raises:
            StoreError: if the tags file is corrupt.
        """
        path = self._kind_dir(canonical_plant(plant), check_kind(kind)) / _TAGS_FILE
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            return {}
        except (OSError, ValueError):
            raise StoreError(f"corrupt tags file {path}") from None
        if not isinstance(data, dict) or not all(
            isinstance(v, int) and not isinstance(v, bool) for v in data.values()
        ):
            raise StoreError(f"corrupt tags file {path}")
        return dict(sorted(data.items()))

    def tags_of(self, artifact: Artifact) -> list[str]:
        """Tag names that point at ``artifact``."""
        return [
            n for n, v in self.tags(artifact.kind, artifact.plant).items() if v == artifact.version
        ]

    def _select(self, plant: str, kind: str, selector: str) -> int | None:
        versions = self._versions(plant, kind)
        if selector.lower() == "latest":
            return max(versions, default=None)
        match = _VERSION_SELECTOR.match(selector)
        if match:
            number = int(match.group(1))
            return number if number in versions else None
        if not TAG_PATTERN.match(selector):
            return None
        version = self.tags(kind, plant).get(selector)
        if version is not None and version not in versions:
            raise StoreError(
                f"tag '{selector}' of {plant}/{kind} points at v{version}, which no longer "
                "exists (run: hoflon store gc)"
            )
        return version

    def _unknown(
        self, selector: str, combos: list[tuple[str, str]], kind: str | None, plant: str | None
    ) -> StoreError:
        if kind and plant:
            have = [f"v{v}" for v in self._versions(plant, kind)]
            tags = list(self.tags(kind, plant))
            what = _short_list(have) if have else "none yet"
            if tags:
                what += f"; tags: {_short_list(tags)}"
            return StoreError(f"no {kind} artifact '{selector}' for {plant} (have {what})")
        have_ids = [artifact_id(p, k, v) for p, k in combos for v in self._versions(p, k)]
        scope = " ".join(x for x in (kind, f"for {plant}" if plant else None) if x)
        scope = f" {scope}" if scope else ""
        if not have_ids:
            return StoreError(
                f"no artifact '{selector}'{scope} in store {self.display_root} (none there yet)"
            )
        return StoreError(
            f"no artifact '{selector}'{scope} in store {self.display_root} (have {_short_list(have_ids)})"
        )

    def locate(
        self, ref: str, kind: str | None = None, plant: str | None = None
    ) -> tuple[str, str, int]:
        """Turn a reference into ``(plant, kind, version)`` without reading the artifact.

        ``ref`` is a full id (``polymerization-cstr/critic/v3``), ``plant/kind/<selector>``, or a
        selector (``latest``, ``v3``, ``3``, a tag) scoped by ``kind`` and ``plant``. With a
        selector and no kind or plant, every matching (plant, kind) is searched and exactly one
        must match.

        Raises:
            StoreError: unknown or ambiguous reference, or one that contradicts ``kind``/``plant``.
        """
        ref = str(ref).strip()
        if not ref.isprintable():  # a newline or control character: quote it, keep one line
            raise StoreError(
                f"malformed artifact reference {_quote(ref)} (use e.g. polymerization-cstr/critic/v3)"
            )
        kind = check_kind(kind) if kind else None
        plant = canonical_plant(plant) if plant else None
        parsed = parse_artifact_id(ref)
        if parsed is None and ref.count("/") == 2:
            ref_plant, ref_kind, selector = ref.split("/")
            parsed_scope: tuple[str, str] | None = (
                canonical_plant(ref_plant),
                check_kind(ref_kind),
            )
        elif parsed is not None:
            parsed_scope = (parsed[0], parsed[1])
            selector = f"v{parsed[2]}"
        elif "/" in ref or not ref:
            raise StoreError(
                f"malformed artifact reference '{ref}' (use e.g. polymerization-cstr/critic/v3)"
            )
        else:
            parsed_scope = None
            selector = ref
        if parsed_scope is not None:
            if plant and parsed_scope[0] != plant:
                raise StoreError(f"'{ref}' is an artifact of {parsed_scope[0]}, not {plant}")
            if kind and parsed_scope[1] != kind:
                raise StoreError(f"'{ref}' is a {parsed_scope[1]} artifact, not a {kind}")
            plant, kind = parsed_scope
        if plant and kind:
            combos = [(plant, kind)]
        else:
            combos = [
                (p, k)
                for p, k in self._combos()
                if (not plant or p == plant) and (not kind or k == kind)
            ]
        matches = [(p, k, v) for p, k in combos if (v := self._select(p, k, selector)) is not None]
        if len(matches) == 1:
            return matches[0]
        if not matches:
            raise self._unknown(selector, combos, kind, plant)
        ids = [artifact_id(*m) for m in matches]
        raise StoreError(
            f"'{ref}' is ambiguous in store {self.display_root}: {_short_list(ids)} "
            "(give --plant and --kind, or a full id)"
        )

    def resolve(
        self, ref: str, kind: str | None = None, plant: str | None = None, *, verify: bool = True
    ) -> Artifact:
        """The artifact ``ref`` names, after checking every file's size and SHA-256.

        Args:
            ref: ``latest``, ``vN``, ``N``, a tag, or a full id ``plant/kind/vN``.
            kind: Artifact kind scoping a short ``ref`` (and checked against a full id).
            plant: Plant id or short name scoping a short ``ref``.
            verify: Check payload hashes (on by default; off only for listings and removal).

        Raises:
            StoreError: unknown or ambiguous reference.
            ArtifactError: corrupt manifest, newer schema, missing/extra/modified/escaping file.
        """
        plant_, kind_, version = self.locate(ref, kind, plant)
        return self._load(plant_, kind_, version, verify=verify)

    def latest(self, kind: str, plant: str, *, verify: bool = True) -> Artifact | None:
        """The highest complete version of (plant, kind), verified; None when there is none."""
        kind = check_kind(kind)
        plant = canonical_plant(plant)
        version = max(self._versions(plant, kind), default=None)
        return None if version is None else self._load(plant, kind, version, verify=verify)

    def list(self, kind: str | None = None, plant: str | None = None) -> list[Artifact]:
        """Every readable artifact (manifest only, hashes not checked), by plant, kind, version.

        Artifacts whose manifest cannot be read are left out; :meth:`verify` reports them.
        """
        kind = check_kind(kind) if kind else None
        plant = canonical_plant(plant) if plant else None
        found: list[Artifact] = []
        for p, k in self._combos():
            if (plant and p != plant) or (kind and k != kind):
                continue
            for version in self._versions(p, k):
                with contextlib.suppress(ArtifactError):
                    found.append(self._load(p, k, version, verify=False))
        return found

    def is_empty(self) -> bool:
        """True when the store holds no committed artifact at all."""
        return not any(self._versions(p, k) for p, k in self._combos())

    def children(self, ref: str | Artifact) -> builtins.list[str]:
        """Ids of the artifacts that list ``ref`` (an id or Artifact) among their parents."""
        target = ref.id if isinstance(ref, Artifact) else str(ref)
        return [a.id for a in self.list() if target in a.parents]

    # ------------------------------------------------------------------ managing

    def tag(
        self, ref: str, name: str, kind: str | None = None, plant: str | None = None
    ) -> Artifact:
        """Point tag ``name`` of the artifact's (plant, kind) at it (moving an existing tag).

        Raises:
            StoreError: invalid tag name, unknown reference.
            ArtifactError: the artifact fails verification (a tag is never put on a bad one).
        """
        check_tag_name(name)
        artifact = self.resolve(ref, kind, plant)
        try:
            with self._locked(artifact.plant, artifact.kind) as folder:
                tags = self.tags(artifact.kind, artifact.plant)
                tags[name] = artifact.version
                _write_json_atomic(folder / _TAGS_FILE, dict(sorted(tags.items())))
        except PermissionError:
            raise StoreError(
                f"store {self.display_root} is not writable (permission denied)"
            ) from None
        return artifact

    def untag(self, name: str, kind: str, plant: str) -> int:
        """Remove tag ``name`` of (plant, kind); returns the version it pointed at.

        Raises:
            StoreError: if there is no such tag.
        """
        kind = check_kind(kind)
        plant = canonical_plant(plant)
        with self._locked(plant, kind) as folder:
            tags = self.tags(kind, plant)
            if name not in tags:
                have = _short_list(list(tags)) if tags else "none"
                raise StoreError(f"no tag '{name}' for {plant}/{kind} (have {have})")
            version = tags.pop(name)
            _write_json_atomic(folder / _TAGS_FILE, tags)
        return version

    def rm(
        self, ref: str, kind: str | None = None, plant: str | None = None, *, force: bool = False
    ) -> RemoveResult:
        """Remove one artifact atomically (its version number is never reused) and its tags.

        Other artifacts are untouched. An artifact that others name as a parent is removed only
        with ``force=True`` (their lineage then names a missing id).

        Raises:
            StoreError: unknown reference, or children exist and ``force`` is False.
        """
        plant_, kind_, version = self.locate(ref, kind, plant)
        target = artifact_id(plant_, kind_, version)
        children = self.children(target)
        if children and not force:
            raise StoreError(
                f"{target} is a parent of {_short_list(children)}; use --force to remove it anyway"
            )
        trash = self._make_temp_dir("rm")
        try:
            with self._locked(plant_, kind_) as folder:
                slot = self._slot(plant_, kind_, version)
                os.rename(slot, trash / slot.name)
                _fsync_dir(folder)
                highwater = max(self._highwater(plant_, kind_), version)
                _write_json_atomic(folder / _HIGHWATER_FILE, highwater)
                tags = self.tags(kind_, plant_)
                removed = sorted(n for n, v in tags.items() if v == version)
                if removed:
                    kept = {n: v for n, v in tags.items() if v != version}
                    _write_json_atomic(folder / _TAGS_FILE, kept)
        except PermissionError:
            raise StoreError(
                f"store {self.display_root} is not writable (permission denied)"
            ) from None
        finally:
            self._discard(trash)
        return RemoveResult(id=target, removed_tags=removed, children=children)

    def gc(self, *, max_age_seconds: float = DEFAULT_GC_MAX_AGE_SECONDS) -> GcResult:
        """Remove abandoned temporary directories and tags that point at missing versions.

        A temporary directory (or a half-written tags/high-water file) is abandoned when the
        process that made it (on this host) is dead, or when nothing in it changed for
        ``max_age_seconds``.
        """
        removed_temp: list[str] = []
        kept_temp: list[str] = []
        temp_root = self._root / _TEMP_DIR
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
                        self._discard(entry)
                    else:
                        entry.unlink(missing_ok=True)
                    removed_temp.append(entry.name)
                else:
                    kept_temp.append(entry.name)
        removed_tags: list[str] = []
        for plant, kind in self._combos():
            # half-written tags/high-water files of a writer killed inside _write_json_atomic
            for entry in sorted(self._kind_dir(plant, kind).iterdir()):
                match = _JSON_TEMP_PATTERN.match(entry.name)
                if match is None:
                    continue
                with contextlib.suppress(FileNotFoundError):
                    too_old = now - entry.lstat().st_mtime > max_age_seconds
                    if too_old or not _pid_alive(int(match.group(1))):
                        entry.unlink()
                        removed_temp.append(f"{plant}/{kind}/{entry.name}")
            tags = self.tags(kind, plant)
            versions = self._versions(plant, kind)
            if all(v in versions for v in tags.values()):
                continue
            with self._locked(plant, kind) as folder:
                tags = self.tags(kind, plant)
                versions = self._versions(plant, kind)
                dangling = sorted(n for n, v in tags.items() if v not in versions)
                kept = {n: v for n, v in tags.items() if v in versions}
                _write_json_atomic(folder / _TAGS_FILE, kept)
            removed_tags += [f"{plant}/{kind}:{n}" for n in dangling]
        return GcResult(removed_temp=removed_temp, kept_temp=kept_temp, removed_tags=removed_tags)

    def verify(
        self, ref: str | None = None, kind: str | None = None, plant: str | None = None
    ) -> builtins.list[VerifyResult]:
        """Check one artifact (``ref``) or every artifact and tag of the store.

        Without ``ref``, ``kind``/``plant`` narrow the scope; incomplete version slots and tags
        pointing at missing versions count as problems too.

        Raises:
            StoreError: only for an unknown ``ref``; artifact problems are returned, not raised.
        """
        if ref is not None:
            plant_, kind_, version = self.locate(ref, kind, plant)
            return [self._verify_one(plant_, kind_, version)]
        kind = check_kind(kind) if kind else None
        plant = canonical_plant(plant) if plant else None
        results: list[VerifyResult] = []
        for p, k in self._combos():
            if (plant and p != plant) or (kind and k != kind):
                continue
            for version in self._slots(p, k):
                results.append(self._verify_one(p, k, version))
            try:
                tags = self.tags(k, p)
            except StoreError as err:
                results.append(VerifyResult(f"{p}/{k}:tags", False, str(err)))
                continue
            versions = self._versions(p, k)
            for name, version in tags.items():
                if version not in versions:
                    problem = f"tag '{name}' points at missing v{version} (run: hoflon store gc)"
                    results.append(VerifyResult(f"{p}/{k}:{name}", False, problem))
        return results

    def _verify_one(self, plant: str, kind: str, version: int) -> VerifyResult:
        target = artifact_id(plant, kind, version)
        try:
            self._load(plant, kind, version, verify=True)
        except ArtifactError as err:
            return VerifyResult(target, False, str(err))
        except OSError as err:
            return VerifyResult(target, False, f"cannot read {target}: {err.strerror or err}")
        return VerifyResult(target, True, None)
