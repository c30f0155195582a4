"""The artifact store core: creating and committing under a lock, reading, resolving, and tags.

:class:`ArtifactStore` keeps versioned artifacts per (plant, kind) on a plain directory tree
(see :mod:`hoflon_cli.store.layout`). :meth:`~ArtifactStore.create` hands out an
:class:`~hoflon_cli.store.writer.ArtifactWriter`, whose clean exit calls the commit here.
Removal, garbage collection and verification live in :mod:`hoflon_cli.store.maintenance`, which
the store's :meth:`~ArtifactStore.rm`, :meth:`~ArtifactStore.gc` and
:meth:`~ArtifactStore.verify` delegate to.

How a write stays atomic: the payload is written into a private directory under ``.tmp/`` (same
filesystem as the slots), every file is hashed, ``manifest.json`` is written last, and then,
holding the (plant, kind) lock, the next free version number is claimed and the whole directory
is renamed into its slot with one ``os.rename``. A reader therefore sees either nothing or a
complete artifact; ``latest`` is derived (the highest complete version), never stored, so it
cannot go stale. A crash leaves at most a directory under ``.tmp/``, which :meth:`gc` removes
once its owner is dead or it is old.

The store is plant-agnostic: a plant is any kebab-case id, checked by
:func:`~hoflon_cli.store.refs.check_plant_id`; callers map short names to ids.

This module is long because commit, locking, loading, reference resolution and tags share
the store's private helpers; removal, gc and verification live in ``maintenance``.
"""

from __future__ import annotations

import builtins
import contextlib
import errno
import fcntl
import json
import os
import secrets
import shutil
import socket
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from hoflon_cli import __version__
from hoflon_cli.errors import ArtifactError, StoreError
from hoflon_cli.store import maintenance
from hoflon_cli.store.artifact import Artifact, GcResult, RemoveResult, VerifyResult
from hoflon_cli.store.files import (
    _fsync_dir,
    _make_writable,
    _nearest_existing,
    _write_json_atomic,
)
from hoflon_cli.store.layout import (
    _HIGHWATER_FILE,
    _LOCK_FILE,
    _SLOT_PATTERN,
    _TAGS_FILE,
    _TEMP_DIR,
)
from hoflon_cli.store.maintenance import DEFAULT_GC_MAX_AGE_SECONDS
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
from hoflon_cli.store.refs import (
    _VERSION_SELECTOR,
    TAG_PATTERN,
    _display,
    _quote,
    _short_list,
    check_kind,
    check_plant_id,
    check_tag_name,
)
from hoflon_cli.store.writer import ArtifactWriter

__all__ = ["ArtifactStore", "ArtifactWriter"]

_MAX_CLAIM_ATTEMPTS = 1000


class ArtifactStore:
    """Versioned artifacts per (plant, kind) with tags, lineage and verified reads.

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
        folder = self._kind_dir(check_plant_id(plant), check_kind(kind))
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
            plant: Plant id, a kebab-case id such as ``polymerization-cstr``.
            config: The full configuration (a dict or a config dataclass), copied verbatim.
            seed: The root seed of the work.
            parents: Artifacts (or their ids) this one is made from; each must exist.
            metrics: Initial metrics (the writer's ``metrics`` dict can be filled later).
            extra: Initial extra manifest fields.

        Raises:
            StoreError: unknown kind, invalid plant, unknown parent, or a config JSON cannot hold.
        """
        kind = check_kind(kind)
        plant = check_plant_id(plant)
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
        path = self._kind_dir(check_plant_id(plant), check_kind(kind)) / _TAGS_FILE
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
        plant = check_plant_id(plant) if plant else None
        parsed = parse_artifact_id(ref)
        if parsed is None and ref.count("/") == 2:
            ref_plant, ref_kind, selector = ref.split("/")
            parsed_scope: tuple[str, str] | None = (
                check_plant_id(ref_plant),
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
            plant: Plant id scoping a short ``ref``.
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
        plant = check_plant_id(plant)
        version = max(self._versions(plant, kind), default=None)
        return None if version is None else self._load(plant, kind, version, verify=verify)

    def list(self, kind: str | None = None, plant: str | None = None) -> list[Artifact]:
        """Every readable artifact (manifest only, hashes not checked), by plant, kind, version.

        Artifacts whose manifest cannot be read are left out; :meth:`verify` reports them.
        """
        kind = check_kind(kind) if kind else None
        plant = check_plant_id(plant) if plant else None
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
        plant = check_plant_id(plant)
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
        return maintenance.rm(self, ref, kind, plant, force=force)

    def gc(self, *, max_age_seconds: float = DEFAULT_GC_MAX_AGE_SECONDS) -> GcResult:
        """Remove abandoned temporary directories and tags that point at missing versions.

        A temporary directory (or a half-written tags/high-water file) is abandoned when the
        process that made it (on this host) is dead, or when nothing in it changed for
        ``max_age_seconds``.
        """
        return maintenance.gc(self, max_age_seconds=max_age_seconds)

    def verify(
        self, ref: str | None = None, kind: str | None = None, plant: str | None = None
    ) -> builtins.list[VerifyResult]:
        """Check one artifact (``ref``) or every artifact and tag of the store.

        Without ``ref``, ``kind``/``plant`` narrow the scope; incomplete version slots and tags
        pointing at missing versions count as problems too.

        Raises:
            StoreError: only for an unknown ``ref``; artifact problems are returned, not raised.
        """
        return maintenance.verify(self, ref, kind, plant)
