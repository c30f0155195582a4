"""Opening the store and committing a job's artifact: checked before the work, written after.

Every artifact-producing job follows one sequence, written here once:

1. before any work: the tag name is well formed, the kind's tags file is readable (a corrupt
   one fails now, not after the commit) and the store is writable for the kind;
2. the work;
3. the artifact is written atomically (``store.create``), then tagged; a failed tag says the
   artifact itself was stored.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager
from pathlib import Path
from typing import Any

from hoflon_cli.errors import StoreError
from hoflon_cli.store import Artifact, ArtifactStore, ArtifactWriter, check_tag_name

__all__ = ["open_store", "Commit", "Progress", "ProgressFactory", "no_progress"]

Progress = Callable[..., None]
"""``advance(n=1, **fields)``: called as work proceeds."""
ProgressFactory = Callable[[str, "int | None"], AbstractContextManager[Progress]]
"""``progress(description, total)`` opens a progress display and yields its ``advance``."""


@contextmanager
def _silent(description: str, total: int | None) -> Iterator[Progress]:
    yield lambda n=1, **fields: None


def no_progress(description: str, total: int | None) -> AbstractContextManager[Progress]:
    """A progress factory that shows nothing (library use, tests)."""
    return _silent(description, total)


def open_store(root: str | Path, *, create: bool = True) -> ArtifactStore:
    """The artifact store at ``root``."""
    return ArtifactStore(root, create=create)


def _one_line(err: BaseException) -> str:
    text = str(err).strip().splitlines()
    return text[0] if text else type(err).__name__


class Commit:
    """The artifact a job will write, checked now and committed by :meth:`write`.

    Args:
        store: The artifact store.
        kind: The artifact kind.
        plant: The plant id.
        tag: A tag to give the new artifact, or None.

    Raises:
        StoreError: A malformed tag, an unreadable tags file, or a store that is not writable.
    """

    def __init__(self, store: ArtifactStore, kind: str, plant: str, tag: str | None = None) -> None:
        if tag is not None:
            check_tag_name(tag)
            store.tags(kind, plant)  # a corrupt tags file fails now, not after the commit
        store.check_writable(kind, plant)  # before the work, not after it
        self.store, self.kind, self.plant, self.tag = store, kind, plant, tag

    def write(
        self,
        fill: Callable[[ArtifactWriter], None],
        *,
        config: dict[str, Any],
        seed: int | None,
        parents: list[str],
    ) -> Artifact:
        """Write the artifact with ``fill(writer)`` (payload, metrics, extra), then tag it."""
        with self.store.create(
            kind=self.kind, plant=self.plant, config=config, seed=seed, parents=parents
        ) as writer:
            fill(writer)
        artifact = writer.artifact
        if self.tag is not None:
            try:
                self.store.tag(artifact.id, self.tag)
            except (OSError, StoreError) as err:
                reason = getattr(err, "strerror", None) or _one_line(err)
                raise StoreError(
                    f"stored {artifact.id}, but could not tag it '{self.tag}': {reason}"
                ) from None
        return artifact
