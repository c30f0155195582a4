"""The true-model oracle's planners: what it optimizes over a window, and how.

The oracle (:mod:`hoflon_cli.control.oracle`) re-plans at every step from the simulator's true
state. Its window objective (docs/method.md §10)::

    J(a) = Σ_{j=1..n} [ α(−e_{k+j} + exp(−e_{k+j}/σ²)) + β_p(e_{k+j−1} − e_{k+j}) ]
           − Σ_{i=0..n−1} λ ‖a_{k+i} − a_{k+i−1}‖²         (e from predicted, noise-free outputs)

is the plant's own reward (:class:`~hoflon_cli.plants.reward.ProgressProximityReward`) summed
over the predicted steps. The plant's definition supplies the model to plan with:

* :class:`~hoflon_cli.control.shooting.ShootingPlanner` for a :class:`~hoflon_cli.plants.definition.LinearStateSpace` (the
  paper machine): single shooting over the whole remaining horizon with exact gradients and
  L-BFGS-B, σ continuation on a cold start, warm starts from the shifted previous plan;
* :class:`CollocationPlanner` for a collocation model such as
  :class:`~hoflon_cli.plants.poly.CSTRCollocation`: receding-horizon NMPC by Radau collocation in
  CasADi, solved by IPOPT, with move blocking; every candidate plan is scored by simulating the
  plant's own integrator (:func:`plan_value`) and the better one is kept.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from hoflon_cli.config import require
from hoflon_cli.errors import HoflonError
from hoflon_cli.plants.base import SafetyLimits

if TYPE_CHECKING:
    from hoflon_cli.plants.base import Plant, PlantSpec

__all__ = [
    "ORACLE_LABEL",
    "ORACLE_LOG_COLUMNS",
    "OracleConfig",
    "PlanResult",
    "window_length",
    "plan_value",
    "shifted_plan",
    "initial_plan",
    "move_limits",
    "CollocationPlanner",
    "VIOLATION_PENALTY",
    "MOVE_LIMIT_WEIGHT",
]


ORACLE_LABEL = "Oracle (true model, safety limits kept; not available on a real plant)"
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
    honour_limits: bool = True
    """Keep the plant's safety limits (docs/method.md §12): a ceiling on a measurement is a
    bound of the NLP's states and a penalty on simulated plans, a move limit a penalty in the
    shooting objective and a rate limit on the applied action. False: the unconstrained
    oracle of the paper's comparison (``oracle-unconstrained``)."""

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
    """(c,) the reward's move part −Σ λ_j Δa_j² (zero when the plant has no move penalty)."""
    reward = plant.reward_function
    if not reward.has_moves:
        return np.zeros(len(a))
    return -reward.move_penalty(a - a_prev)


VIOLATION_PENALTY = 1e6
"""What a plan loses per step at which it crosses a safety limit the oracle honours."""

MOVE_LIMIT_WEIGHT = 1e3
"""Weight of the shooting oracle's squared excess over a move limit (scaled units). Chosen on 4
validation episodes of the paper machine (``benchmarks/bench_oracle_limits.py``): 1e3 and 1e5
keep every limit with the same reward (2 136.7), 1e3 in 6.8 s instead of 11.4 s; the rate limit
alone (weight 0) keeps them at 1 936.1; ignoring them gives 2 148.4 with 8 crossings per episode."""


