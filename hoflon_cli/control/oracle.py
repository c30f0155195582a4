"""The true-model oracle: model predictive control with the simulator's own model and state.

The oracle is the ceiling of the comparison, **not a strategy available on a real plant**: at
every step it reads the simulator's true state ``x_k`` (through the rollout engine's
``observe_state`` hook, see :func:`hoflon_cli.data.rollout.run_episodes`) and plans with the
plant's own equations and parameters. It maximizes the benchmark's own reward (SPEC 2.4 / 3.4)
over a window of future steps, within the action bounds, applies the first action and re-plans
at the next step from the new true state.

What it can and cannot foresee. The reward r_k is computed from the *measurements* y_k and
y_{k-1}; the measurement noise of future steps is unknowable, so the oracle maximizes the
noise-free reward of its predicted trajectory (the reward of ``state_to_observation`` of the
predicted states). The measurement y_k it receives enters the window's reward only through the
constant e_k of the first progress term, so it cannot change the decision; the plan is dropped
of that constant and the decision is a function of the true state, the step and the previous
action alone. Both plants have no process noise, so the predicted trajectory is the one that
happens; only the paid reward differs (by measurement noise). Consequences: on the CSTR (one
deterministic start) every episode takes the same actions, and episodes with identical planning
inputs are solved once (``dedupe``), which is exact, not an approximation.

Window. Action a_k moves x_{k+1} and hence r_{k+1}, ...; a_{K-1} moves no reward (with the move
penalty at zero). The window at step k holds the ``n = min(horizon, K-1-k)`` actions
a_k … a_{k+n-1} and the rewards r_{k+1} … r_{k+n} (plus the move terms of the window's actions)::

    J(a) = Σ_{j=1..n} [ α(−e_{k+j} + exp(−e_{k+j}/σ²)) + β_p(e_{k+j−1} − e_{k+j}) ]
           − Σ_{i=0..n−1} λ ‖a_{k+i} − a_{k+i−1}‖²         (e from predicted, noise-free outputs)

Planners.
* Paper machine (linear): single shooting over the whole remaining horizon. The outputs are
  affine in the stacked inputs, y = Φ x_k + c + G a (G the block-Toeplitz matrix of Markov
  parameters), so J and its exact gradient cost two matrix-vector products; L-BFGS-B keeps the
  box exactly. The first step is solved cold with continuation in σ (a wide bump first), every
  later step warm-starts from the shifted previous plan.
* CSTR (nonlinear, stiff): receding-horizon NMPC by direct collocation (Radau IIA) in CasADi,
  solved by IPOPT with exact derivatives, piecewise-constant inputs with move blocking (a
  coarse parameterization), continuation in σ, warm start from the shifted plan. Every
  candidate plan (IPOPT's and the shifted previous one) is scored by simulating the plant's own
  integrator and the better one is kept, so the collocation model's error can never make the
  oracle take a worse plan than the one it already had.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from hoflon_cli.config import require
from hoflon_cli.errors import HoflonError, PlantError

if TYPE_CHECKING:
    from hoflon_cli.plants.base import Plant, PlantSpec

__all__ = [
    "OracleConfig",
    "OracleController",
    "PlanResult",
    "PaperPlanner",
    "PolyPlanner",
    "make_planner",
    "window_length",
    "plan_value",
    "ORACLE_LABEL",
    "ORACLE_LOG_COLUMNS",
    "solver_name",
]

ORACLE_LABEL = "Oracle (true model; not available on a real plant)"
"""How reports name the oracle."""

ORACLE_LOG_COLUMNS = ("plan_value", "plan_steps", "plan_source", "unique_plans", "solve_ms")
"""Per-step columns the oracle adds to a rollout frame (see ``step_log``)."""


@dataclass(frozen=True)
class OracleConfig:
    """Settings of the true-model oracle (per-plant defaults in the ``[oracle]`` table)."""

    horizon: int = 0
    """Window length in steps (0: the whole remaining episode)."""
    free_steps: int = 0
    """Leading window steps with their own input, before the blocks (CSTR)."""
    block_steps: int = 1
    """Steps sharing one input after the free steps (move blocking; 1: none; CSTR)."""
    sigma_continuation: tuple[float, ...] = ()
    """Wider proximity-bump widths solved first, each warm-starting the next (then the true σ)."""
    continuation_every_step: bool = False
    """Run the σ continuation at every step (True) or only on a cold start (False)."""
    max_iter: int = 300
    """Iteration limit of a solve: IPOPT (every step), L-BFGS-B (warm-started steps)."""
    max_iter_cold: int = 5000
    """L-BFGS-B iteration limit of the cold first-step solve (paper machine)."""
    tol: float = 1e-9
    """Convergence tolerance (L-BFGS-B projected gradient; IPOPT ``tol``)."""
    ftol: float = 1e-9
    """L-BFGS-B stop on relative objective reduction (paper machine)."""
    memory: int = 20
    """L-BFGS-B correction pairs (paper machine)."""
    elements: int = 3
    """Collocation finite elements per 1800 s step (CSTR)."""
    degree: int = 3
    """Radau collocation degree per element (CSTR)."""
    initial_plan: tuple[float, ...] = ()
    """Constant action of the cold-start plan (empty: the middle of the action box)."""
    start_grid: int = 3
    """Constant candidate plans per action axis, scored by simulation at every step (CSTR)."""
    cold_starts: int = 3
    """IPOPT runs from the best constant candidates on a cold start (CSTR)."""
    dedupe: bool = True
    """Solve episodes with bit-identical planning inputs once (exact; see the module doc)."""

    def __post_init__(self) -> None:
        require(self.horizon >= 0, "horizon", self.horizon, ">= 0")
        require(self.free_steps >= 0, "free_steps", self.free_steps, ">= 0")
        require(self.block_steps >= 1, "block_steps", self.block_steps, ">= 1")
        require(self.max_iter >= 1, "max_iter", self.max_iter, ">= 1")
        require(self.max_iter_cold >= 1, "max_iter_cold", self.max_iter_cold, ">= 1")
        require(self.tol > 0, "tol", self.tol, "> 0")
        require(self.ftol > 0, "ftol", self.ftol, "> 0")
        require(self.memory >= 1, "memory", self.memory, ">= 1")
        require(self.elements >= 1, "elements", self.elements, ">= 1")
        require(1 <= self.degree <= 9, "degree", self.degree, "in [1, 9]")
        require(self.start_grid >= 0, "start_grid", self.start_grid, ">= 0")
        require(self.cold_starts >= 1, "cold_starts", self.cold_starts, ">= 1")
        require(
            all(s > 0 for s in self.sigma_continuation),
            "sigma_continuation",
            self.sigma_continuation,
            "positive widths",
        )


@dataclass
class PlanResult:
    """One episode's plan at one step."""

    actions: np.ndarray
    """(n, n_act) planned actions a_k … a_{k+n−1} (n ≥ 1)."""
    value: float
    """Noise-free window reward J of the plan (without the constant e_k term)."""
    source: int
    """0: the solver's plan, 1: the shifted previous plan (it scored better), 2: trivial."""


