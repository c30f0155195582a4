"""The one reward of every plant: progress towards the set-points plus proximity to them.

With the scaled tracking errors e_k = y_sp − y_k of the controlled signals (docs/method.md
§2.4, §3.4)::

    m_k = Σ_i w_i·e_{i,k}²                                  tracking metric
    r_k = α·(−m_k + exp(−m_k/σ²)) + β·(m_{k−1} − m_k) − Σ_j λ_j·Δu_{j,k}²

The proximity bracket α(−m + exp(−m/σ²)) rewards being near the set-point (a narrow bump of
width σ on top of a linear pull); the progress term telescopes, so over an episode it adds
β·(m_{−1} − m_K); the move penalty is zero for both benchmarks. m_{−1} is the plant's
``initial_metric`` (the CSTR's true initial state has m = 1); without one there is no progress
term at k = 0 (the paper machine).

:class:`ProgressProximityReward` is written once for any array algebra: NumPy here, CasADi
symbols in the oracle (pass ``exp=casadi.exp``). The simulators, plant descriptions and the
oracle all use it, so the benchmark's reward has one definition.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["ProgressProximityReward"]


@dataclass(frozen=True)
class ProgressProximityReward:
    """r_k = α(−m_k + exp(−m_k/σ²)) + β(m_{k−1} − m_k) − Σ_j λ_j Δu_j² (module docstring)."""

    alpha: float = 50.0
    """Weight α of the proximity bracket."""
    sigma: float = 0.05
    """Width σ of the proximity bump exp(−m/σ²)."""
    beta: float = 0.0
    """Weight β of the progress term m_{k−1} − m_k."""
    move_weights: tuple[float, ...] = ()
    """λ_j of the move penalty, one per action (empty or all zero: no move term)."""
    error_weights: tuple[float, ...] = ()
    """w_i of the metric, one per error (empty: all 1)."""
    initial_metric: float | None = None
    """m_{−1}, the metric of the true initial state (None: no progress term at k = 0)."""

    def metric(self, errors: Any) -> Any:
        """m = Σ_i w_i e_i² of (n, n_err) errors, summed in column order (one value per row)."""
        e = np.asarray(errors, dtype=np.float64)
        return self.metric_of([e[:, i] for i in range(e.shape[1])])

    def metric_of(self, errors: Sequence[Any]) -> Any:
        """m = Σ_i w_i e_i² of one error expression per controlled signal (any algebra)."""
        total: Any = None
        for i, e in enumerate(errors):
            square = self.error_weights[i] * e * e if self.error_weights else e * e
            total = square if total is None else total + square
        return total

    def proximity(
        self, metric: Any, *, sigma: Any = None, exp: Callable[[Any], Any] = np.exp
    ) -> Any:
        """α(−m + exp(−m/σ²)); ``sigma`` overrides σ (the oracle's continuation in σ)."""
        width = self.sigma if sigma is None else sigma
        return self.alpha * (-metric + exp(-metric / (width * width)))

    def proximity_total(self, metric: np.ndarray, *, sigma: float | None = None) -> float:
        """Σ_j α(−m_j + exp(−m_j/σ²)): the proximity terms of a window of steps, summed."""
        width = self.sigma if sigma is None else sigma
        return float(self.alpha * np.sum(-metric + np.exp(-metric / (width * width))))

    def proximity_slope(self, metric: np.ndarray, *, sigma: float | None = None) -> np.ndarray:
        """d proximity / d m = α(−1 − exp(−m/σ²)/σ²)."""
        width = self.sigma if sigma is None else sigma
        return self.alpha * (-1.0 - np.exp(-metric / (width * width)) / (width * width))

    def progress(self, previous: Any, metric: Any) -> Any:
        """β(m_{k−1} − m_k)."""
        return self.beta * (previous - metric)

    @property
    def has_moves(self) -> bool:
        """Whether the move penalty is non-zero."""
        return any(w != 0.0 for w in self.move_weights)

    def move_penalty(self, du: np.ndarray) -> np.ndarray:
        """Σ_j λ_j Δu_j² of (n, n_act) moves; one weight given: λ·Σ_j Δu_j²."""
        if len(self.move_weights) == 1:
            squares = du[:, 0] * du[:, 0]
            for j in range(1, du.shape[1]):
                squares = squares + du[:, j] * du[:, j]
            return self.move_weights[0] * squares
        total = self.move_weights[0] * du[:, 0] * du[:, 0]
        for j in range(1, du.shape[1]):
            total = total + self.move_weights[j] * du[:, j] * du[:, j]
        return total

    def __call__(
        self, metric: np.ndarray, previous: np.ndarray | None, du: np.ndarray | None
    ) -> np.ndarray:
        """Rewards of one step of N episodes.

        Args:
            metric: (n,) m_k.
            previous: (n,) m_{k−1}, or None at k = 0 (then ``initial_metric`` is used, if any).
            du: (n, n_act) a_k − a_{k−1}, or None at k = 0 (no move term).
        """
        reward = self.proximity(metric)
        if previous is None and self.initial_metric is not None:
            previous = np.full_like(metric, self.initial_metric)
        if previous is not None:
            reward = reward + self.progress(previous, metric)
        if du is not None and self.has_moves:
            reward = reward - self.move_penalty(du)
        return reward

    def episode(self, errors: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """(n_steps,) rewards of one logged episode from its (n_steps, n_err) errors and actions.

        Elementwise the same arithmetic as :meth:`__call__` step by step.
        """
        metric = self.metric(errors)
        reward = self.proximity(metric)
        reward[1:] = reward[1:] + self.progress(metric[:-1], metric[1:])
        if self.initial_metric is not None:
            reward[0] = reward[0] + self.progress(self.initial_metric, metric[0])
        if self.has_moves and len(metric) > 1:
            reward[1:] = reward[1:] - self.move_penalty(np.diff(np.asarray(actions, float), axis=0))
        return reward

    def to_dict(self) -> dict[str, Any]:
        """JSON-able parameters."""
        return {
            "alpha": self.alpha,
            "sigma": self.sigma,
            "beta": self.beta,
            "move_weights": list(self.move_weights),
            "error_weights": list(self.error_weights),
            "initial_metric": self.initial_metric,
        }
