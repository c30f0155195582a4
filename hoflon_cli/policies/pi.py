"""The historical behaviour policy: randomly detuned PI loops in the scaled domain.

The loops, their base gains, their gain bands and their law are the plant's
:class:`~hoflon_cli.plants.definition.PIBehaviour` (docs/method.md §2.3 for the CSTR, §3.3 for
the paper machine). The policy draws its gains in :meth:`PIPolicy.reset`, which the rollout
engine calls after the plant drew its initial state and before the first measurement, as the
draw order requires.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from hoflon_cli.errors import PlantError
from hoflon_cli.plants.definition import PIBehaviour, PlantDefinition
from hoflon_cli.plants.loops import LoopFeatures

__all__ = ["PIPolicy", "AfterBehaviourDraws"]


class PIPolicy:
    """The behaviour PI of a plant over N lockstep episodes.

    Args:
        plant: The plant's definition (its ``behaviour`` and loop rule).
        randomize: Draw per-episode gain multipliers from each episode's generator (the
            historical data); False uses the base gains and draws nothing.

    Attributes:
        gains: (n, n_gains) per-episode gains, laid out as ``behaviour.gain_names``.
        features: The plant's loop features (row k's errors and integrators after ``act``).
    """

    def __init__(self, plant: PlantDefinition, *, randomize: bool = True) -> None:
        if plant.behaviour is None:
            raise PlantError(f"plant '{plant.id}' has no behaviour policy (no simulated history)")
        self.plant = plant
        self.behaviour: PIBehaviour = plant.behaviour
        self.randomize = bool(randomize)
        self.name = "pi" if self.randomize else "pi-base-gains"
        self.features: LoopFeatures = plant.loop_features()
        spec = plant.spec
        self._low, self._high = spec.action_low, spec.action_high
        b = self.behaviour
        if b.draw_order == "interleaved":
            pairs = list(zip(b.kp, b.ki, strict=True))
            self._base = np.array([g for pair in pairs for g in pair])
            bands = [band for pair in zip(b.kp_bands, b.ki_bands, strict=True) for band in pair]
            self._kp, self._ki = slice(0, None, 2), slice(1, None, 2)
        else:
            self._base = np.array(b.kp + b.ki)
            bands = list(b.kp_bands) + list(b.ki_bands)
            self._kp, self._ki = slice(0, len(b.kp)), slice(len(b.kp), None)
        self._band_low, self._band_high = np.array(bands).T
        self._bias = np.array(b.bias, dtype=float)
        self.gains = np.zeros((0, len(self._base)))

    def draw_gains(self, rng: np.random.Generator) -> np.ndarray:
        """One episode's gains: the base gains times uniform multipliers (one draw per gain)."""
        b = self.behaviour
        if b.draw_order == "interleaved":
            return self._base * rng.uniform(self._band_low, self._band_high)
        n = len(b.kp)
        kp = self._base[:n] * rng.uniform(self._band_low[:n], self._band_high[:n])
        ki = self._base[n:] * rng.uniform(self._band_low[n:], self._band_high[n:])
        return np.concatenate([kp, ki])

    def reset(self, rngs: Sequence[np.random.Generator]) -> None:
        """Draw each episode's gains (if randomized) and zero the integrators."""
        if self.randomize:
            self.gains = np.stack([self.draw_gains(rng) for rng in rngs])
        else:
            self.gains = np.tile(self._base, (len(rngs), 1))
        self.features.reset(len(rngs))

    def params(self) -> list[dict[str, Any]]:
        """Per-episode gains as ``{gain name: value}``."""
        names = self.behaviour.gain_names
        return [{n: float(v) for n, v in zip(names, row, strict=True)} for row in self.gains]

    def act(self, observations: np.ndarray) -> np.ndarray:
        """Scaled actions of every loop; advances the integrators with the law's anti-windup."""
        errors = self.features.errors(observations)
        loop = self.features.loop_errors(errors)
        kp, ki = self.gains[:, self._kp], self.gains[:, self._ki]
        if self.behaviour.law == "conditional-integration":
            unclipped = kp * loop + ki * self.features.integral + self._bias
            actions = np.clip(unclipped, self._low, self._high)
            self.features.advance(errors, hold_mask=unclipped != actions)
            return actions
        unclipped = self._bias + kp * loop + ki * self.features.integral
        hold = ((unclipped < self._low) & (loop < 0.0)) | ((unclipped > self._high) & (loop > 0.0))
        self.features.advance(errors, hold_mask=hold)
        return np.clip(self._bias + kp * loop + ki * self.features.integral, self._low, self._high)


class AfterBehaviourDraws:
    """Wraps a policy so every episode first consumes the behaviour PI's gain draws.

    The plant draws its initial state and measurement noise from the episode's generator after
    the policy's ``reset`` (the draw order). With the PI's draws burnt first, a wrapped policy
    run on a dataset run's generator faces exactly that logged episode's noise, which is how a
    shadow-mode prediction is checked in closed loop on the simulator.

    Args:
        policy: The policy to run (any lockstep Policy).
        plant: The plant whose behaviour PI made the data.
    """

    def __init__(self, policy: Any, plant: PlantDefinition) -> None:
        self.policy = policy
        self.name = policy.name
        self._behaviour = PIPolicy(plant)

    @property
    def features(self) -> LoopFeatures:
        """The wrapped policy's loop features."""
        return self.policy.features

    def reset(self, rngs: Sequence[np.random.Generator]) -> None:
        """Burn the behaviour PI's draws from each generator, then reset the wrapped policy."""
        for rng in rngs:
            self._behaviour.draw_gains(rng)
        self.policy.reset(rngs)

    def act(self, observations: np.ndarray) -> np.ndarray:
        """The wrapped policy's actions."""
        return self.policy.act(observations)

    def params(self) -> Any:
        """The wrapped policy's per-episode parameters."""
        return self.policy.params()