# ------------------------------------------------------------------------------------- window


def window_length(step: int, n_steps: int, horizon: int) -> int:
    """Actions in the window at ``step``: ``min(horizon, K−1−k)`` (horizon 0: K−1−k)."""
    remaining = max(int(n_steps) - 1 - int(step), 0)
    return remaining if horizon <= 0 else min(int(horizon), remaining)


def _move_term(plant: Plant, a: np.ndarray, a_prev: np.ndarray) -> np.ndarray:
    """(c,) the reward's move part −λ‖a − a_prev‖², read off the plant's own reward."""
    zero = np.zeros(len(a))
    return plant.reward(zero, zero, a, a_prev) - plant.reward(zero, zero, a_prev, a_prev)


def plan_value(
    plant: Plant,
    x: np.ndarray,
    plans: np.ndarray,
    prev_action: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray]:
    """Score candidate plans with the plant's own simulator and reward (noise-free outputs).

    Args:
        plant: The true plant (its ``transition``, ``state_to_observation``, ``metric``,
            ``reward``).
        x: (n_x,) true state x_k.
        plans: (c, n, n_act) candidate windows a_k … a_{k+n−1}.
        prev_action: a_{k−1} (None at k = 0: no move term for a_k).

    Returns:
        ``(values, states)``: (c,) window reward J without the constant e_k term, and
        (c, n, n_x) predicted states x_{k+1} … x_{k+n}.
    """
    plans = np.asarray(plans, dtype=np.float64)
    c, n, _ = plans.shape
    state = np.tile(np.asarray(x, dtype=np.float64), (c, 1))
    zero = np.zeros(c)
    values = np.zeros(c)
    states = np.empty((c, n, state.shape[1]))
    prev_metric = zero  # e_k dropped: a constant of the window
    for j in range(n):
        a = plans[:, j]
        if j == 0:
            if prev_action is not None:
                values = values + _move_term(plant, a, np.tile(prev_action, (c, 1)))
        else:
            values = values + _move_term(plant, a, plans[:, j - 1])
        state = plant.transition(state, a)
        states[:, j] = state
        metric = plant.metric(plant.state_to_observation(state))
        # r_{k+j+1} without its move part (added above); for j = 0 the progress term is taken
        # against 0, i.e. without the constant e_k
        still = np.zeros_like(a)
        values = values + plant.reward(metric, prev_metric, still, still)
        prev_metric = metric
    return values, states


