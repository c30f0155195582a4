"""Benchmark plants: the polymerization CSTR start-up and the paper-machine grade change."""

from hoflon_cli.plants.base import EpisodeBatch, Plant, PlantSpec, Signal, StepResult
from hoflon_cli.plants.paper import PAPER_SPEC, PaperMachine, PaperParams
from hoflon_cli.plants.poly import POLY_SPEC, PolyCSTR, PolyParams
from hoflon_cli.plants.registry import PLANT_NAMES, get_plant_spec, make_plant

__all__ = [
    "EpisodeBatch",
    "PAPER_SPEC",
    "PLANT_NAMES",
    "POLY_SPEC",
    "PaperMachine",
    "PaperParams",
    "Plant",
    "PlantSpec",
    "PolyCSTR",
    "PolyParams",
    "Signal",
    "StepResult",
    "get_plant_spec",
    "make_plant",
]
