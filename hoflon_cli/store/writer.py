"""Writing one artifact: the :class:`ArtifactWriter` context manager.

:meth:`ArtifactStore.create <hoflon_cli.store.ArtifactStore.create>` checks the arguments and
returns a writer; entering it makes a private temporary directory in the store, and a clean
exit hands that directory to the store's commit (hash, manifest, lock, claim a version, rename).
Any exception, inside the block or during the commit, discards the directory and leaves the
store unchanged.
"""

from __future__ import annotations

from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any

from hoflon_cli.errors import StoreError
from hoflon_cli.store.artifact import Artifact

if TYPE_CHECKING:
    from hoflon_cli.store.store import ArtifactStore

__all__ = ["ArtifactWriter"]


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