def _shift(plan: np.ndarray | None, n: int, fallback: np.ndarray) -> np.ndarray:
    """The previous plan advanced one step, cut or padded (repeating its last action) to n."""
    if plan is None or len(plan) < 2:
        base = np.tile(fallback if plan is None else plan[-1], (max(n, 1), 1))
        return base[:n]
    tail = plan[1:]
    if len(tail) >= n:
        return tail[:n].copy()
    return np.vstack([tail, np.tile(tail[-1], (n - len(tail), 1))])


def _reward_params(plant: Plant) -> tuple[float, float, float]:
    """(α, σ, β_p) of the plant's reward."""
    p = plant.params
    return float(p.alpha), float(p.sigma), float(p.beta_p)


# --------------------------------------------------------------------------- paper machine


class PaperPlanner:
    """Whole-remaining-horizon shooting on the paper machine's linear model, exact gradients.

    With a_s the scaled inputs, ``x_{k+1} = A x_k + B_s a_k + b_0`` (B_s = B·diag(half range),
    b_0 = B (u_mid − U_nom)) and ``y_s = C_s x`` (C_s = C / Y_nom), the window's outputs are
    ``y_{k+j} = C_s A^j x_k + c_j + Σ_{i<j} C_s A^{j−1−i} B_s a_{k+i}``. The objective and its
    gradient (``G^T ∂J/∂y``) are exact; L-BFGS-B handles the box. Each episode is solved on its
    own (no coupling between lockstep episodes).
    """

    def __init__(self, plant: Plant, config: OracleConfig) -> None:
        from hoflon_cli.plants.paper import (
            A_MATRIX,
            B_MATRIX,
            C_MATRIX,
            U_MAX,
            U_MIN,
            U_NOMINAL,
            Y_NOMINAL,
        )

        self.plant = plant
        self.config = config
        self.n_steps = plant.n_steps
        self.low, self.high = plant.spec.action_low, plant.spec.action_high
        self.setpoint = np.asarray(plant.spec.setpoint, dtype=np.float64)
        self.alpha, self.sigma, self.beta_p = _reward_params(plant)
        self.move = float(plant.params.move_penalty)
        half = 0.5 * (U_MAX - U_MIN)
        b_s = B_MATRIX * half
        b_0 = B_MATRIX @ (U_MIN + half - U_NOMINAL)
        c_s = C_MATRIX / Y_NOMINAL[:, None]
        k = max(self.n_steps, 1)
        n_x, n_y, n_u = A_MATRIX.shape[0], c_s.shape[0], b_s.shape[1]
        power = np.eye(n_x)
        drift = np.zeros(n_x)  # Σ_{l<j} A^l b_0
        markov = np.empty((k, n_y, n_u))
        free = np.empty((k, n_y, n_x))
        offset = np.empty((k, n_y))
        for j in range(k):
            markov[j] = c_s @ power @ b_s  # C_s A^j B_s
            drift = drift + power @ b_0
            power = A_MATRIX @ power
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
        m = np.sum(e * e, axis=1)
        bump = np.exp(-m / (sigma * sigma))
        cost = self.alpha * np.sum(m - bump) + self.beta_p * m[-1]
        d_m = self.alpha * (1.0 + bump / (sigma * sigma))
        d_m[-1] += self.beta_p
        grad = g.T @ (-2.0 * e * d_m[:, None]).reshape(-1)
        if self.move != 0.0:
            a = a_flat.reshape(n, self.n_u)
            ref = np.vstack([a[:1] if prev is None else prev[None, :], a[:-1]])
            du = a - ref
            if prev is None:
                du[0] = 0.0
            cost += self.move * float(np.sum(du * du))
            g_move = 2.0 * self.move * du
            g_move[:-1] -= 2.0 * self.move * du[1:]
            grad = grad + g_move.reshape(-1)
        return float(cost), grad

    def plan(
        self, x: np.ndarray, step: int, prev: np.ndarray | None, warm: np.ndarray | None
    ) -> PlanResult:
        """The optimal window from true state x at ``step`` (warm: the shifted previous plan)."""
        from scipy.optimize import minimize

        cfg = self.config
        n = window_length(step, self.n_steps, cfg.horizon)
        fallback = _initial_plan(self.plant.spec, cfg) if prev is None else prev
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


