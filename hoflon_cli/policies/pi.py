"""The historical behaviour policies: randomly detuned PI loops in the scaled domain.

* CSTR (SPEC 2.3): ``u_I = clip(Kp_P err_P + Ki_P int_P, 0, 1)``,
  ``u_Tc = clip(Kp_T err_T + Ki_T int_T + 0.535, 0, 1)``; integrals in error*s; conditional
  anti-windup: ``int += err * 1800`` only if the unclipped output equals the clipped one.
  Per-episode gains: base gains times ``rng.uniform(0.3, 1.0, 4)`` for (Kp_P, Ki_P, Kp_T, Ki_T).
* Paper machine (SPEC 3.3): ``u_unsat = u_nom + Kp e_loop + Ki int`` (int before update);
  loop i integrates unless ``(u_unsat_i < -1 and e_loop_i < 0) or (u_unsat_i > 1 and
  e_loop_i > 0)``; then ``u = clip(u_nom + Kp e_loop + Ki int, -1, 1)`` with the updated int.
  Per-episode multipliers: 4 Kp draws then 4 Ki draws, each uniform in its band.

Both policies draw their gains in :meth:`reset`, which the rollout engine calls after the plant
drew its initial state and before the first measurement, as the SPEC's draw order requires.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from hoflon_cli.plants.base import PlantSpec
from hoflon_cli.plants.paper import U_NOMINAL_SCALED
from hoflon_cli.plants.registry import canonical_name
from hoflon_cli.policies.base import LoopFeatures, PaperLoopFeatures, PolyLoopFeatures

__all__ = [
    "PIPolicy",
    "AfterBehaviourDraws",
    "PolyPIPolicy",
    "PaperPIPolicy",
    "POLY_BASE_GAINS",
    "POLY_GAIN_BAND",
    "POLY_TC_BIAS",
    "PAPER_BASE_KP",
    "PAPER_BASE_KI",
    "PAPER_KP_BANDS",
    "PAPER_KI_BANDS",
]

POLY_BASE_GAINS = (2.08, 1.6e-4, 0.024, 7.6e-5)
"""Base (Kp_P, Ki_P, Kp_T, Ki_T) of the CSTR loops (the authors' code; the paper prints half)."""
POLY_GAIN_BAND = (0.3, 1.0)
"""Uniform band of each CSTR gain multiplier."""
POLY_TC_BIAS = 0.535
"""Bias of the coolant loop's output (scaled u_Tc)."""

PAPER_BASE_KP = (1.5, 0.1, 0.05, 0.1)
"""Base proportional gains of loops U1..U4."""
PAPER_BASE_KI = (0.25, 0.05, 0.05, 0.01)
"""Base integral gains (per step) of loops U1..U4."""
PAPER_KP_BANDS = ((0.3, 0.8), (0.5, 0.8), (0.7, 1.3), (0.9, 1.1))
"""Uniform bands of the Kp multipliers."""
PAPER_KI_BANDS = ((0.08, 0.3), (0.1, 0.8), (0.9, 1.4), (1.0, 1.1))
"""Uniform bands of the Ki multipliers."""


class PIPolicy:
    """Base of the behaviour PIs; use :meth:`for_plant` to get the right one.

    Args:
        randomize: draw per-episode gain multipliers from each episode's generator (the
            historical data); False uses the base gains and draws nothing.
    """

    name = "pi"
    features: LoopFeatures
    gain_names: tuple[str, ...] = ()

    def __init__(self, *, randomize: bool = True) -> None:
        self.randomize = bool(randomize)
        self.name = "pi" if self.randomize else "pi-base-gains"
        self.gains = np.zeros((0, len(self.gain_names)))

    @staticmethod
    def for_plant(plant: str | PlantSpec, *, randomize: bool = True) -> PIPolicy:
        """The behaviour PI of ``plant`` ("poly"/"paper" or a spec)."""
        short = canonical_name(plant.short if isinstance(plant, PlantSpec) else plant)
        cls = PolyPIPolicy if short == "poly" else PaperPIPolicy
        return cls(randomize=randomize)

    def _draw_gains(self, rng: np.random.Generator) -> np.ndarray:
        raise NotImplementedError

    def _base_gains(self) -> np.ndarray:
        raise NotImplementedError

    def reset(self, rngs: Sequence[np.random.Generator]) -> None:
        """Draw each episode's gains (if randomized) and zero the integrators."""
        if self.randomize:
            self.gains = np.stack([self._draw_gains(rng) for rng in rngs])
        else:
            self.gains = np.tile(self._base_gains(), (len(rngs), 1))
        self.features.reset(len(rngs))

    def params(self) -> list[dict[str, Any]]:
        """Per-episode gains as ``{gain name: value}``."""
        return [
            {name: float(v) for name, v in zip(self.gain_names, row, strict=True)}
            for row in self.gains
        ]

    def act(self, observations: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError


class AfterBehaviourDraws:
    """Wraps a policy so every episode first consumes the behaviour PI's gain draws.

    The plant draws its initial state and measurement noise from the episode's generator after
    the policy's ``reset`` (SPEC 2.3 draw order). With the PI's draws burnt first, a wrapped
    policy run on a dataset run's generator faces exactly that logged episode's noise, which is
    how a shadow-mode prediction is checked in closed loop on the simulator.

    Args:
        policy: The policy to run (any lockstep Policy).
        plant: The plant whose behaviour PI made the data.
    """

    def __init__(self, policy: Any, plant: str | PlantSpec) -> None:
        self.policy = policy
        self.name = policy.name
        self._behaviour = PIPolicy.for_plant(plant)

    @property
    def features(self) -> LoopFeatures:
        """The wrapped policy's loop features."""
        return self.policy.features

    def reset(self, rngs: Sequence[np.random.Generator]) -> None:
        """Burn the behaviour PI's draws from each generator, then reset the wrapped policy."""
        for rng in rngs:
            self._behaviour._draw_gains(rng)
        self.policy.reset(rngs)

    def act(self, observations: np.ndarray) -> np.ndarray:
        """The wrapped policy's actions."""
        return self.policy.act(observations)

    def params(self) -> Any:
        """The wrapped policy's per-episode parameters."""
        return self.policy.params()


class PolyPIPolicy(PIPolicy):
    """The CSTR's two PI loops (module docstring). ``gains`` columns: Kp_P, Ki_P, Kp_T, Ki_T."""

    gain_names = ("Kp_P", "Ki_P", "Kp_T", "Ki_T")

    def __init__(self, *, randomize: bool = True) -> None:
        super().__init__(randomize=randomize)
        self.features = PolyLoopFeatures()
        self._bias = np.array([0.0, POLY_TC_BIAS])

    def _base_gains(self) -> np.ndarray:
        return np.array(POLY_BASE_GAINS)

    def _draw_gains(self, rng: np.random.Generator) -> np.ndarray:
        return np.array(POLY_BASE_GAINS) * rng.uniform(POLY_GAIN_BAND[0], POLY_GAIN_BAND[1], 4)

    def act(self, observations: np.ndarray) -> np.ndarray:
        """Scaled [u_I, u_Tc]; advances the integrators with conditional anti-windup."""
        errors = self.features.errors(observations)
        kp, ki = self.gains[:, [0, 2]], self.gains[:, [1, 3]]
        unclipped = kp * errors + ki * self.features.integral + self._bias
        actions = np.clip(unclipped, 0.0, 1.0)
        self.features.advance(errors, hold_mask=unclipped != actions)
        return actions


class PaperPIPolicy(PIPolicy):
    """The paper machine's four PI loops (module docstring). ``gains``: Kp1..4 then Ki1..4."""

    gain_names = ("Kp1", "Kp2", "Kp3", "Kp4", "Ki1", "Ki2", "Ki3", "Ki4")

    def __init__(self, *, randomize: bool = True) -> None:
        super().__init__(randomize=randomize)
        self.features = PaperLoopFeatures()
        self._u_nominal = np.array(U_NOMINAL_SCALED)

    def _base_gains(self) -> np.ndarray:
        return np.array(PAPER_BASE_KP + PAPER_BASE_KI)

    def _draw_gains(self, rng: np.random.Generator) -> np.ndarray:
        kp_lo, kp_hi = np.array(PAPER_KP_BANDS).T
        ki_lo, ki_hi = np.array(PAPER_KI_BANDS).T
        kp = np.array(PAPER_BASE_KP) * rng.uniform(kp_lo, kp_hi)  # 4 draws, band order
        ki = np.array(PAPER_BASE_KI) * rng.uniform(ki_lo, ki_hi)  # then 4 more
        return np.concatenate([kp, ki])

    def act(self, observations: np.ndarray) -> np.ndarray:
        """Scaled [U1..U4]; anti-windup on the unclipped output with the old integrals."""
        errors = self.features.errors(observations)
        loop = self.features.loop_errors(errors)
        kp, ki = self.gains[:, :4], self.gains[:, 4:]
        unclipped = self._u_nominal + kp * loop + ki * self.features.integral
        hold = ((unclipped < -1.0) & (loop < 0.0)) | ((unclipped > 1.0) & (loop > 0.0))
        self.features.advance(errors, hold_mask=hold)
        return np.clip(self._u_nominal + kp * loop + ki * self.features.integral, -1.0, 1.0)
