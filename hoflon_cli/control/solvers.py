"""Decision-time optimisers of the HOFLON objective (SPEC 6).

Both solvers maximise J_i(a) of a :class:`~hoflon_cli.control.objective.StepProblem` for every
lockstep episode i, starting from a warm start a_{k−1}, and return actions inside the box.

* :class:`BatchedSolver` (the default): scores batches of candidate actions for all episodes
  with one critic prediction and one AAE pass per batch. Round 0 scans a fixed global set, the
  warm start, its projections onto the bounds and nested local sets around it (the data often
  occupy a sliver of the box, e.g. poly u_Tc ≈ 0.50–0.54 of [0, 1], so the local sets must resolve
  that scale); each further round samples around the best candidate so far with a radius tied to
  the spacing of the set that candidate came from, shrinking round by round.
* :class:`PortfolioSolver`: the authors' portfolio (Nelder–Mead, Powell, DIRECT from scipy),
  calling the models one candidate at a time; the speed baseline.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hoflon_cli.control.config import BatchedSolverConfig, ControlConfig, PortfolioConfig
from hoflon_cli.control.objective import ObjectiveTerms, StepProblem

__all__ = ["SolveResult", "BatchedSolver", "PortfolioSolver", "make_solver", "unit_pattern"]


@dataclass(frozen=True)
class SolveResult:
    """The chosen actions of N episodes and the objective's terms there."""

    actions: np.ndarray
    """(n, n_act) chosen actions, inside the bounds."""
    terms: ObjectiveTerms
    """Terms at the chosen actions, arrays of shape (n,)."""
    n_evaluations: np.ndarray
    """(n,) objective evaluations spent on each episode."""


def unit_pattern(n_points: int, dim: int, seed: int, *, axes: bool = True) -> np.ndarray:
    """A fixed set of ``n_points`` offsets in [−1, 1]^dim.

    The first 2·dim points are the axis moves ±e_j (when ``axes`` and there is room): an XGBoost
    critic is piecewise constant along each action, so moving one action alone matters. The
    rest is a scrambled Halton sequence (deterministic for ``seed``).
    """
    from scipy.stats import qmc

    if n_points <= 0:
        return np.zeros((0, dim))
    parts = []
    n_axes = 0
    if axes and n_points >= 2 * dim:
        eye = np.eye(dim)
        parts.append(np.concatenate([eye, -eye]))
        n_axes = 2 * dim
    rest = n_points - n_axes
    if rest > 0:
        halton = qmc.Halton(dim, scramble=True, seed=np.random.default_rng(seed))
        parts.append(2.0 * halton.random(rest) - 1.0)
    return np.concatenate(parts)


