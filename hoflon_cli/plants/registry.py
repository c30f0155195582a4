"""Plant lookup by short or long name."""

from __future__ import annotations

from typing import Any

from hoflon_cli.errors import PlantError
from hoflon_cli.plants.base import Plant, PlantSpec
from hoflon_cli.plants.paper import PAPER_SPEC, PaperMachine
from hoflon_cli.plants.poly import POLY_SPEC, PolyCSTR

__all__ = ["PLANT_NAMES", "PLANTS", "canonical_name", "get_plant_spec", "make_plant"]

PLANTS: dict[str, tuple[PlantSpec, type[PolyCSTR] | type[PaperMachine]]] = {
    "poly": (POLY_SPEC, PolyCSTR),
    "paper": (PAPER_SPEC, PaperMachine),
}
"""Short name -> (spec, plant class)."""

PLANT_NAMES: tuple[str, ...] = tuple(PLANTS)
"""Short names of the registered plants."""

_ALIASES = {spec.id: short for short, (spec, _) in PLANTS.items()}


def canonical_name(name: str) -> str:
    """The short name ("poly"/"paper") for a short or long plant name; PlantError otherwise."""
    key = str(name).strip().lower()
    key = _ALIASES.get(key, key)
    if key not in PLANTS:
        raise PlantError(f"unknown plant '{name}' (known: {', '.join(PLANT_NAMES)})")
    return key


def get_plant_spec(name: str | PlantSpec) -> PlantSpec:
    """The :class:`PlantSpec` of ``name`` (short or long id)."""
    if isinstance(name, PlantSpec):
        return name
    return PLANTS[canonical_name(name)][0]


def make_plant(name: str | PlantSpec, *, n_steps: int | None = None, **params: Any) -> Plant:
    """A fresh plant instance; ``params`` override fields of its params dataclass.

    Unknown parameter names raise a one-line PlantError.
    """
    short = canonical_name(name.short if isinstance(name, PlantSpec) else name)
    cls = PLANTS[short][1]
    return cls.from_dict(params, n_steps=n_steps)