def plan_value(
    plant: Plant,
    x: np.ndarray,
    plans: np.ndarray,
    prev_action: np.ndarray | None,
    limits: SafetyLimits | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Score candidate plans with the plant's own simulator and reward (noise-free outputs).

    Args:
        plant: The true plant (its ``transition``, ``state_to_observation``, ``metric``,
            ``reward``).
        x: (n_x,) true state x_k.
        plans: (c, n, n_act) candidate windows a_k … a_{k+n−1}.
        prev_action: a_{k−1} (None at k = 0: no move term for a_k).
        limits: Safety limits the plan must keep: every predicted step that crosses one costs
            :data:`VIOLATION_PENALTY`.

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
    if limits is not None and (limits.ceilings or limits.floors):
        observed = plant.state_to_observation(states.reshape(c * n, -1)).reshape(c, n, -1)
        crossed = limits.violations(plant.spec, observed, plans)
        values = values - VIOLATION_PENALTY * crossed.sum(axis=1)
    return values, states


def shifted_plan(plan: np.ndarray | None, n: int, fallback: np.ndarray) -> np.ndarray:
    """The previous plan advanced one step, cut or padded (repeating its last action) to n."""
    if plan is None or len(plan) < 2:
        base = np.tile(fallback if plan is None else plan[-1], (max(n, 1), 1))
        return base[:n]
    tail = plan[1:]
    if len(tail) >= n:
        return tail[:n].copy()
    return np.vstack([tail, np.tile(tail[-1], (n - len(tail), 1))])


def _move_weights(plant: Plant) -> np.ndarray:
    """(n_act,) λ_j of the plant's move penalty (zeros without one)."""
    weights = np.zeros(plant.spec.n_actions)
    reward = plant.reward_function
    if reward.has_moves:
        weights[:] = reward.move_weights  # one weight broadcasts to every action
    return weights


def move_limits(spec: PlantSpec, limits: SafetyLimits) -> np.ndarray | None:
    """(n_act,) each action's move limit per step in scaled units (inf where none), or None."""
    if not limits.move_limits:
        return None
    return np.array(
        [limits.move_limits.get(a.name, np.inf) / a.scale for a in spec.actions], dtype=float
    )


def initial_plan(spec: PlantSpec, config: OracleConfig) -> np.ndarray:
    """The cold-start constant action: ``config.initial_plan`` or the middle of the box."""
    from hoflon_cli.control.decision import constant_action

    return constant_action(spec, config.initial_plan, "initial_plan")


# ------------------------------------------------------------------------ collocation models


def _blocks(n: int, free_steps: int, block_steps: int) -> np.ndarray:
    """(n,) input index of every window step: ``free_steps`` single steps, then blocks."""
    out: list[int] = []
    index = 0
    while len(out) < n:
        width = 1 if len(out) < free_steps else block_steps
        out.extend([index] * width)
        index += 1
    return np.asarray(out[:n], dtype=np.int64)


class CollocationPlanner:
    """Receding-horizon NMPC of a nonlinear plant: Radau collocation in CasADi, IPOPT, move
    blocking.

    The plant's collocation model (e.g. :class:`~hoflon_cli.plants.poly.CSTRCollocation`)
    supplies the physical equations, the NLP's state normalisation ``z = (x − shift)/scale``
    and bounds, and the noise-free tracked outputs. The window's inputs are piecewise constant
    per step and shared within blocks (:func:`_blocks`). One NLP is built per window length and
    cached.
    """

    label = "oracle: NMPC, Radau collocation (CasADi) + IPOPT"
    """How a rollout's manifest names the solver."""

    def __init__(
        self, plant: Plant, config: OracleConfig, model: Any, limits: SafetyLimits | None = None
    ) -> None:
        self.plant = plant
        self.config = config
        self.limits = limits or SafetyLimits()
        self.model = (
            model.bounded(self.limits) if self.limits.ceilings or self.limits.floors else model
        )
        self.n_steps = plant.n_steps
        self.low, self.high = plant.spec.action_low, plant.spec.action_high
        self.setpoint = tuple(float(v) for v in plant.spec.setpoint)
        self.reward = plant.reward_function
        self.sigma = float(self.reward.sigma)
        self.lambdas = _move_weights(plant)
        self._solvers: dict[int, Any] = {}

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_solvers"] = {}  # CasADi functions are rebuilt where the planner runs
        return state

    def _scaled_to_z(self, xs: np.ndarray) -> np.ndarray:
        return self.model.to_nlp(xs)

    def _nlp(self, n: int) -> dict[str, Any]:
        """The NLP (solver, bounds, layout) of an n-step window, built once."""
        if n in self._solvers:
            return self._solvers[n]
        try:
            import casadi as ca
        except ImportError:
            raise HoflonError("the collocation oracle needs CasADi: pip install casadi") from None

        cfg, model = self.config, self.model
        n_x, n_u = len(model.nlp_scale), self.plant.spec.n_actions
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

        z_s = ca.SX.sym("z", n_x)
        u_s = ca.SX.sym("u", n_u)
        x_phys = z_s * model.nlp_scale + model.nlp_shift
        rhs = ca.vertcat(*model.physical_rhs(x_phys, u_s, ca.exp)) / model.nlp_scale
        f = ca.Function("f", [z_s, u_s], [rhs])

        z0 = ca.SX.sym("z0", n_x)
        sigma = ca.SX.sym("sigma")
        a_prev = ca.SX.sym("a_prev", n_u)
        has_prev = ca.SX.sym("has_prev")
        u = ca.SX.sym("U", n_u, n_blocks)
        zc = ca.SX.sym("Zc", n_x, n * n_fe * d)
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
        cost = 0  # −J: the reward of every predicted step, negated
        prev_m = None
        for z in ends:
            errors = [sp - y for sp, y in zip(self.setpoint, model.tracked(z), strict=True)]
            m = self.reward.metric_of(errors)
            cost -= self.reward.proximity(m, sigma=sigma, exp=ca.exp)
            cost -= self.reward.progress(prev_m if prev_m is not None else 0.0, m)
            prev_m = m
        if np.any(self.lambdas != 0.0):
            ref = a_prev
            for j in range(n):
                uj = u[:, int(block_of[j])]
                du = uj - ref
                weight = has_prev if j == 0 else 1.0
                cost += weight * sum(self.lambdas[i] * du[i] * du[i] for i in range(n_u))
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
        solver = ca.nlpsol("oracle_collocation", "ipopt", nlp, opts)
        z_low, z_high = model.nlp_low, model.nlp_high
        entry = {
            "solver": solver,
            "n_blocks": n_blocks,
            "block_of": block_of,
            "lbx": np.concatenate([np.tile(self.low, n_blocks), np.tile(z_low, n * n_fe * d)]),
            "ubx": np.concatenate([np.tile(self.high, n_blocks), np.tile(z_high, n * n_fe * d)]),
            "n_g": n_x * n * n_fe * d,
        }
        self._solvers[n] = entry
        return entry

    def _guess(self, x: np.ndarray, plan: np.ndarray, states: np.ndarray, nlp: dict) -> np.ndarray:
        """Initial NLP point: block inputs from ``plan``, collocation states from ``states``."""
        cfg = self.config
        d, n_fe = cfg.degree, cfg.elements
        block_of = nlp["block_of"]
        u0 = np.zeros((nlp["n_blocks"], self.plant.spec.n_actions))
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
            [z0, [sigma], prev if prev is not None else np.zeros(len(self.low)), [prev is not None]]
        )
        sol = nlp["solver"](x0=guess, p=params, lbx=nlp["lbx"], ubx=nlp["ubx"], lbg=0.0, ubg=0.0)
        return np.asarray(sol["x"]).reshape(-1)

    def _constant_plans(self, n: int) -> np.ndarray:
        """(c, n, n_act) constant plans on a ``start_grid``-per-axis grid of the box."""
        g = self.config.start_grid
        if g == 0:
            return np.zeros((0, n, len(self.low)))
        axes = [np.linspace(lo, hi, g) for lo, hi in zip(self.low, self.high, strict=True)]
        points = np.array(np.meshgrid(*axes, indexing="ij")).reshape(len(axes), -1).T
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
        """IPOPT from ``plan`` (its simulated ``states``); returns the clipped (n, n_act) plan."""
        guess = self._guess(x, plan, states, nlp)
        z0 = self._scaled_to_z(x)
        sigmas = list(self.config.sigma_continuation) if continuation else []
        for sigma in [*sigmas, self.sigma]:
            guess = self._solve(nlp, guess, z0, sigma, prev)
        n_u = len(self.low)
        blocks = guess[: n_u * nlp["n_blocks"]].reshape(nlp["n_blocks"], n_u)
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
        fallback = initial_plan(self.plant.spec, cfg) if prev is None else prev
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
        values, states = plan_value(self.plant, x, candidates, prev, self.limits)
        order = [1]  # the blocked warm (or initial) plan first
        constants = 2 + np.argsort(-values[2:], kind="stable")
        if cold:
            order += [int(i) for i in constants[: max(cfg.cold_starts - 1, 0)]]
        elif len(constants) and values[constants[0]] > max(values[0], values[1]):
            order.append(int(constants[0]))
        continuation = cold or cfg.continuation_every_step
        solved = [self._ipopt(nlp, x, candidates[i], states[i], prev, continuation) for i in order]
        solved_values, _ = plan_value(self.plant, x, np.stack(solved), prev, self.limits)
        best = int(np.argmax(solved_values))
        best_start = int(np.argmax(values[:2]))
        if cold or solved_values[best] >= values[best_start]:
            return PlanResult(solved[best], float(solved_values[best]), 0)
        return PlanResult(candidates[best_start], float(values[best_start]), 1)
