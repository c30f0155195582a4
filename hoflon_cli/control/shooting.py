"""The oracle's planner for a linear plant: whole-horizon shooting with exact gradients.

See :mod:`hoflon_cli.control.planners` for the window objective the oracle maximizes and
docs/method.md §10 for the method.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from hoflon_cli.control.planners import (
    MOVE_LIMIT_WEIGHT,
    OracleConfig,
    PlanResult,
    _move_weights,
    initial_plan,
    move_limits,
    window_length,
)
from hoflon_cli.plants.base import SafetyLimits

if TYPE_CHECKING:
    from hoflon_cli.plants.base import Plant
    from hoflon_cli.plants.definition import LinearStateSpace

__all__ = ["ShootingPlanner"]


class ShootingPlanner:
    """Whole-remaining-horizon shooting on a linear plant's model, exact gradients.

    With a_s the scaled inputs, ``x_{k+1} = A x_k + B_s a_k + b_0`` (B_s = B·diag(half range),
    b_0 = B (u_mid − U_nom)) and ``y_s = C_s x`` (C_s = C / Y_nom), the window's outputs are
    ``y_{k+j} = C_s A^j x_k + c_j + Σ_{i<j} C_s A^{j−1−i} B_s a_{k+i}``. The objective and its
    gradient (``G^T ∂J/∂y``) are exact; L-BFGS-B handles the box. Each episode is solved on its
    own (no coupling between lockstep episodes).
    """

    label = "oracle: full-horizon shooting, exact gradients + L-BFGS-B"
    """How a rollout's manifest names the solver."""

    def __init__(
        self,
        plant: Plant,
        config: OracleConfig,
        model: LinearStateSpace,
        limits: SafetyLimits | None = None,
    ) -> None:
        self.plant = plant
        self.config = config
        self.limits = limits or SafetyLimits()
        self.move_limit = move_limits(plant.spec, self.limits)
        self.n_steps = plant.n_steps
        self.low, self.high = plant.spec.action_low, plant.spec.action_high
        self.setpoint = np.asarray(plant.spec.setpoint, dtype=np.float64)
        self.reward = plant.reward_function
        self.sigma, self.beta_p = float(self.reward.sigma), float(self.reward.beta)
        self.move = _move_weights(plant)
        a_matrix = model.a
        half = 0.5 * (model.u_max - model.u_min)
        b_s = model.b * half
        b_0 = model.b @ (model.u_min + half - model.u_nominal)
        c_s = model.c / model.y_nominal[:, None]
        k = max(self.n_steps, 1)
        n_x, n_y, n_u = a_matrix.shape[0], c_s.shape[0], b_s.shape[1]
        power = np.eye(n_x)
        drift = np.zeros(n_x)  # Σ_{l<j} A^l b_0
        markov = np.empty((k, n_y, n_u))
        free = np.empty((k, n_y, n_x))
        offset = np.empty((k, n_y))
        for j in range(k):
            markov[j] = c_s @ power @ b_s  # C_s A^j B_s
            drift = drift + power @ b_0
            power = a_matrix @ power
            free[j] = c_s @ power  # C_s A^{j+1}
            offset[j] = c_s @ drift
        gain = np.zeros((k * n_y, k * n_u))
        for j in range(k):  # output row block j is y_{k+j+1}
            for i in range(j + 1):
                gain[j * n_y : (j + 1) * n_y, i * n_u : (i + 1) * n_u] = markov[j - i]
        self.n_y, self.n_u = n_y, n_u
        self.free, self.offset, self.gain = free, offset, gain

    def objective(
        self, a_flat: np.ndarray, base: np.ndarray, n: int, sigma: float, prev: np.ndarray | None
    ) -> tuple[float, np.ndarray]:
        """(−J, −∇J) of the flat window inputs; ``base`` = (n·n_y,) free + offset response."""
        g = self.gain[: n * self.n_y, : n * self.n_u]
        y = (base + g @ a_flat).reshape(n, self.n_y)
        e = self.setpoint - y
        m = self.reward.metric(e)
        # −J: the window's proximity terms, and the progress terms telescoped to β·m_last
        cost = -self.reward.proximity_total(m, sigma=sigma) + self.beta_p * m[-1]
        d_m = -self.reward.proximity_slope(m, sigma=sigma)
        d_m[-1] += self.beta_p
        if self.reward.error_weights:
            d_e = -2.0 * e * np.asarray(self.reward.error_weights) * d_m[:, None]
        else:
            d_e = -2.0 * e * d_m[:, None]
        grad = g.T @ d_e.reshape(-1)
        if np.any(self.move != 0.0):
            a = a_flat.reshape(n, self.n_u)
            ref = np.vstack([a[:1] if prev is None else prev[None, :], a[:-1]])
            du = a - ref
            if prev is None:
                du[0] = 0.0
            cost += float(np.sum(self.move * du * du))
            g_move = 2.0 * self.move * du
            g_move[:-1] -= 2.0 * self.move * du[1:]
            grad = grad + g_move.reshape(-1)
        if self.move_limit is not None:  # a smooth penalty on moves beyond their limits
            a = a_flat.reshape(n, self.n_u)
            ref = np.vstack([a[:1] if prev is None else prev[None, :], a[:-1]])
            du = a - ref
            excess = np.maximum(np.abs(du) - self.move_limit, 0.0)
            cost += MOVE_LIMIT_WEIGHT * float(np.sum(excess * excess))
            g_lim = 2.0 * MOVE_LIMIT_WEIGHT * excess * np.sign(du)
            if prev is None:
                g_lim[0] = 0.0
            g_lim[:-1] -= g_lim[1:]
            grad = grad + g_lim.reshape(-1)
        return float(cost), grad

    def plan(
        self, x: np.ndarray, step: int, prev: np.ndarray | None, warm: np.ndarray | None
    ) -> PlanResult:
        """The optimal window from true state x at ``step`` (warm: the shifted previous plan)."""
        from scipy.optimize import minimize

        cfg = self.config
        n = window_length(step, self.n_steps, cfg.horizon)
        fallback = initial_plan(self.plant.spec, cfg) if prev is None else prev
        if n == 0:
            return PlanResult(np.asarray(fallback, dtype=np.float64)[None, :], 0.0, 2)
        base = (self.free[:n] @ np.asarray(x, dtype=np.float64) + self.offset[:n]).reshape(-1)
        cold = warm is None
        start = np.tile(fallback, (n, 1)) if cold else np.asarray(warm, dtype=np.float64)[:n]
        start = np.clip(start, self.low, self.high).reshape(-1)
        bounds = list(zip(np.tile(self.low, n), np.tile(self.high, n), strict=True))
        sigmas = list(cfg.sigma_continuation) if (cold or cfg.continuation_every_step) else []
        a = start
        for sigma in [*sigmas, self.sigma]:
            result = minimize(
                self.objective,
                a,
                args=(base, n, sigma, prev),
                jac=True,
                method="L-BFGS-B",
                bounds=bounds,
                options={
                    "maxiter": cfg.max_iter_cold if cold else cfg.max_iter,
                    "maxfun": 4 * (cfg.max_iter_cold if cold else cfg.max_iter),
                    "gtol": cfg.tol,
                    "ftol": cfg.ftol,
                    "maxcor": cfg.memory,
                },
            )
            a = np.clip(result.x, np.tile(self.low, n), np.tile(self.high, n))
        value = -self.objective(a, base, n, self.sigma, prev)[0]
        source = 0
        if not cold:
            warm_value = -self.objective(start, base, n, self.sigma, prev)[0]
            if warm_value > value:
                a, value, source = start, warm_value, 1
        return PlanResult(a.reshape(n, self.n_u), float(value), source)
