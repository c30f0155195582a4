"""The policy protocol and the loop features every controller shares.

:class:`LoopFeatures` builds a dataset row's error and integrator columns (SPEC 2.3/2.5 for the
CSTR, 3.3/3.5 for the paper machine) for N episodes at once. It is the one place that defines
them: the behaviour PI, the dataset generator and the learned controllers all use it, so a
controller replaying the PI's actions reproduces the dataset's columns exactly.

Integrator i always belongs to action i. Who decides when an integrator is held (anti-windup)
is the caller's business: the PI passes its own rule, a learned controller passes "the chosen
action sits on a bound" (:func:`bound_hold_mask`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np

from hoflon_cli.errors import PlantError
from hoflon_cli.plants.base import PlantSpec
from hoflon_cli.plants.registry import canonical_name, get_plant_spec

__all__ = [
    "Policy",
    "LoopFeatures",
    "PolyLoopFeatures",
    "PaperLoopFeatures",
    "make_loop_features",
    "bound_hold_mask",
]


class LoopFeatures:
    """Errors and integrators of N episodes, advanced one step at a time.

    Errors are ``setpoint - measurement`` of the tracked observations. Integrator i sums
    ``loop_errors[:, i] * increment`` (unless held); :attr:`integrators` reports them in
    dataset units (``integral / dataset_divisor``).

    After ``advance(errors, hold)`` at step k, :attr:`last_errors` and :attr:`integrators` are
    row k's error and integrator columns.
    """

    spec: PlantSpec
    loop_map: tuple[int, ...] = ()
    """Error index integrated by each integrator."""
    increment: float = 1.0
    """Integrator increment per unit error and step (poly: 1800 s)."""
    dataset_divisor: float = 1.0
    """Integrator units per dataset unit (poly: 1000, so the column is error*s / 1000)."""

    def __init__(self, n: int = 1) -> None:
        obs = self.spec.observation_names
        self._tracked = [obs.index(name) for name in self.spec.tracked]
        self._setpoint = np.asarray(self.spec.setpoint, dtype=float)
        self.reset(n)

    @property
    def n_errors(self) -> int:
        """Number of error columns."""
        return len(self.spec.errors)

    @property
    def n_integrators(self) -> int:
        """Number of integrator columns."""
        return len(self.spec.integrators)

    def reset(self, n: int) -> None:
        """Zero the integrators of ``n`` fresh episodes."""
        self.n = int(n)
        self.integral = np.zeros((self.n, self.n_integrators))
        self.last_errors = np.full((self.n, self.n_errors), np.nan)

    def errors(self, observations: np.ndarray) -> np.ndarray:
        """(n, n_err) ``setpoint - measurement`` of the tracked observations."""
        obs = np.asarray(observations, dtype=float)
        return self._setpoint - obs[:, self._tracked]

    def loop_errors(self, errors: np.ndarray) -> np.ndarray:
        """(n, n_int) error seen by each integrator (poly: [err_P, err_T]; paper: [e1,e2,e3,e1])."""
        return np.asarray(errors, dtype=float)[:, list(self.loop_map)]

    def advance(self, errors: np.ndarray, hold_mask: np.ndarray | None = None) -> None:
        """Integrate ``loop_errors(errors)`` except where ``hold_mask`` (n, n_int) is True."""
        errors = np.asarray(errors, dtype=float)
        if errors.shape != (self.n, self.n_errors):
            raise PlantError(
                f"loop features expect errors of shape ({self.n}, {self.n_errors}), "
                f"got {errors.shape}"
            )
        loop = self.loop_errors(errors)
        stepped = self.integral + loop * self.increment
        if hold_mask is None:
            self.integral = stepped
        else:
            self.integral = np.where(np.asarray(hold_mask, dtype=bool), self.integral, stepped)
        self.last_errors = errors.copy()

    @property
    def integrators(self) -> np.ndarray:
        """(n, n_int) integrator columns in dataset units."""
        if self.dataset_divisor == 1.0:
            return self.integral.copy()
        return self.integral / self.dataset_divisor


class PolyLoopFeatures(LoopFeatures):
    """CSTR: err_P = 1 - P, err_T = 1 - T; integrals in error*s, logged /1000 (SPEC 2.3/2.5)."""

    spec = get_plant_spec("poly")
    loop_map = (0, 1)
    increment = 1800.0
    dataset_divisor = 1000.0


class PaperLoopFeatures(LoopFeatures):
    """Paper machine: e = Y_sp - y; int1..4 are plain sums of [e1, e2, e3, e1] (SPEC 3.3/3.5)."""

    spec = get_plant_spec("paper")
    loop_map = (0, 1, 2, 0)
    increment = 1.0
    dataset_divisor = 1.0


def make_loop_features(plant: str | PlantSpec, n: int = 1) -> LoopFeatures:
    """The :class:`LoopFeatures` of ``plant`` for ``n`` episodes."""
    short = canonical_name(plant.short if isinstance(plant, PlantSpec) else plant)
    cls = PolyLoopFeatures if short == "poly" else PaperLoopFeatures
    return cls(n)


def bound_hold_mask(actions: np.ndarray, spec: PlantSpec) -> np.ndarray:
    """(n, n_act) True where an action sits on (or beyond) one of its bounds."""
    a = np.asarray(actions, dtype=float)
    return (a <= spec.action_low) | (a >= spec.action_high)


@runtime_checkable
class Policy(Protocol):
    """A batched policy over N lockstep episodes.

    ``reset(rngs)`` starts N episodes (drawing any per-episode parameters, e.g. PI gains, from
    each episode's generator in the SPEC's draw order); ``act(obs)`` maps (n, n_obs) scaled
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
