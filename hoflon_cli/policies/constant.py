"""A policy that applies the same action at every step (open-loop tests, ``simulate``)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from hoflon_cli.errors import PlantError
from hoflon_cli.plants.definition import PlantDefinition

__all__ = ["ConstantPolicy"]


class ConstantPolicy:
    """Apply ``action`` (scaled) at every step of every episode; draws nothing.

    The loop features still build the dataset's error and integrator columns; an integrator is
    held as the plant's rule says for a learned controller (while its action sits on a bound).
    """

    name = "constant"

    def __init__(self, plant: PlantDefinition, action: Sequence[float]) -> None:
        self.spec = plant.spec
        a = np.asarray(action, dtype=float)
        if a.shape != (self.spec.n_actions,):
            raise PlantError(
                f"plant {self.spec.short} needs {self.spec.n_actions} action values "
                f"({', '.join(self.spec.action_names)}), got {a.size}"
            )
        low, high = self.spec.action_low, self.spec.action_high
        bad = np.flatnonzero((a < low) | (a > high) | ~np.isfinite(a))
        if bad.size:
            j = int(bad[0])
            raise PlantError(
                f"action {self.spec.action_names[j]}={a[j]:g} is outside [{low[j]:g}, {high[j]:g}]"
            )
        self.action = a
        self.features = plant.loop_features()

    def reset(self, rngs: Sequence[np.random.Generator]) -> None:
        """Zero the integrators of ``len(rngs)`` episodes."""
        self.features.reset(len(rngs))

    def act(self, observations: np.ndarray) -> np.ndarray:
        """The constant action for every episode."""
        errors = self.features.errors(observations)
        actions = np.tile(self.action, (errors.shape[0], 1))
        self.features.advance(errors, hold_mask=self.features.hold_mask(actions))
        return actions

    def params(self) -> list[dict[str, Any]]:
        """The action, once per episode."""
        names = self.spec.action_names
        return [dict(zip(names, map(float, self.action), strict=True))] * self.features.n
