"""The IQL baseline as a lockstep Policy (docs/method.md §5.3): a = clip(π(s_k)).

The state features s_k (the critic features without the actions) are built by the plant's
LoopFeatures exactly as dataset row k defines them, with the integrators advanced by e_k; an
integrator is then held (not advanced) when its action sits on a bound, as for HOFLON. The
policy sees the unheld integrators because it must act before its action is known.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from hoflon_cli.control.features import FeatureLayout
from hoflon_cli.errors import PlantError

if TYPE_CHECKING:
    from hoflon_cli.plants.definition import PlantDefinition

__all__ = ["IQLController", "ActionModel"]


class ActionModel(Protocol):
    """What the wrapper needs from an IQL policy model."""

    state_features: tuple[str, ...]

    def predict_actions(self, states: np.ndarray) -> np.ndarray: ...


class IQLController:
    """IQL policy over N lockstep episodes (``reset(rngs)``, ``act(obs)``).

    Args:
        plant: The plant's definition.
        model: A fitted IQL policy model (``predict_actions(states)`` on its
            ``state_features``; default features ``spec.state_features``).

    Attributes:
        features: After ``act`` at step k it holds row k's errors and integrators.
        step_log: One dict of (n,) arrays per step (``solve_ms``: amortised prediction time).
    """

    name = "iql"

    def __init__(self, plant: PlantDefinition, model: ActionModel) -> None:
        spec = plant.spec
        if len(spec.integrators) != spec.n_actions:
            raise PlantError(f"plant {spec.short}: the IQL wrapper needs one integrator per action")
        self.spec = spec
        self.model = model
        names = getattr(model, "state_features", None) or spec.state_features
        self.layout = FeatureLayout(spec, names, "IQL policy")
        self.features = plant.loop_features()
        self.low, self.high = spec.action_low, spec.action_high
        self._n: int | None = None
        self.step_log: list[dict[str, np.ndarray]] = []

    def reset(self, rngs: Sequence[np.random.Generator]) -> None:
        """Start len(rngs) new episodes (draws nothing)."""
        self._n = len(rngs)
        self.features.reset(self._n)
        self.step_log = []

    def params(self) -> list[dict[str, Any]]:
        """Per-episode parameters for metadata (none)."""
        return [{} for _ in range(self._n or 0)]

    def act(self, observations: np.ndarray) -> np.ndarray:
        """a_k = clip(π(y_k, e_k, I_k)) for every episode; then hold/advance the integrators."""
        if self._n is None:
            raise PlantError("IQLController.act() called before reset()")
        observations = np.asarray(observations, dtype=np.float64)
        errors = np.asarray(self.features.errors(observations), dtype=np.float64)
        states = self.layout.base(observations, errors, self.features.preview(errors)).rows
        started = time.perf_counter()
        raw = np.asarray(self.model.predict_actions(states), dtype=np.float64)
        seconds = time.perf_counter() - started
        actions = np.clip(raw.reshape(len(errors), self.spec.n_actions), self.low, self.high)
        self.features.advance(errors, self.features.hold_mask(actions))
        self.step_log.append({"solve_ms": np.full(len(errors), 1e3 * seconds / len(errors))})
        return actions
