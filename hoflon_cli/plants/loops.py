"""Errors and integrators: the loop features every dataset row and every controller shares.

A plant's :class:`LoopRule` says how its integrator columns are built from its errors
(docs/method.md §2.3, §2.5 for the CSTR, §3.3, §3.5 for the paper machine, §11 for a described
plant). :class:`LoopFeatures` applies that rule to N episodes at once. It is the one place that
defines the columns: the behaviour PI, the dataset generator, the importer and the learned
controllers all use it, so a controller replaying the PI's actions reproduces the dataset's
columns exactly.

Integrator i always belongs to action i. Who decides when an integrator is held (anti-windup) is
the caller's business: the PI passes its own rule, a learned controller passes
:meth:`LoopFeatures.hold_mask` of the action it chose (the plant's rule: held while the action
sits on a bound, or never).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from hoflon_cli.errors import PlantError
from hoflon_cli.plants.base import PlantSpec

__all__ = ["LoopRule", "LoopFeatures", "bound_hold_mask"]


@dataclass(frozen=True)
class LoopRule:
    """How a plant's integrators are built: I_i += e_{loop_map[i]}·increment, logged / divisor."""

    loop_map: tuple[int, ...] = ()
    """Error index integrated by each integrator (one integrator per action)."""
    increment: float = 1.0
    """Integrator increment per unit error and step (poly: 1800 s; paper: 1 step)."""
    divisor: float = 1.0
    """Integrator units per dataset unit (poly: 1000, so the column is error·s / 1000)."""
    hold: Literal["on-bound", "never"] = "on-bound"
    """A learned controller holds integrator i while action i sits on a bound, or never."""


def bound_hold_mask(actions: np.ndarray, spec: PlantSpec) -> np.ndarray:
    """(n, n_act) True where an action sits on (or beyond) one of its bounds."""
    a = np.asarray(actions, dtype=float)
    return (a <= spec.action_low) | (a >= spec.action_high)


class LoopFeatures:
    """Errors and integrators of N episodes, advanced one step at a time.

    Errors are ``setpoint − measurement`` of the tracked observations. Integrator i sums
    ``loop_errors[:, i]·increment`` (unless held); :attr:`integrators` reports them in dataset
    units (``integral / divisor``).

    After ``advance(errors, hold)`` at step k, :attr:`last_errors` and :attr:`integrators` are
    row k's error and integrator columns.

    Args:
        spec: The plant's signal spec (tracked observations, set-points, column names).
        rule: The plant's integrator rule.
        n: Number of episodes.
    """

    def __init__(self, spec: PlantSpec, rule: LoopRule, n: int = 1) -> None:
        if len(rule.loop_map) != len(spec.integrators):
            raise PlantError(
                f"plant {spec.short}: the loop rule maps {len(rule.loop_map)} integrators, "
                f"the spec has {len(spec.integrators)}"
            )
        self.spec = spec
        self.rule = rule
        self.loop_map = rule.loop_map
        self.increment = float(rule.increment)
        self.dataset_divisor = float(rule.divisor)
        obs = spec.observation_names
        self._tracked = [obs.index(name) for name in spec.tracked]
        self._setpoint = np.asarray(spec.setpoint, dtype=float)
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
        """(n, n_err) ``setpoint − measurement`` of the tracked observations."""
        obs = np.asarray(observations, dtype=float)
        return self._setpoint - obs[:, self._tracked]

    def loop_errors(self, errors: np.ndarray) -> np.ndarray:
        """(n, n_int) error seen by each integrator (poly: [err_P, err_T]; paper: [e1,e2,e3,e1])."""
        return np.asarray(errors, dtype=float)[:, list(self.loop_map)]

    def hold_mask(self, actions: np.ndarray) -> np.ndarray | None:
        """Which integrators a learned controller holds for ``actions`` (None: none held)."""
        if self.rule.hold == "never":
            return None
        return bound_hold_mask(actions, self.spec)

    def _stepped(self, errors: np.ndarray) -> np.ndarray:
        errors = np.asarray(errors, dtype=float)
        if errors.shape != (self.n, self.n_errors):
            raise PlantError(
                f"loop features expect errors of shape ({self.n}, {self.n_errors}), "
                f"got {errors.shape}"
            )
        return self.integral + self.loop_errors(errors) * self.increment

    def advance(self, errors: np.ndarray, hold_mask: np.ndarray | None = None) -> None:
        """Integrate ``loop_errors(errors)`` except where ``hold_mask`` (n, n_int) is True."""
        stepped = self._stepped(errors)
        if hold_mask is None:
            self.integral = stepped
        else:
            self.integral = np.where(np.asarray(hold_mask, dtype=bool), self.integral, stepped)
        self.last_errors = np.array(errors, dtype=float, copy=True)

    def preview(self, errors: np.ndarray) -> np.ndarray:
        """(n, n_int) the integrator columns ``advance(errors)`` would give with nothing held.

        Leaves the features unchanged (a controller scores its candidates with these).
        """
        return self._to_dataset(self._stepped(errors))

    def _to_dataset(self, integral: np.ndarray) -> np.ndarray:
        if self.dataset_divisor == 1.0:
            return integral.copy()
        return integral / self.dataset_divisor

    @property
    def integrators(self) -> np.ndarray:
        """(n, n_int) integrator columns in dataset units."""
        return self._to_dataset(self.integral)

    def set_integrators(self, columns: np.ndarray) -> None:
        """Start from logged integrator columns (dataset units), e.g. to replay a log."""
        self.integral = np.asarray(columns, dtype=np.float64) * self.dataset_divisor