class BatchedSolver:
    """Batched multi-scale candidate search with shrinking local refinement.

    Args:
        config: Candidate counts, radii and refinement settings.
        low, high: (n_act,) action bounds.
    """

    name = "batched"

    def __init__(self, config: BatchedSolverConfig, low: np.ndarray, high: np.ndarray) -> None:
        self.config = config
        self.low = np.asarray(low, dtype=np.float64)
        self.high = np.asarray(high, dtype=np.float64)
        self.width = self.high - self.low
        dim = len(self.low)
        self.dim = dim
        seed = config.pattern_seed
        g = config.global_points
        self._global = self.low + self.width * (unit_pattern(g, dim, seed, axes=False) + 1) / 2
        self._global_spacing = 1.0 / max(g, 1) ** (1.0 / dim)
        # one pattern per local radius (distinct Halton streams), one per refinement round
        self._local = [
            unit_pattern(config.local_points, dim, seed + 1 + i) for i in range(len(config.local_radii))
        ]
        self._local_spacing = [
            2.0 * r / max(config.local_points, 1) ** (1.0 / dim) for r in config.local_radii
        ]
        self._refine = [
            unit_pattern(config.refine_points, dim, seed + 101 + j)
            for j in range(config.refine_rounds)
        ]

    @property
    def rows_per_step(self) -> int:
        """Candidates scored per episode and step."""
        c = self.config
        return (
            1
            + c.global_points
            + 2 * self.dim
            + c.local_points * len(c.local_radii)
            + c.refine_points * c.refine_rounds
        )

    def _first_round(self, start: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Round-0 candidates (n, m, d) and their neighbourhood spacing (m,) in box fractions."""
        n, dim = start.shape
        parts = [start[:, None, :]]
        spacing = [min(self._local_spacing, default=self._global_spacing)]
        if len(self._global):
            parts.append(np.broadcast_to(self._global, (n, *self._global.shape)))
            spacing += [self._global_spacing] * len(self._global)
        # the warm start with one action pushed onto each of its bounds
        bounds = np.repeat(start[:, None, :], 2 * dim, axis=1)
        for j in range(dim):
            bounds[:, j, j] = self.low[j]
            bounds[:, dim + j, j] = self.high[j]
        parts.append(bounds)
        spacing += [spacing[0]] * (2 * dim)
        for radius, pattern, gap in zip(
            self.config.local_radii, self._local, self._local_spacing, strict=True
        ):
            parts.append(start[:, None, :] + radius * self.width * pattern[None, :, :])
            spacing += [gap] * len(pattern)
        candidates = np.clip(np.concatenate(parts, axis=1), self.low, self.high)
        return candidates, np.asarray(spacing, dtype=np.float64)

    def solve(self, problem: StepProblem, start: np.ndarray) -> SolveResult:
        """Best candidate per episode (first one on ties; the warm start comes first).

        Args:
            problem: One step's objective for n episodes.
            start: (n, n_act) warm starts (a_{k−1}), inside the bounds.
        """
        start = np.clip(np.asarray(start, dtype=np.float64), self.low, self.high)
        n = len(start)
        rows = np.arange(n)
        candidates, spacing = self._first_round(start)
        terms = problem.evaluate(candidates)
        total = terms.total
        best = np.argmax(total, axis=1)
        best_action = candidates[rows, best]
        best_value = total[rows, best]
        best_terms = terms.take((rows, best))
        best_spacing = spacing[best]
        n_evaluations = np.full(n, candidates.shape[1], dtype=np.int64)
        for pattern in self._refine:
            radius = best_spacing[:, None, None] * self.width
            candidates = np.clip(
                best_action[:, None, :] + radius * pattern[None, :, :], self.low, self.high
            )
            terms = problem.evaluate(candidates)
            total = terms.total
            index = np.argmax(total, axis=1)
            value = total[rows, index]
            better = value > best_value
            best_action = np.where(better[:, None], candidates[rows, index], best_action)
            best_value = np.where(better, value, best_value)
            round_terms = terms.take((rows, index))
            best_terms = _select(better, round_terms, best_terms)
            # shrink either way: a failed round means the optimum is closer than the radius
            best_spacing = best_spacing * self.config.refine_shrink
            n_evaluations += candidates.shape[1]
        return SolveResult(best_action, best_terms, n_evaluations)


def _select(mask: np.ndarray, a: ObjectiveTerms, b: ObjectiveTerms) -> ObjectiveTerms:
    """Terms of ``a`` where ``mask`` else of ``b`` (arrays of shape (n,))."""
    return ObjectiveTerms(
        *(
            np.where(mask, getattr(a, name), getattr(b, name))
            for name in ("q_hat", "phi_lat", "move_sq", "value", "manifold", "move")
        )
    )


class PortfolioSolver:
    """The authors' portfolio: Nelder–Mead, Powell and DIRECT, one model call per candidate.

    Poly (SPEC 6): Nelder–Mead maxiter 250 with its result clipped, Powell with bounds maxiter
    250, DIRECT maxiter 40 eps 0.1. Paper machine: Nelder–Mead and Powell unbounded, maxiter 800,
    candidates clipped before evaluation. Each episode is solved on its own; the lowest −J at the
    clipped results wins (the first solver on ties).

    Args:
        config: Which methods and their limits.
        low, high: (n_act,) action bounds.
    """

    name = "portfolio"

    def __init__(self, config: PortfolioConfig, low: np.ndarray, high: np.ndarray) -> None:
        self.config = config
        self.low = np.asarray(low, dtype=np.float64)
        self.high = np.asarray(high, dtype=np.float64)

    def _candidates(self, problem: StepProblem, episode: int, start: np.ndarray) -> list:
        from scipy.optimize import Bounds, direct, minimize

        config = self.config
        low, high = self.low, self.high

        def cost(a: np.ndarray) -> float:
            if config.clip_during_search:
                a = np.clip(a, low, high)
            return -problem.evaluate_one(episode, a)

        found = []
        for method in config.methods:
            if method == "nelder-mead":
                result = minimize(cost, start, method="Nelder-Mead", options={"maxiter": config.maxiter})
            elif method == "powell":
                bounds = Bounds(low, high) if config.powell_bounded else None
                result = minimize(
                    cost, start, method="Powell", bounds=bounds, options={"maxiter": config.maxiter}
                )
            else:  # "direct" (validated by ControlConfig)
                result = direct(
                    cost,
                    list(zip(low, high, strict=True)),
                    maxiter=config.direct_maxiter,
                    eps=config.direct_eps,
                )
            found.append(np.clip(np.asarray(result.x, dtype=np.float64), low, high))
        return found

    def solve(self, problem: StepProblem, start: np.ndarray) -> SolveResult:
        """Run the portfolio for each episode; see the class docstring."""
        start = np.clip(np.asarray(start, dtype=np.float64), self.low, self.high)
        n = len(start)
        chosen = np.empty_like(start)
        n_evaluations = np.zeros(n, dtype=np.int64)
        for i in range(n):
            before = problem.n_rows
            found = self._candidates(problem, i, start[i])
            costs = [-problem.evaluate_one(i, a) for a in found]
            chosen[i] = found[int(np.argmin(costs))]
            n_evaluations[i] = problem.n_rows - before
        terms = problem.evaluate(chosen[:, None, :]).take((slice(None), 0))
        return SolveResult(chosen, terms, n_evaluations)


def make_solver(config: ControlConfig, low: np.ndarray, high: np.ndarray) -> BatchedSolver | PortfolioSolver:
    """The solver named by ``config.solver``."""
    if config.solver == "portfolio":
        return PortfolioSolver(config.portfolio, low, high)
    return BatchedSolver(config.batched, low, high)
