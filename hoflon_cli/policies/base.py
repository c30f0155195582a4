"""The policy protocol: a batched policy over N lockstep episodes.

A policy's :attr:`~Policy.features` (a :class:`~hoflon_cli.plants.loops.LoopFeatures` of the
plant) builds each dataset row's error and integrator columns as it acts, so every policy — the
behaviour PI, a constant action, the learned controllers — leaves the same columns behind.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np

from hoflon_cli.plants.loops import LoopFeatures

__all__ = ["Policy"]


@runtime_checkable
class Policy(Protocol):
    """A batched policy over N lockstep episodes.

    ``reset(rngs)`` starts N episodes (drawing any per-episode parameters, e.g. PI gains, from
    each episode's generator in the plant's draw order); ``act(obs)`` maps (n, n_obs) scaled
    measurements to (n, n_act) scaled actions and advances :attr:`features`, which then holds
    that row's errors and integrators.
    """

    name: str
    features: LoopFeatures

    def reset(self, rngs: Sequence[np.random.Generator]) -> None:
        """Start ``len(rngs)`` episodes."""
        ...

    def act(self, observations: np.ndarray) -> np.ndarray:
        """(n, n_act) actions for (n, n_obs) observations."""
        ...

    def params(self) -> list[dict[str, Any]]:
        """Per-episode parameters (e.g. gains), JSON-able, for dataset metadata."""
        ...
