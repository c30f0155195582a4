"""Plant lookup by short or long name: the built-in plants and plant descriptions.

A plant description (:mod:`hoflon_cli.plants.description`) becomes known to this process with
:func:`register_description`; from then on :func:`get_plant_spec` resolves its name like a
built-in one, and ``hoflon_cli.config`` finds its training/control defaults here. Built-in
names always win and cannot be registered.
"""

from __future__ import annotations

from typing import Any

from hoflon_cli.errors import PlantError
from hoflon_cli.plants.base import Plant, PlantSpec
from hoflon_cli.plants.paper import PAPER_SPEC, PaperMachine
from hoflon_cli.plants.poly import POLY_SPEC, PolyCSTR

__all__ = [
    "PLANT_NAMES",
    "PLANTS",
    "canonical_name",
    "get_plant_spec",
    "make_plant",
    "register_description",
    "described_plant",
    "described_defaults",
]

PLANTS: dict[str, tuple[PlantSpec, type[PolyCSTR] | type[PaperMachine]]] = {
    "poly": (POLY_SPEC, PolyCSTR),
    "paper": (PAPER_SPEC, PaperMachine),
}
"""Short name -> (spec, plant class)."""

PLANT_NAMES: tuple[str, ...] = tuple(PLANTS)
"""Short names of the registered plants."""

_ALIASES = {spec.id: short for short, (spec, _) in PLANTS.items()}

_NO_SIMULATOR = (
    "plant '{name}' is known through its logs only: it has no simulator "
    "(replay its logs with 'hoflon shadow')"
)
_DESCRIBED: dict[str, Any] = {}
"""Plant descriptions known to this process: plant id -> (description, spec)."""


def register_description(description: Any) -> PlantSpec:
    """Make a :class:`~hoflon_cli.plants.description.PlantDescription` known by its name.

    Re-registering a name replaces the earlier description. Returns its spec.
    """
    spec = description.spec()
    _DESCRIBED[spec.id] = (description, spec)
    return spec


def described_plant(name: str | PlantSpec) -> Any:
    """The registered description of ``name`` (a plant id or spec), or None."""
    key = name.id if isinstance(name, PlantSpec) else str(name).strip()
    entry = _DESCRIBED.get(key)
    return None if entry is None else entry[0]


def described_defaults(name: str) -> dict[str, Any] | None:
    """The configuration tables of a registered description (None if ``name`` is not one)."""
    description = described_plant(name)
    return None if description is None else description.config_tables()


def canonical_name(name: str) -> str:
    """The short name ("poly"/"paper") for a short or long plant name; PlantError otherwise."""
    key = str(name).strip().lower()
    key = _ALIASES.get(key, key)
    if key not in PLANTS:
        if str(name).strip() in _DESCRIBED:  # what needs a built-in plant cannot use it
            raise PlantError(_NO_SIMULATOR.format(name=str(name).strip()))
        raise PlantError(f"unknown plant '{name}' (known: {', '.join(PLANT_NAMES)})")
    return key


def get_plant_spec(name: str | PlantSpec) -> PlantSpec:
    """The :class:`PlantSpec` of ``name`` (short or long id)."""
    if isinstance(name, PlantSpec):
        return name
    try:
        return PLANTS[canonical_name(name)][0]
    except PlantError:
        entry = _DESCRIBED.get(str(name).strip())
        if entry is None:
            raise
        return entry[1]


def make_plant(name: str | PlantSpec, *, n_steps: int | None = None, **params: Any) -> Plant:
    """A fresh plant instance; ``params`` override fields of its params dataclass.

    Unknown parameter names raise a one-line PlantError; so does a described plant (it is known
    through its logs only and has no simulator).
    """
    if described_plant(name) is not None:
        plant_id = name.id if isinstance(name, PlantSpec) else name
        raise PlantError(_NO_SIMULATOR.format(name=plant_id))
    short = canonical_name(name.short if isinstance(name, PlantSpec) else name)
    cls = PLANTS[short][1]
    return cls.from_dict(params, n_steps=n_steps)
