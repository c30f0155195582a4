"""The artifact manifest: what an artifact is, where it came from, and the hash of every file.

A manifest is ``manifest.json`` at the top of an artifact directory, written last, after every
payload file has been hashed. Reading a manifest checks its shape and schema version; checking
an artifact directory against its manifest (:func:`verify_payload`) streams every file through
SHA-256 and refuses missing, modified, unexpected, or escaping files.

Manifest fields (schema version 1):

==================  =============================================================
``schema_version``  integer, :data:`MANIFEST_SCHEMA_VERSION` when written
``id``              ``"{plant}/{kind}/v{version}"``
``kind``            one of :data:`KINDS`
``plant``           kebab-case plant id, e.g. ``"polymerization-cstr"``
``version``         integer, counts up per (plant, kind) from 1, never reused
``created_at``      UTC ISO-8601 time of the commit, e.g. ``"2025-01-31T12:00:00Z"``
``hoflon_version``  package version that wrote the artifact
``git_commit``      commit of the hoflon source tree when known, else null
``config``          the full configuration of the unit of work (JSON object)
``seed``            the root seed (integer or null)
``parents``         lineage: ids of the artifacts this one was made from
``metrics``         JSON object of results (losses, scores, ...)
``extra``           JSON object of further fields (feature spec, library versions, ...)
``files``           ``{relative POSIX path: {"sha256": hex, "size": bytes}}`` for every payload file
==================  =============================================================
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from datetime import datetime, timezone
from functools import lru_cache
from pathlib import Path, PurePosixPath
from typing import Any

from hoflon_cli.errors import ArtifactError, StoreError
from hoflon_cli.jsonable import to_jsonable as jsonable

__all__ = [
    "MANIFEST_SCHEMA_VERSION",
    "MANIFEST_FILE",
    "KINDS",
    "PLANT_ID_PATTERN",
    "HASH_CHUNK_BYTES",
    "artifact_id",
    "parse_artifact_id",
    "to_jsonable",
    "utc_now_iso",
    "git_commit",
    "hash_file",
    "check_payload_path",
    "build_manifest",
    "write_manifest",
    "read_manifest",
    "scan_payload",
    "verify_payload",
]

MANIFEST_SCHEMA_VERSION = 1
MANIFEST_FILE = "manifest.json"
KINDS = (
    "dataset", "critic", "aae", "iql", "rollout", "report", "shadow", "session", "stress", "tuning",
    "scaling",
)  # fmt: skip
PLANT_ID_PATTERN = re.compile(r"^[a-z0-9][a-z0-9-]{0,63}$")
HASH_CHUNK_BYTES = 1 << 20
"""Files are hashed in chunks of this many bytes, so memory stays flat for any file size."""

_ID_PATTERN = re.compile(r"^([a-z0-9][a-z0-9-]{0,63})/([a-z]+)/[vV]?0*(\d+)$")
_SHA256_PATTERN = re.compile(r"^[0-9a-f]{64}$")
_REQUIRED_FIELDS = ("id", "kind", "plant", "version", "files")


def artifact_id(plant: str, kind: str, version: int) -> str:
    """The artifact id ``"{plant}/{kind}/v{version}"`` (no zero padding)."""
    return f"{plant}/{kind}/v{version}"


def parse_artifact_id(text: str) -> tuple[str, str, int] | None:
    """Split ``"plant/kind/vN"`` into ``(plant, kind, N)``; None if ``text`` is not such an id."""
    match = _ID_PATTERN.match(text.strip())
    if match is None or match.group(2) not in KINDS:
        return None
    return match.group(1), match.group(2), int(match.group(3))


def to_jsonable(obj: Any, where: str = "value") -> Any:
    """Strict JSON types for a manifest field (:func:`hoflon_cli.jsonable.to_jsonable`).

    Raises:
        StoreError: naming ``where`` (e.g. ``config.critic.lr``) for a value JSON cannot hold.
    """
    return jsonable(obj, where, StoreError)


def utc_now_iso() -> str:
    """The current UTC time as ISO-8601 with a ``Z`` suffix, to the microsecond."""
    now = datetime.now(timezone.utc).replace(tzinfo=None)
    return now.isoformat(timespec="microseconds") + "Z"


def _read_text(path: Path) -> str | None:
    try:
        return path.read_text(encoding="utf-8").strip()
    except (OSError, UnicodeDecodeError):
        return None


def _git_dir(start: Path) -> Path | None:
    for folder in (start, *start.parents):
        dot_git = folder / ".git"
        if dot_git.is_dir():
            return dot_git
        if dot_git.is_file():  # a worktree or submodule: "gitdir: <path>"
            text = _read_text(dot_git) or ""
            if text.startswith("gitdir:"):
                target = Path(text[len("gitdir:") :].strip())
                return target if target.is_absolute() else (folder / target).resolve()
    return None


def _resolve_ref(git_dir: Path, ref: str) -> str | None:
    # a worktree keeps its own HEAD but shares refs with the main repository ("commondir")
    common = git_dir
    commondir = _read_text(git_dir / "commondir")
    if commondir:
        common = (git_dir / commondir).resolve()
    for base in (git_dir, common):
        loose = _read_text(base / ref)
        if loose:
            return loose
    packed = _read_text(common / "packed-refs") or ""
    for line in packed.splitlines():
        parts = line.split()
        if len(parts) == 2 and parts[1] == ref:
            return parts[0]
    return None


@lru_cache(maxsize=1)
def git_commit() -> str | None:
    """The commit of the source tree hoflon runs from, or None when unknown.

    Best effort and silent: reads ``.git`` files directly (no subprocess, no output) and never
    raises.
    """
    try:
        git_dir = _git_dir(Path(__file__).resolve().parent)
        if git_dir is None:
            return None
        head = _read_text(git_dir / "HEAD")
        if not head:
            return None
        commit = _resolve_ref(git_dir, head[4:].strip()) if head.startswith("ref:") else head
        if commit and re.fullmatch(r"[0-9a-f]{40}([0-9a-f]{24})?", commit):
            return commit
        return None
    except Exception:  # noqa: BLE001 - provenance is optional; it must never break a write
        return None


def hash_file(path: Path, *, sync: bool = False) -> tuple[str, int]:
    """SHA-256 hex digest and size in bytes of ``path``, streamed in chunks.

    Args:
        path: The file to hash.
        sync: Also ``fsync`` the file (used when committing, so a crash cannot leave a manifest
            that describes bytes still in the page cache).
    """
    digest = hashlib.sha256()
    size = 0
    with open(path, "rb") as handle:
        while chunk := handle.read(HASH_CHUNK_BYTES):
            digest.update(chunk)
            size += len(chunk)
        if sync:
            os.fsync(handle.fileno())
    return digest.hexdigest(), size


def check_payload_path(name: str, where: str = "manifest") -> PurePosixPath:
    """Validate a payload path as written in a manifest: relative, POSIX, inside the artifact.

    Raises:
        ArtifactError: for an empty, absolute, backslashed, ``..``-containing or reserved path.
    """
    if not isinstance(name, str) or not name or "\x00" in name:
        raise ArtifactError(f"{where} lists an invalid file name {name!r}")
    path = PurePosixPath(name)
    if path.is_absolute() or "\\" in name or re.match(r"^[A-Za-z]:", name):
        raise ArtifactError(f"{where} lists file '{name}' outside the artifact directory")
    if any(part in ("..", ".", "") for part in name.split("/")):
        raise ArtifactError(f"{where} lists file '{name}' outside the artifact directory")
    if name == MANIFEST_FILE:
        raise ArtifactError(f"{where} lists its own {MANIFEST_FILE} as a payload file")
    return path


def build_manifest(
    *,
    plant: str,
    kind: str,
    version: int,
    config: dict[str, Any],
    seed: int | None,
    parents: list[str],
    metrics: dict[str, Any],
    extra: dict[str, Any],
    files: dict[str, dict[str, Any]],
    hoflon_version: str,
    created_at: str | None = None,
) -> dict[str, Any]:
    """Assemble a manifest dict (schema :data:`MANIFEST_SCHEMA_VERSION`), JSON-clean.

    Raises:
        StoreError: if ``config``, ``metrics`` or ``extra`` hold something JSON cannot.
    """
    return {
        "schema_version": MANIFEST_SCHEMA_VERSION,
        "id": artifact_id(plant, kind, version),
        "kind": kind,
        "plant": plant,
        "version": version,
        "created_at": created_at or utc_now_iso(),
        "hoflon_version": hoflon_version,
        "git_commit": git_commit(),
        "config": to_jsonable(config, "config"),
        "seed": to_jsonable(seed, "seed"),
        "parents": list(parents),
        "metrics": to_jsonable(metrics, "metrics"),
        "extra": to_jsonable(extra, "extra"),
        "files": {name: dict(files[name]) for name in sorted(files)},
    }


def write_manifest(directory: Path, manifest: dict[str, Any]) -> Path:
    """Write ``manifest.json`` into the still-private ``directory`` (replacing an earlier try's).

    The file is strict JSON (no NaN), fsync'ed, and made read-only.
    """
    path = directory / MANIFEST_FILE
    path.unlink(missing_ok=True)
    text = json.dumps(manifest, indent=2, sort_keys=False, allow_nan=False) + "\n"
    with open(path, "x", encoding="utf-8") as handle:
        handle.write(text)
        handle.flush()
        os.fsync(handle.fileno())
    os.chmod(path, 0o444)
    return path


def read_manifest(directory: Path, where: str | None = None) -> dict[str, Any]:
    """Read and check the shape of ``directory/manifest.json``.

    Args:
        directory: The artifact directory.
        where: How to name the artifact in messages (default: the directory path).

    Raises:
        ArtifactError: missing or corrupt JSON, missing fields, wrong types, or a schema version
            newer than :data:`MANIFEST_SCHEMA_VERSION`.
    """
    where = where or str(directory)
    path = directory / MANIFEST_FILE
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ArtifactError(f"artifact {where} has no {MANIFEST_FILE}") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ArtifactError(f"cannot read {MANIFEST_FILE} of {where}: {err}") from None
    try:
        manifest = json.loads(text)
    except json.JSONDecodeError as err:
        raise ArtifactError(
            f"corrupt {MANIFEST_FILE} in {where}: {err.msg} at line {err.lineno}"
        ) from None
    if not isinstance(manifest, dict):
        raise ArtifactError(f"corrupt {MANIFEST_FILE} in {where}: not a JSON object")
    schema = manifest.get("schema_version")
    if not isinstance(schema, int) or isinstance(schema, bool) or schema < 1:
        raise ArtifactError(f"{MANIFEST_FILE} of {where} has an invalid schema_version {schema!r}")
    if schema > MANIFEST_SCHEMA_VERSION:
        raise ArtifactError(
            f"artifact {where} has manifest schema_version {schema}, newer than the "
            f"{MANIFEST_SCHEMA_VERSION} this hoflon supports (upgrade hoflon to read it)"
        )
    for field in _REQUIRED_FIELDS:
        if field not in manifest:
            raise ArtifactError(f"{MANIFEST_FILE} of {where} lacks the field '{field}'")
    version = manifest["version"]
    if not isinstance(version, int) or isinstance(version, bool) or version < 1:
        raise ArtifactError(f"{MANIFEST_FILE} of {where} has an invalid version {version!r}")
    files = manifest["files"]
    if not isinstance(files, dict):
        raise ArtifactError(f"{MANIFEST_FILE} of {where} has 'files' that is not an object")
    for name, entry in files.items():
        check_payload_path(name, f"{MANIFEST_FILE} of {where}")
        if (
            not isinstance(entry, dict)
            or not isinstance(entry.get("sha256"), str)
            or not _SHA256_PATTERN.match(entry["sha256"])
            or not isinstance(entry.get("size"), int)
            or isinstance(entry.get("size"), bool)
            or entry["size"] < 0
        ):
            raise ArtifactError(f"{MANIFEST_FILE} of {where} has a malformed entry for '{name}'")
    for field, kind in (("parents", list), ("metrics", dict), ("extra", dict), ("config", dict)):
        if field in manifest and not isinstance(manifest[field], kind):
            raise ArtifactError(f"{MANIFEST_FILE} of {where} has a malformed '{field}'")
    return manifest


def scan_payload(directory: Path, where: str | None = None) -> list[str]:
    """Every payload file under ``directory`` (recursively, except the top-level manifest).

    Returns sorted relative POSIX paths. Symlinks and special files are refused: an artifact
    holds plain files only, so nothing in it can point outside it.

    Raises:
        ArtifactError: for a symlink (naming whether it escapes the directory) or a special file.
    """
    where = where or str(directory)
    names: list[str] = []
    root_real = os.path.realpath(directory)
    for folder, dirnames, filenames in os.walk(directory, followlinks=False):
        for entry in [*dirnames, *filenames]:
            full = os.path.join(folder, entry)
            rel = PurePosixPath(Path(full).relative_to(directory).as_posix())
            if os.path.islink(full):
                target = os.path.realpath(full)
                escapes = os.path.commonpath([root_real, target]) != root_real
                how = "a symlink escaping the artifact directory" if escapes else "a symlink"
                raise ArtifactError(f"'{rel}' in {where} is {how}; artifacts hold plain files only")
            if entry in filenames:
                if not os.path.isfile(full):
                    raise ArtifactError(f"'{rel}' in {where} is not a regular file")
                if str(rel) != MANIFEST_FILE:
                    names.append(str(rel))
    return sorted(names)


def verify_payload(directory: Path, manifest: dict[str, Any], where: str | None = None) -> None:
    """Check every file of ``directory`` against ``manifest["files"]`` (size, then SHA-256).

    Raises:
        ArtifactError: one line naming the first missing, unexpected, resized or modified file.
    """
    where = where or str(directory)
    listed: dict[str, dict[str, Any]] = manifest["files"]
    for name in listed:
        check_payload_path(name, f"{MANIFEST_FILE} of {where}")
    present = scan_payload(directory, where)
    extra = sorted(set(present) - set(listed))
    if extra:
        raise ArtifactError(f"unexpected file '{extra[0]}' in {where} (not in its manifest)")
    for name in sorted(listed):
        entry = listed[name]
        path = directory / name
        if not path.is_file():
            raise ArtifactError(f"file '{name}' of {where} is missing")
        size = path.stat().st_size
        if size != entry["size"]:
            raise ArtifactError(
                f"file '{name}' of {where} has {size} bytes, manifest says {entry['size']}"
            )
        digest, _ = hash_file(path)
        if digest != entry["sha256"]:
            raise ArtifactError(f"file '{name}' of {where} was modified (sha256 mismatch)")