# ------------------------------------------------------------------------------------- CSTR

# NLP variables for the CSTR: z = (x_phys - shift) / scale per state [M, I, R, P, T]
_Z_SCALE = np.array([100.0, 10.0, 1e-6, 100.0, 10.0])
_Z_SHIFT = np.array([0.0, 0.0, 0.0, 0.0, 350.0])


def _casadi_rhs(x: Any, u: Any, p: Any) -> Any:
    """The CSTR's ``rhs`` (physical units, s) in CasADi symbols: the simulator's own equations."""
    import casadi as ca

    from hoflon_cli.plants.poly import derivatives

    return ca.vertcat(*derivatives(x, u, p, exp=ca.exp))


def _blocks(n: int, free_steps: int, block_steps: int) -> np.ndarray:
    """(n,) input index of every window step: ``free_steps`` single steps, then blocks."""
    out: list[int] = []
    index = 0
    while len(out) < n:
        width = 1 if len(out) < free_steps else block_steps
        out.extend([index] * width)
        index += 1
    return np.asarray(out[:n], dtype=np.int64)


class PolyPlanner:
    """Receding-horizon NMPC of the CSTR: Radau collocation in CasADi, IPOPT, move blocking.

    States are normalised for the NLP (``z = (x − shift)/scale``: M/100, I/10 kg/m3, R/1e-6
    mol/m3, P/100, (T − 350)/10 K). The window's inputs are piecewise constant per step and
    shared within blocks (:func:`_blocks`). One NLP is built per window length and cached.
    """

    def __init__(self, plant: Plant, config: OracleConfig) -> None:
        self.plant = plant
        self.config = config
        self.n_steps = plant.n_steps
        self.params = plant.params
        self.low, self.high = plant.spec.action_low, plant.spec.action_high
        self.alpha, self.sigma, self.beta_p = _reward_params(plant)
        self.lambdas = np.array([plant.params.lambda_i, plant.params.lambda_tc], dtype=np.float64)
        self._solvers: dict[int, Any] = {}

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_solvers"] = {}  # CasADi functions are rebuilt where the planner runs
        return state

    def _scaled_to_z(self, xs: np.ndarray) -> np.ndarray:
        from hoflon_cli.plants.poly import STATE_SCALE

        return (np.asarray(xs) * STATE_SCALE - _Z_SHIFT) / _Z_SCALE

    def _nlp(self, n: int) -> dict[str, Any]:
        """The NLP (solver, bounds, layout) of an n-step window, built once."""
        if n in self._solvers:
            return self._solvers[n]
        try:
            import casadi as ca
        except ImportError:
            raise HoflonError("the CSTR oracle needs CasADi: pip install casadi") from None

        cfg, p = self.config, self.params
        d, n_fe = cfg.degree, cfg.elements
        tau = np.append(0.0, ca.collocation_points(d, "radau"))
        coeff = np.zeros((d + 1, d + 1))  # coeff[r, c] = dL_r/dτ at τ_c
        for r in range(d + 1):
            poly = np.poly1d([1.0])
            for s in range(d + 1):
                if s != r:
                    poly *= np.poly1d([1.0, -tau[s]]) / (tau[r] - tau[s])
            deriv = np.polyder(poly)
            for c in range(d + 1):
                coeff[r, c] = deriv(tau[c])
        h = self.plant.spec.dt_seconds / n_fe
        block_of = _blocks(n, cfg.free_steps, cfg.block_steps)
        n_blocks = int(block_of.max()) + 1

        z_s = ca.SX.sym("z", 5)
        u_s = ca.SX.sym("u", 2)
        u_phys = ca.vertcat(p.f_i_max * u_s[0], p.t_c_min + (p.t_c_max - p.t_c_min) * u_s[1])
        x_phys = z_s * _Z_SCALE + _Z_SHIFT
        f = ca.Function("f", [z_s, u_s], [_casadi_rhs(x_phys, u_phys, p) / _Z_SCALE])

        z0 = ca.SX.sym("z0", 5)
        sigma = ca.SX.sym("sigma")
        a_prev = ca.SX.sym("a_prev", 2)
        has_prev = ca.SX.sym("has_prev")
        u = ca.SX.sym("U", 2, n_blocks)
        zc = ca.SX.sym("Zc", 5, n * n_fe * d)
        g, ends = [], []
        start = z0
        col = 0
        for j in range(n):
            uj = u[:, int(block_of[j])]
            for _ in range(n_fe):
                pts = [start] + [zc[:, col + c] for c in range(d)]
                for c in range(1, d + 1):
                    slope = sum(coeff[r, c] * pts[r] for r in range(d + 1))
                    g.append(slope - h * f(pts[c], uj))
                start = pts[d]
                col += d
            ends.append(start)
        cost = 0
        prev_e = None
        for z in ends:
            p_s = z[3] * (_Z_SCALE[3] / 100.0)
            t_s = (z[4] * _Z_SCALE[4] + _Z_SHIFT[4]) / 350.0
            e = (p_s - 1.0) ** 2 + (t_s - 1.0) ** 2
            cost += self.alpha * (e - ca.exp(-e / (sigma * sigma)))
            cost += self.beta_p * (e - (prev_e if prev_e is not None else 0.0))
            prev_e = e
        if np.any(self.lambdas != 0.0):
            ref = a_prev
            for j in range(n):
                uj = u[:, int(block_of[j])]
                du = uj - ref
                weight = has_prev if j == 0 else 1.0
                cost += weight * (self.lambdas[0] * du[0] ** 2 + self.lambdas[1] * du[1] ** 2)
                ref = uj
        w = ca.vertcat(ca.vec(u), ca.vec(zc))
        nlp = {"x": w, "p": ca.vertcat(z0, sigma, a_prev, has_prev), "f": cost, "g": ca.vertcat(*g)}
        opts: dict[str, Any] = {
            "ipopt.print_level": 0,
            "print_time": False,
            "ipopt.sb": "yes",
            "ipopt.tol": cfg.tol,
            "ipopt.max_iter": cfg.max_iter,
            "ipopt.mu_strategy": "adaptive",
        }
        solver = ca.nlpsol("oracle_poly", "ipopt", nlp, opts)
        z_low = np.array([-np.inf, -np.inf, -np.inf, -np.inf, -10.0])  # interior points of a
        # stiff transient may dip below zero: only the temperature is kept in a sane range
        z_high = np.array([np.inf, np.inf, np.inf, np.inf, 15.0])
        entry = {
            "solver": solver,
            "n_blocks": n_blocks,
            "block_of": block_of,
            "lbx": np.concatenate([np.tile(self.low, n_blocks), np.tile(z_low, n * n_fe * d)]),
            "ubx": np.concatenate([np.tile(self.high, n_blocks), np.tile(z_high, n * n_fe * d)]),
            "n_g": 5 * n * n_fe * d,
        }
        self._solvers[n] = entry
        return entry

    def _guess(self, x: np.ndarray, plan: np.ndarray, states: np.ndarray, nlp: dict) -> np.ndarray:
        """Initial NLP point: block inputs from ``plan``, collocation states from ``states``."""
        cfg = self.config
        d, n_fe = cfg.degree, cfg.elements
        block_of = nlp["block_of"]
        u0 = np.zeros((nlp["n_blocks"], 2))
        for b in range(nlp["n_blocks"]):
            u0[b] = plan[int(np.argmax(block_of == b))]
        z_start = self._scaled_to_z(np.vstack([x[None, :], states]))
        import casadi as ca

        tau = np.asarray(ca.collocation_points(d, "radau"))
        cols = []
        for j in range(len(plan)):
            for e in range(n_fe):
                for c in range(d):
                    t = (e + tau[c]) / n_fe
                    cols.append(z_start[j] + t * (z_start[j + 1] - z_start[j]))
        return np.concatenate([u0.reshape(-1), np.asarray(cols).reshape(-1)])

    def _solve(
        self, nlp: dict, guess: np.ndarray, z0: np.ndarray, sigma: float, prev: np.ndarray | None
    ) -> np.ndarray:
        params = np.concatenate(
            [z0, [sigma], prev if prev is not None else np.zeros(2), [prev is not None]]
        )
        sol = nlp["solver"](x0=guess, p=params, lbx=nlp["lbx"], ubx=nlp["ubx"], lbg=0.0, ubg=0.0)
        return np.asarray(sol["x"]).reshape(-1)

    def _constant_plans(self, n: int) -> np.ndarray:
        """(c, n, 2) constant plans on a ``start_grid`` x ``start_grid`` grid of the box."""
        g = self.config.start_grid
        if g == 0:
            return np.zeros((0, n, 2))
        axes = [np.linspace(lo, hi, g) for lo, hi in zip(self.low, self.high, strict=True)]
        points = np.array(np.meshgrid(*axes, indexing="ij")).reshape(2, -1).T
        return np.repeat(points[:, None, :], n, axis=1)

    def _ipopt(
        self,
        nlp: dict,
        x: np.ndarray,
        plan: np.ndarray,
        states: np.ndarray,
        prev: np.ndarray | None,
        continuation: bool,
    ) -> np.ndarray:
        """IPOPT from ``plan`` (its simulated ``states``); returns the clipped (n, 2) plan."""
        guess = self._guess(x, plan, states, nlp)
        z0 = self._scaled_to_z(x)
        sigmas = list(self.config.sigma_continuation) if continuation else []
        for sigma in [*sigmas, self.sigma]:
            guess = self._solve(nlp, guess, z0, sigma, prev)
        blocks = guess[: 2 * nlp["n_blocks"]].reshape(nlp["n_blocks"], 2)
        return np.clip(blocks, self.low, self.high)[nlp["block_of"]]

    def plan(
        self, x: np.ndarray, step: int, prev: np.ndarray | None, warm: np.ndarray | None
    ) -> PlanResult:
        """The best window found from true state x (scaled) at ``step``.

        Candidates: the shifted previous plan (or, cold, the initial constant plan), its
        move-blocked version and a grid of constant plans, all scored by simulating the plant.
        IPOPT starts from the blocked warm plan; on a cold start also from the best
        ``cold_starts`` candidates, and on a warm step also from the best constant plan when it
        scores above the warm plan. The best-scoring plan of all wins.
        """
        cfg = self.config
        n = window_length(step, self.n_steps, cfg.horizon)
        fallback = _initial_plan(self.plant.spec, cfg) if prev is None else prev
        if n == 0:
            return PlanResult(np.asarray(fallback, dtype=np.float64)[None, :], 0.0, 2)
        x = np.asarray(x, dtype=np.float64)
        cold = warm is None
        start = np.tile(fallback, (n, 1)) if cold else np.asarray(warm, dtype=np.float64)[:n]
        start = np.clip(start, self.low, self.high)
        nlp = self._nlp(n)
        block_of = nlp["block_of"]
        blocked = np.array([start[int(np.argmax(block_of == b))] for b in block_of])
        candidates = np.concatenate([np.stack([start, blocked]), self._constant_plans(n)])
        values, states = plan_value(self.plant, x, candidates, prev)
        order = [1]  # the blocked warm (or initial) plan first
        constants = 2 + np.argsort(-values[2:], kind="stable")
        if cold:
            order += [int(i) for i in constants[: max(cfg.cold_starts - 1, 0)]]
        elif len(constants) and values[constants[0]] > max(values[0], values[1]):
            order.append(int(constants[0]))
        continuation = cold or cfg.continuation_every_step
        solved = [self._ipopt(nlp, x, candidates[i], states[i], prev, continuation) for i in order]
        solved_values, _ = plan_value(self.plant, x, np.stack(solved), prev)
        best = int(np.argmax(solved_values))
        best_start = int(np.argmax(values[:2]))
        if cold or solved_values[best] >= values[best_start]:
            return PlanResult(solved[best], float(solved_values[best]), 0)
        return PlanResult(candidates[best_start], float(values[best_start]), 1)


