"""Policies: the historical behaviour PIs, a constant policy, and the shared loop features."""

from hoflon_cli.policies.base import (
    LoopFeatures,
    PaperLoopFeatures,
    Policy,
    PolyLoopFeatures,
    bound_hold_mask,
    make_loop_features,
)
from hoflon_cli.policies.constant import ConstantPolicy
from hoflon_cli.policies.pi import PaperPIPolicy, PIPolicy, PolyPIPolicy

__all__ = [
    "ConstantPolicy",
    "LoopFeatures",
    "PIPolicy",
    "PaperLoopFeatures",
    "PaperPIPolicy",
    "Policy",
    "PolyLoopFeatures",
    "PolyPIPolicy",
    "bound_hold_mask",
    "make_loop_features",
]
