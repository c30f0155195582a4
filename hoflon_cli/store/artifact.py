"""What the store hands out: a committed :class:`Artifact` and the results of maintenance.

:class:`Artifact` is a read-only view of one committed artifact directory and its manifest;
:class:`VerifyResult`, :class:`RemoveResult` and :class:`GcResult` report what
:meth:`~hoflon_cli.store.ArtifactStore.verify`, :meth:`~hoflon_cli.store.ArtifactStore.rm` and
:meth:`~hoflon_cli.store.ArtifactStore.gc` found or did. These are plain frozen dataclasses;
they touch no file beyond the path they name.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hoflon_cli.errors import ArtifactError

__all__ = ["Artifact", "VerifyResult", "RemoveResult", "GcResult"]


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
