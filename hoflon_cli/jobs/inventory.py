"""What the store holds, for ``hoflon store``: listings with tags, and one artifact described.

Plant names are resolved here (``poly`` -> ``polymerization-cstr``), so the store itself only
ever sees plant ids.
"""

from __future__ import annotations

from typing import Any

from hoflon_cli.jobs.plants import canonical_ref, plant_id
from hoflon_cli.store import ArtifactStore

__all__ = ["scope", "listing", "describe"]


def scope(plant: str | None, ref: str | None = None) -> tuple[str | None, str | None]:
    """A ``--plant`` value and a reference with plant names resolved to ids."""
    return (plant_id(plant) if plant else None, canonical_ref(ref) if ref is not None else None)


def listing(store: ArtifactStore, plant: str | None, kind: str | None) -> list[dict[str, Any]]:
    """One row per artifact (its summary) with its tags; ``latest`` marks the newest version."""
    plant, _ = scope(plant)
    artifacts = store.list(kind=kind, plant=plant)
    latest: dict[tuple[str, str], int] = {}
    tags: dict[tuple[str, str], dict[str, int]] = {}
    for art in artifacts:
        key = (art.plant, art.kind)
        latest[key] = max(latest.get(key, 0), art.version)
        if key not in tags:
            tags[key] = store.tags(art.kind, art.plant)
    rows = []
    for art in artifacts:
        key = (art.plant, art.kind)
        named = [n for n, v in tags[key].items() if v == art.version]
        rows.append(
            {**art.summary(), "tags": (["latest"] if latest[key] == art.version else []) + named}
        )
    return rows


def describe(store: ArtifactStore, ref: str, plant: str | None, kind: str | None) -> dict[str, Any]:
    """One artifact: where it is, whether its hashes check out, its tags, children, manifest."""
    plant, resolved = scope(plant, ref)
    art = store.resolve(str(resolved), kind=kind, plant=plant, verify=False)
    check = store.verify(art.id)[0]
    return {
        "id": art.id,
        "path": str(art.path),
        "verified": check.ok,
        "problem": check.problem,
        "tags": store.tags_of(art),
        "children": store.children(art),
        "manifest": art.manifest,
        "artifact": art,
    }
