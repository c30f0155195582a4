"""Which plant a ``--plant`` value names: a built-in plant, a description file, an imported plant.

This is where plant names meet the store. A built-in plant is found in the registry by its id,
short name or alias; a path to a description ``.toml`` is read; any other name is looked up in
the store as a plant imported with ``hoflon import-data`` (its newest dataset keeps the
description it was imported by). Whatever the route, the caller gets one
:class:`~hoflon_cli.plants.definition.PlantDefinition` and hands it down; nothing is registered
as a side effect.
"""

from __future__ import annotations

from pathlib import Path

from hoflon_cli.errors import PlantError, StoreError
from hoflon_cli.plants.definition import PlantDefinition
from hoflon_cli.plants.description import (
    PlantDescription,
    description_from_manifest,
    load_description,
)
from hoflon_cli.plants.registry import REGISTRY

__all__ = ["resolve_plant", "resolve_description", "plant_id", "canonical_ref"]


def _stored_description(name: str, store_root: Path | None) -> PlantDescription | None:
    """The description saved with the newest dataset of plant ``name`` in the store, if any."""
    if store_root is None or not Path(store_root).is_dir():
        return None
    from hoflon_cli.store import ArtifactStore

    try:
        store = ArtifactStore(store_root, create=False)
        newest = store.latest("dataset", name, verify=False)
    except StoreError:  # not a well-formed plant id, or no such plant: not an imported plant
        return None
    if newest is None:
        return None
    return description_from_manifest(newest.extra, newest.id)


def resolve_description(name: str | Path, store_root: Path | None) -> PlantDescription | None:
    """The description a ``--plant``/``--plant-spec`` value names; None for a built-in plant.

    Raises:
        PlantError: Neither a built-in plant, a description file nor an imported plant.
    """
    text = str(name).strip()
    if text in REGISTRY:
        return None
    path = Path(text)
    if text.endswith(".toml") or path.is_file():
        if not path.is_file():
            raise PlantError(f"plant description '{text}' does not exist")
        return load_description(path)
    description = _stored_description(text, store_root)
    if description is None:
        raise PlantError(
            f"unknown plant '{text}' (known: {', '.join(REGISTRY.short_names())}, a plant "
            "description .toml, or a plant imported with 'hoflon import-data')"
        )
    return description


def resolve_plant(name: str | Path, store_root: Path | None = None) -> PlantDefinition:
    """The definition of the plant a ``--plant`` value names (module docstring).

    Raises:
        PlantError: An unknown plant (the message lists what ``--plant`` accepts).
    """
    description = resolve_description(name, store_root)
    if description is None:
        return REGISTRY.get(str(name).strip())
    return description.definition()


def plant_id(name: str) -> str:
    """The plant id of a registered name (``poly`` -> ``polymerization-cstr``); else ``name``."""
    found = REGISTRY.find(name)
    return found.id if found is not None else str(name).strip()


def canonical_ref(ref: str) -> str:
    """An artifact reference with its plant part as an id (``poly/critic/v3`` -> full id)."""
    parts = str(ref).strip().split("/")
    if len(parts) == 3:
        return "/".join([plant_id(parts[0]), parts[1], parts[2]])
    return str(ref).strip()