def _initial_plan(spec: PlantSpec, config: OracleConfig) -> np.ndarray:
    """The cold-start constant action: ``config.initial_plan`` or the middle of the box."""
    from hoflon_cli.control.controller import constant_action

    return constant_action(spec, config.initial_plan, "initial_plan")


def solver_name(spec: PlantSpec) -> str:
    """The oracle's solver, as recorded in a rollout's manifest."""
    if spec.short == "poly":
        return "oracle: NMPC, Radau collocation (CasADi) + IPOPT"
    return "oracle: full-horizon shooting, exact gradients + L-BFGS-B"


def make_planner(plant: Plant, config: OracleConfig) -> PaperPlanner | PolyPlanner:
    """The oracle's planner for ``plant`` (built from the plant's own model and parameters)."""
    short = plant.spec.short
    if short == "paper":
        return PaperPlanner(plant, config)
    if short == "poly":
        return PolyPlanner(plant, config)
    raise PlantError(f"the oracle has no planner for plant {short}")


# ----------------------------------------------------------------------------- the policy


class OracleController:
    """The true-model oracle as a lockstep Policy (``reset``, ``observe_state``, ``act``).

    ``wants_true_state = True`` asks :func:`~hoflon_cli.data.rollout.run_episodes` to call
    ``observe_state(x, plant)`` with the batch's true states before every ``act``. Without that
    call ``act`` raises: the oracle cannot run on measurements alone.

    Args:
        spec: The plant spec (the plant itself arrives through ``observe_state``).
        config: Oracle settings.

    Attributes:
        features: The plant's LoopFeatures (row k's errors and integrators after ``act``).
        step_log: One dict of (n,) arrays per step (``ORACLE_LOG_COLUMNS``): the plan's
            noise-free window reward, its length, its source (0 solver, 1 shifted plan,
            2 trivial last step), the number of distinct plans solved that step, and
            ``solve_ms`` (the step's wall time shared evenly over the episodes).
    """

    name = "oracle"
    wants_true_state = True

    def __init__(self, spec: PlantSpec, config: OracleConfig | None = None) -> None:
        from hoflon_cli.control.controller import loop_features_for

        if len(spec.integrators) != spec.n_actions:
            raise PlantError(f"plant {spec.short}: the oracle needs one integrator per action")
        self.spec = spec
        self.config = config if config is not None else OracleConfig()
        _initial_plan(spec, self.config)  # fail early on a bad initial_plan
        self.features = loop_features_for(spec)
        self.low, self.high = spec.action_low, spec.action_high
        self._planner: Any = None
        self._planner_key: Any = None
        self._n: int | None = None
        self._state: np.ndarray | None = None
        self._plant: Plant | None = None
        self._previous: np.ndarray | None = None
        self._plans: list[np.ndarray | None] = []
        self.step = 0
        self.step_log: list[dict[str, np.ndarray]] = []

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_planner"] = None  # rebuilt in the worker from the plant it is handed
        state["_planner_key"] = None
        return state

    def reset(self, rngs: Sequence[np.random.Generator]) -> None:
        """Start len(rngs) episodes (draws nothing: the oracle has no random parameters)."""
        self._n = len(rngs)
        self.features.reset(self._n)
        self._previous = None
        self._plans = [None] * self._n
        self._state = None
        self.step = 0
        self.step_log = []

    def params(self) -> list[dict[str, Any]]:
        """Per-episode parameters for metadata (none)."""
        return [{} for _ in range(self._n or 0)]

    def observe_state(self, x: np.ndarray, plant: Plant) -> None:
        """Receive the batch's true states x_k (n, n_x) and the plant that simulates them."""
        self._state = np.array(x, dtype=np.float64, copy=True)
        self._plant = plant

    def _planner_for(self, plant: Plant) -> PaperPlanner | PolyPlanner:
        key = (plant.spec.id, repr(plant.params), plant.n_steps)
        if self._planner is None or self._planner_key != key:
            self._planner = make_planner(plant, self.config)
            self._planner_key = key
        return self._planner

    def act(self, observations: np.ndarray) -> np.ndarray:
        """a_k for every episode from its true state; advances the integrators."""
        if self._n is None:
            raise PlantError("OracleController.act() called before reset()")
        if self._state is None or self._plant is None:
            raise PlantError(
                "the oracle needs the true plant state: run it through run_episodes / evaluate"
            )
        observations = np.asarray(observations, dtype=np.float64)
        if observations.shape != (self._n, self.spec.n_observations):
            raise PlantError(
                f"expected observations of shape {(self._n, self.spec.n_observations)}, "
                f"got {observations.shape}"
            )
        from threadpoolctl import threadpool_limits

        planner = self._planner_for(self._plant)
        with threadpool_limits(1):  # small matrix products: threads only contend
            results, n_solved, seconds = self._plan_all(planner)
        actions = np.clip(np.stack([r.actions[0] for r in results]), self.low, self.high)
        errors = np.asarray(self.features.errors(observations), dtype=np.float64)
        self.features.advance(errors, (actions <= self.low) | (actions >= self.high))
        self._plans = [r.actions for r in results]
        self._previous = actions
        self.step_log.append(
            {
                "plan_value": np.array([r.value for r in results]),
                "plan_steps": np.array([len(r.actions) for r in results], dtype=np.int64),
                "plan_source": np.array([r.source for r in results], dtype=np.int64),
                "unique_plans": np.full(self._n, n_solved, dtype=np.int64),
                "solve_ms": np.full(self._n, 1e3 * seconds / self._n),
            }
        )
        self._state = None  # the next act needs the next true state
        self.step += 1
        return actions.copy()

    def _plan_all(self, planner: Any) -> tuple[list[PlanResult], int, float]:
        """Every episode's plan (identical planning inputs solved once); (plans, solved, s)."""
        assert self._plant is not None and self._state is not None and self._n is not None
        started = time.perf_counter()
        n_window = window_length(self.step, self._plant.n_steps, self.config.horizon)
        fallback = _initial_plan(self.spec, self.config)
        solved: dict[bytes, PlanResult] = {}
        results: list[PlanResult] = []
        for i in range(self._n):
            prev = None if self._previous is None else self._previous[i]
            warm = (
                None
                if self._plans[i] is None
                else _shift(self._plans[i], max(n_window, 1), fallback if prev is None else prev)
            )
            key = self._key(self._state[i], prev, warm) if self.config.dedupe else None
            if key is not None and key in solved:
                results.append(solved[key])
                continue
            result = planner.plan(self._state[i], self.step, prev, warm)
            if key is not None:
                solved[key] = result
            results.append(result)
        return (
            results,
            len(solved) if self.config.dedupe else self._n,
            time.perf_counter() - started,
        )

    @staticmethod
    def _key(x: np.ndarray, prev: np.ndarray | None, warm: np.ndarray | None) -> bytes:
        parts = [np.ascontiguousarray(x, dtype=np.float64).tobytes(), b"|"]
        parts.append(b"-" if prev is None else np.ascontiguousarray(prev).tobytes())
        parts.append(b"|")
        parts.append(b"-" if warm is None else np.ascontiguousarray(warm).tobytes())
        return b"".join(parts)
