"""The registry of plant definitions: built-in plants by id, short name or alias.

The built-in plants are registered when this module is imported. A plant described by a file
(``hoflon import-data``) is not registered here: the jobs layer resolves a ``--plant`` value to
a :class:`~hoflon_cli.plants.definition.PlantDefinition` and hands that object down. A test or
an extension can register its own definition (:meth:`PlantRegistry.register`).
"""

from __future__ import annotations

from collections.abc import Iterator

from hoflon_cli.errors import PlantError
from hoflon_cli.plants.definition import PlantDefinition

__all__ = ["PlantRegistry", "REGISTRY", "get_plant", "plant_names"]


class PlantRegistry:
    """Plant definitions by every name that selects them (id, short name, aliases)."""

    def __init__(self) -> None:
        self._plants: dict[str, PlantDefinition] = {}
        self._names: dict[str, str] = {}

    def register(self, definition: PlantDefinition) -> PlantDefinition:
        """Add a definition; a name already taken by another plant is a PlantError."""
        for name in definition.names:
            owner = self._names.get(name.lower())
            if owner is not None and owner != definition.id:
                raise PlantError(f"plant name '{name}' is already taken by plant {owner}")
        self._plants[definition.id] = definition
        for name in definition.names:
            self._names[name.lower()] = definition.id
        return definition

    def unregister(self, plant_id: str) -> None:
        """Remove a definition (tests and extensions); unknown ids are ignored."""
        definition = self._plants.pop(plant_id, None)
        if definition is not None:
            for name in definition.names:
                self._names.pop(name.lower(), None)

    def find(self, name: str) -> PlantDefinition | None:
        """The definition ``name`` selects, or None."""
        plant_id = self._names.get(str(name).strip().lower())
        return None if plant_id is None else self._plants[plant_id]

    def get(self, name: str | PlantDefinition) -> PlantDefinition:
        """The definition ``name`` selects; PlantError naming the known plants otherwise."""
        if isinstance(name, PlantDefinition):
            return name
        found = self.find(name)
        if found is None:
            raise PlantError(f"unknown plant '{name}' (known: {', '.join(self.short_names())})")
        return found

    def short_names(self) -> tuple[str, ...]:
        """The short names of the registered plants, in registration order."""
        return tuple(d.short for d in self._plants.values())

    def __iter__(self) -> Iterator[PlantDefinition]:
        return iter(list(self._plants.values()))

    def __contains__(self, name: object) -> bool:
        return isinstance(name, str) and self.find(name) is not None


def _builtin() -> PlantRegistry:
    from hoflon_cli.plants.paper import PAPER
    from hoflon_cli.plants.poly import POLY

    registry = PlantRegistry()
    registry.register(POLY)
    registry.register(PAPER)
    return registry


REGISTRY = _builtin()
"""The process's plant registry: the built-in plants (and whatever a caller registers)."""


def get_plant(name: str | PlantDefinition) -> PlantDefinition:
    """The registered definition of ``name`` (id, short name or alias)."""
    return REGISTRY.get(name)


def plant_names() -> tuple[str, ...]:
    """Short names of the registered plants."""
    return REGISTRY.short_names()
