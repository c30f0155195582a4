"""Plants: signal specs, simulators, rewards, loop features and one definition per plant."""

from hoflon_cli.plants.base import EpisodeBatch, Plant, PlantSpec, Signal, StepResult
from hoflon_cli.plants.check import check_plant
from hoflon_cli.plants.definition import FailureRule, PIBehaviour, PlantDefinition
from hoflon_cli.plants.loops import LoopFeatures, LoopRule, bound_hold_mask
from hoflon_cli.plants.paper import PAPER, PAPER_SPEC, PaperMachine, PaperParams
from hoflon_cli.plants.poly import POLY, POLY_SPEC, PolyCSTR, PolyParams
from hoflon_cli.plants.registry import REGISTRY, get_plant, plant_names
from hoflon_cli.plants.reward import ProgressProximityReward

__all__ = [
    "EpisodeBatch",
    "FailureRule",
    "LoopFeatures",
    "LoopRule",
    "PAPER",
    "PAPER_SPEC",
    "PIBehaviour",
    "POLY",
    "POLY_SPEC",
    "PaperMachine",
    "PaperParams",
    "Plant",
    "PlantDefinition",
    "PlantSpec",
    "PolyCSTR",
    "PolyParams",
    "ProgressProximityReward",
    "REGISTRY",
    "Signal",
    "StepResult",
    "bound_hold_mask",
    "check_plant",
    "get_plant",
    "plant_names",
]
