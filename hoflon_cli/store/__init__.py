"""The versioned artifact store: immutable, hashed, lineage-tracked artifacts per plant and kind.

Example::

    from hoflon_cli.store import ArtifactStore

    store = ArtifactStore("artifacts")
    with store.create("critic", "polymerization-cstr", config=cfg, seed=0,
                      parents=["polymerization-cstr/dataset/v1"]) as writer:
        model.save(writer.path)
        writer.metrics["rmse"] = 0.12
    critic = store.resolve("latest", kind="critic", plant="polymerization-cstr")  # verified

The store is plant-agnostic: a plant is any kebab-case id (:func:`check_plant_id`); mapping a
short name such as ``poly`` to its id is the caller's business.

Modules: :mod:`~hoflon_cli.store.store` (the store: committing, reading, tags),
:mod:`~hoflon_cli.store.writer` (the writer of one artifact),
:mod:`~hoflon_cli.store.maintenance` (rm, gc, verify), :mod:`~hoflon_cli.store.artifact` (the
Artifact and result dataclasses), :mod:`~hoflon_cli.store.manifest` (manifest and hashes),
:mod:`~hoflon_cli.store.refs` (name checks), :mod:`~hoflon_cli.store.layout` (names on disk),
:mod:`~hoflon_cli.store.files` (atomic writes and other filesystem helpers),
:mod:`~hoflon_cli.store.sessions` (artifacts written over time: staged chunk by chunk, then
committed; what a killed writer left is finalised by the next run).
"""

from hoflon_cli.store.artifact import Artifact, GcResult, RemoveResult, VerifyResult
from hoflon_cli.store.maintenance import DEFAULT_GC_MAX_AGE_SECONDS
from hoflon_cli.store.manifest import (
    KINDS,
    MANIFEST_FILE,
    MANIFEST_SCHEMA_VERSION,
    artifact_id,
    parse_artifact_id,
)
from hoflon_cli.store.refs import check_kind, check_plant_id, check_tag_name
from hoflon_cli.store.sessions import StagedArtifact, abandoned, stage
from hoflon_cli.store.store import ArtifactStore
from hoflon_cli.store.writer import ArtifactWriter

__all__ = [
    "KINDS",
    "MANIFEST_FILE",
    "MANIFEST_SCHEMA_VERSION",
    "DEFAULT_GC_MAX_AGE_SECONDS",
    "Artifact",
    "ArtifactStore",
    "ArtifactWriter",
    "GcResult",
    "RemoveResult",
    "VerifyResult",
    "artifact_id",
    "parse_artifact_id",
    "check_plant_id",
    "check_kind",
    "check_tag_name",
    "StagedArtifact",
    "stage",
    "abandoned",
]
