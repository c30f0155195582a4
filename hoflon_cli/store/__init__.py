"""The versioned artifact store: immutable, hashed, lineage-tracked artifacts per plant and kind.

Example::

    from hoflon_cli.store import ArtifactStore

    store = ArtifactStore("artifacts")
    with store.create("critic", "polymerization-cstr", config=cfg, seed=0,
                      parents=["polymerization-cstr/dataset/v1"]) as writer:
        model.save(writer.path)
        writer.metrics["rmse"] = 0.12
    critic = store.resolve("latest", kind="critic", plant="poly")  # hashes verified
"""

from hoflon_cli.store.manifest import (
    KINDS,
    MANIFEST_FILE,
    MANIFEST_SCHEMA_VERSION,
    artifact_id,
    parse_artifact_id,
)
from hoflon_cli.store.store import (
    DEFAULT_GC_MAX_AGE_SECONDS,
    Artifact,
    ArtifactStore,
    ArtifactWriter,
    GcResult,
    RemoveResult,
    VerifyResult,
    canonical_plant,
    check_kind,
    check_tag_name,
)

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
    "canonical_plant",
    "check_kind",
    "check_tag_name",
]
