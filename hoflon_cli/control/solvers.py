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

__all__ = [
    "SolveResult",
    "BatchedSolver",
    "PortfolioSolver",
    "make_solver",
    "unit_pattern",
    "line_pattern",
]


@dataclass(frozen=True)
class SolveResult:
    """The chosen actions of N episodes and the objective's terms there."""

    actions: np.ndarray
    """(n, n_act) chosen actions, inside the bounds."""
    terms: ObjectiveTerms
    """Terms at the chosen actions, arrays of shape (n,)."""
    n_evaluations: np.ndarray
    """(n,) objective evaluations spent on each episode."""


def unit_pattern(n_points: int, dim: int, seed: int) -> np.ndarray:
    """A fixed scrambled Halton set of ``n_points`` offsets in [−1, 1]^dim (deterministic)."""
    from scipy.stats import qmc

    if n_points <= 0:
        return np.zeros((0, dim))
    halton = qmc.Halton(dim, scramble=True, seed=np.random.default_rng(seed))
    return 2.0 * halton.random(n_points) - 1.0


def line_pattern(dim: int, steps: int) -> np.ndarray:
    """Single-action moves ±2^−t·e_j, t = 0 … steps−1, shape (2·dim·steps, dim).

    Row order: action j, then step size t, then sign (+ before −). A tree-ensemble critic is
    piecewise constant with steps aligned to the axes, so moving one action alone at several
    scales — a batched version of Powell's coordinate line searches — finds narrow plateaus.
    """
    moves = np.zeros((dim, steps, 2, dim))
    for j in range(dim):
        for t in range(steps):
            moves[j, t, 0, j] = 2.0**-t
            moves[j, t, 1, j] = -(2.0**-t)
    return moves.reshape(dim * steps * 2, dim)


class BatchedSolver:
    """Batched multi-scale candidate search with per-action adaptive refinement.

    Round 0 scores, for every episode at once: the warm start, a fixed global set, the warm
    start with one action pushed onto each bound, multi-scale line scans through the warm start
    (each action moved alone by ``line_radius``·2^−t, t = 0 … line_steps−1) and clouds of joint
    moves. Each refinement round re-centres on the best candidate so far and scores the combined
    move (the sum of the previous round's best improving single-action moves), line scans with
    per-action radii, and a small cloud. An action's radius becomes twice its last improving
    move, or shrinks by ``refine_shrink`` when no move along it improved — so each action finds
    its own scale (poly: u_Tc needs ~1e−3, u_I ~1e−2). Ties keep the earlier candidate, so the
    warm start wins when nothing is better.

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
        self._global = (
            self.low + self.width * (unit_pattern(config.global_points, dim, seed) + 1) / 2
        )
        self._line = line_pattern(dim, config.line_steps)
        self._refine_line = line_pattern(dim, config.refine_line_steps)
        self._clouds = [
            radius * unit_pattern(config.cloud_points, dim, seed + 1 + i)
            for i, radius in enumerate(config.cloud_radii)
        ]
        self._refine_clouds = [
            unit_pattern(config.refine_cloud_points, dim, seed + 101 + r)
            for r in range(config.refine_rounds)
        ]

    @property
    def rows_per_step(self) -> int:
        """Candidates scored per episode and step."""
        c = self.config
        first = 1 + c.global_points + 2 * self.dim + len(self._line) + sum(map(len, self._clouds))
        return first + c.refine_rounds * (1 + len(self._refine_line) + c.refine_cloud_points)

    @staticmethod
    def _best_moves(
        pattern: np.ndarray, values: np.ndarray, reference: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Each action's best single-action move of a line scan and whether it improves.

        Args:
            pattern: (2·d·steps, d) unit moves (``line_pattern`` order).
            values: (n, 2·d·steps) objective at the scan.
            reference: (n,) the value to beat.

        Returns:
            (n, d) unit move size along each action (0 where none improves) and the (n, d) mask.
        """
        n = len(values)
        dim = pattern.shape[1]
        per_action = values.reshape(n, dim, -1)
        index = np.argmax(per_action, axis=2)
        best = np.take_along_axis(per_action, index[:, :, None], axis=2)[:, :, 0]
        improves = best > reference[:, None]
        units = pattern.reshape(dim, -1, dim)[np.arange(dim)[None, :], index]  # (n, d, d)
        size = np.einsum("ndd->nd", units)  # move of action j along itself
        return np.where(improves, size, 0.0), improves

    def solve(self, problem: StepProblem, start: np.ndarray) -> SolveResult:
        """Best candidate per episode (the earliest on ties; the warm start comes first).

        Args:
            problem: One step's objective for n episodes.
            start: (n, n_act) warm starts (a_{k−1}).
        """
        start = np.clip(np.asarray(start, dtype=np.float64), self.low, self.high)
        n, dim = start.shape
        rows = np.arange(n)
        config = self.config
        radius = np.tile(config.line_radius * self.width, (n, 1))  # per episode and action

        # round 0: global set, bound moves, line scans and clouds around the warm start
        bounds = np.repeat(start[:, None, :], 2 * dim, axis=1)
        for j in range(dim):
            bounds[:, j, j] = self.low[j]
            bounds[:, dim + j, j] = self.high[j]
        parts = [start[:, None, :], np.broadcast_to(self._global, (n, *self._global.shape)), bounds]
        line_at = 1 + len(self._global) + 2 * dim
        parts.append(start[:, None, :] + radius[:, None, :] * self._line[None])
        parts += [start[:, None, :] + self.width * cloud[None] for cloud in self._clouds]
        candidates = np.clip(np.concatenate(parts, axis=1), self.low, self.high)
        terms = problem.evaluate(candidates)
        total = terms.total
        index = np.argmax(total, axis=1)
        best_action = candidates[rows, index]
        best_value = total[rows, index]
        best_terms = terms.take((rows, index))
        moves, improves = self._best_moves(
            self._line, total[:, line_at : line_at + len(self._line)], total[:, 0]
        )
        combined = start + radius * moves
        radius = np.where(improves, 2.0 * np.abs(radius * moves), radius * config.refine_shrink)
        n_evaluations = np.full(n, candidates.shape[1], dtype=np.int64)

        for cloud in self._refine_clouds:
            centre = best_action
            parts = [
                combined[:, None, :],
                centre[:, None, :] + radius[:, None, :] * self._refine_line[None],
                centre[:, None, :] + radius[:, None, :] * cloud[None],
            ]
            candidates = np.clip(np.concatenate(parts, axis=1), self.low, self.high)
            terms = problem.evaluate(candidates)
            total = terms.total
            moves, improves = self._best_moves(
                self._refine_line, total[:, 1 : 1 + len(self._refine_line)], best_value
            )
            combined = centre + radius * moves
            radius = np.where(improves, 2.0 * np.abs(radius * moves), radius * config.refine_shrink)
            index = np.argmax(total, axis=1)
            value = total[rows, index]
            better = value > best_value
            best_action = np.where(better[:, None], candidates[rows, index], best_action)
            best_value = np.where(better, value, best_value)
            best_terms = _select(better, terms.take((rows, index)), best_terms)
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
                result = minimize(
                    cost, start, method="Nelder-Mead", options={"maxiter": config.maxiter}
                )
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


def make_solver(
    config: ControlConfig, low: np.ndarray, high: np.ndarray
) -> BatchedSolver | PortfolioSolver:
    """The solver named by ``config.solver``."""
    if config.solver == "portfolio":
        return PortfolioSolver(config.portfolio, low, high)
    return BatchedSolver(config.batched, low, high)
