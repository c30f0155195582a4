"""Decision-time optimisers of the HOFLON objective (docs/method.md §6).

Both solvers maximise J_i(a) of a :class:`~hoflon_cli.control.objective.StepProblem` for every
lockstep episode i, starting from a warm start a_{k−1}, and return actions inside the box.

* :class:`BatchedSolver` (the default): scores batches of candidate actions for all episodes
  with one critic prediction and one AAE pass per round. An XGBoost critic is piecewise
  constant on the grid of its split thresholds, which are quantiles of the training data; the
  search therefore runs in threshold-rank coordinates (:class:`ActionWarp`), so the sliver the
  data occupy (poly u_Tc ≈ 0.50–0.54 of [0, 1]) is resolved cell by cell, and finishes with an
  AAE-only polish inside the winning cell.
* :class:`PortfolioSolver`: the authors' portfolio (Nelder–Mead, Powell, DIRECT from scipy),
  calling the models one candidate at a time; the speed baseline.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np

from hoflon_cli.control.config import BatchedSolverConfig, ControlConfig, PortfolioConfig
from hoflon_cli.control.lines import float32_cell_range
from hoflon_cli.control.objective import ObjectiveTerms, StepProblem

__all__ = [
    "SolveResult",
    "BatchedSolver",
    "PortfolioSolver",
    "make_solver",
    "unit_pattern",
    "line_pattern",
    "ActionWarp",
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


class ActionWarp:
    """A monotone piecewise-linear map between search coordinates z ∈ [0, 1]^d and actions.

    Knot j of action i sits at z = j/(K_i + 1): with the critic's split thresholds as knots
    (``hoflon_cli.control.objective.critic_action_knots``) every interval between consecutive thresholds — a cell on
    which the tree-ensemble critic is constant along that action — gets the same width in z.
    The split thresholds of a ``hist`` booster are quantiles of the training data, so z is close
    to the data's rank: a uniform pattern in z puts candidates where the data are (poly: most of
    them in the sliver u_Tc ≈ 0.50–0.54) and none are wasted inside one cell. Without knots the
    map is the affine map of the box onto [0, 1]^d.

    Args:
        low, high: (d,) action bounds.
        knots: Optional per-action sorted interior breakpoints (values outside the box ignored).
    """

    def __init__(
        self, low: np.ndarray, high: np.ndarray, knots: Sequence[np.ndarray] | None = None
    ) -> None:
        self.low = np.asarray(low, dtype=np.float64)
        self.high = np.asarray(high, dtype=np.float64)
        self._x: list[np.ndarray] = []
        self._z: list[np.ndarray] = []
        for j in range(len(self.low)):
            inner = np.zeros(0)
            if knots is not None:
                values = np.unique(np.asarray(knots[j], dtype=np.float64))
                inner = values[(values > self.low[j]) & (values < self.high[j])]
            x = np.concatenate([[self.low[j]], inner, [self.high[j]]])
            self._x.append(x)
            self._z.append(np.linspace(0.0, 1.0, len(x)))
        # cell edges as a float32-comparing tree ensemble sees them (x is in the cell of
        # t_{c-1} <= float32(x) < t_c); None without knots
        self._edges = None
        self._ranges: list[tuple[np.ndarray, np.ndarray]] = []
        if knots is not None:
            self._edges = [np.unique(np.asarray(k, dtype=np.float32)) for k in knots]
            # every cell's float64 range, computed once (the cells are fixed): looked up per call
            self._ranges = [float32_cell_range(e, np.arange(len(e) + 1)) for e in self._edges]

    @property
    def n_cells(self) -> tuple[int, ...]:
        """Number of intervals along each action."""
        return tuple(len(x) - 1 for x in self._x)

    def to_action(self, z: np.ndarray) -> np.ndarray:
        """Actions of search points z (any leading shape, last axis d); z is clipped to [0, 1]."""
        z = np.clip(z, 0.0, 1.0)
        out = np.empty_like(z)
        for j, (x, knots) in enumerate(zip(self._x, self._z, strict=True)):
            out[..., j] = np.interp(z[..., j], knots, x)
        return np.clip(out, self.low, self.high)

    def project_into_cells(self, points: np.ndarray, cells_of: np.ndarray) -> np.ndarray:
        """The points of the box nearest to ``points`` inside the critic cells of ``cells_of``.

        Inside one cell a tree-ensemble critic is constant, so when the best candidate's cell is
        known the move penalty is smallest at a_{k−1} projected onto that cell. Without knots
        the cells are the whole box. Shapes (..., d).
        """
        points, cells_of = np.broadcast_arrays(
            np.asarray(points, dtype=np.float64), np.asarray(cells_of, dtype=np.float64)
        )
        if self._edges is None:
            return np.clip(points, self.low, self.high)
        out = np.empty_like(points)
        for j, edges in enumerate(self._edges):
            values = cells_of[..., j].astype(np.float32)
            c = np.searchsorted(edges, values, side="right")
            lower, upper = self._ranges[j]
            out[..., j] = np.clip(points[..., j], lower[c], upper[c])
        return np.clip(out, self.low, self.high)

    @property
    def has_cells(self) -> bool:
        """Whether the warp knows the critic's cells (it was given knots)."""
        return self._edges is not None

    def cell_box(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Inner box of each action's critic cell, as (lower, upper) arrays of shape (n, d).

        Every point of the box shares the cell (the count of thresholds at or below its float32
        value) and the bound flags of ``actions``: an action on a bound stays there, one inside
        the box stays strictly inside. Requires knots.
        """
        if self._edges is None:
            raise ValueError("cell_box needs the critic's knots")
        a = np.asarray(actions, dtype=np.float64)
        lower, upper = np.empty_like(a), np.empty_like(a)
        for j, edges in enumerate(self._edges):
            c = np.searchsorted(edges, a[:, j].astype(np.float32), side="right")
            lo, hi = self._ranges[j][0][c], self._ranges[j][1][c]
            inside_low = np.nextafter(self.low[j], np.inf)
            inside_high = np.nextafter(self.high[j], -np.inf)
            on_bound = (a[:, j] <= self.low[j]) | (a[:, j] >= self.high[j])
            lower[:, j] = np.where(on_bound, a[:, j], np.maximum(lo, inside_low))
            upper[:, j] = np.where(on_bound, a[:, j], np.minimum(hi, inside_high))
        return lower, upper

    def to_search(self, actions: np.ndarray) -> np.ndarray:
        """Search points of actions (inverse of :meth:`to_action` inside the box)."""
        a = np.asarray(actions, dtype=np.float64)
        out = np.empty_like(a)
        for j, (x, knots) in enumerate(zip(self._x, self._z, strict=True)):
            out[..., j] = np.interp(a[..., j], x, knots)
        return out


class BatchedSolver:
    """Batched multi-scale candidate search with per-action adaptive refinement.

    The search runs in the coordinates z of an :class:`ActionWarp` (the critic's split
    thresholds spread evenly, or the plain box). Every round is ONE ``problem.evaluate`` call
    for all lockstep episodes (one critic prediction, one AAE pass).

    * Round 0: the warm start, a fixed global set, the warm start with one action pushed onto
      each bound, multi-scale line scans through the warm start (each action moved alone by
      ``line_radius``·2^−t, t = 0 … line_steps−1) and clouds of joint moves.
    * Refinement: ``refine_starts`` searches start from the best round-0 candidates. Each round
      scores, per start, the combined move (the sum of the last round's best improving
      single-action moves), line scans with per-action radii, a small cloud, and a_{k−1}
      projected onto the start's best critic cell (same Q̂, least move). An action's radius
      becomes twice its last improving move, or shrinks by ``refine_shrink``, so each action
      finds its own scale.
    * Polish (with the critic's cells only): pattern search of φ_lat and the move penalty
      inside the winner's cell, where Q̂ is constant, calling the AAE only.

    Ties keep the earlier candidate, so the warm start wins when nothing is better.

    Args:
        config: Candidate counts, radii and refinement settings.
        low, high: (n_act,) action bounds.
        knots: Optional per-action breakpoints for the warp (``objective.critic_action_knots``).
    """

    name = "batched"

    def __init__(
        self,
        config: BatchedSolverConfig,
        low: np.ndarray,
        high: np.ndarray,
        knots: Sequence[np.ndarray] | None = None,
    ) -> None:
        self.config = config
        self.low = np.asarray(low, dtype=np.float64)
        self.high = np.asarray(high, dtype=np.float64)
        self.warp = ActionWarp(self.low, self.high, knots)
        dim = len(self.low)
        self.dim = dim
        seed = config.pattern_seed
        self._global = (unit_pattern(config.global_points, dim, seed) + 1) / 2
        self._line = line_pattern(dim, config.line_steps)
        self._refine_line = line_pattern(dim, config.refine_line_steps)
        self._polish_line = line_pattern(dim, config.polish_steps)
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
        per_start = 2 + len(self._refine_line) + c.refine_cloud_points
        # the line searches' ends, scored with the critic (the lines themselves read the trees)
        lines = (2 if c.line_from_previous else 1) if c.line_rounds and self.warp.has_cells else 0
        return first + c.refine_rounds * max(1, c.refine_starts) * per_start + lines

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
        warp = self.warp
        z_start = np.clip(warp.to_search(start), 0.0, 1.0)
        radius = np.full((n, dim), config.line_radius)  # per episode and action, in z

        # round 0: global set, bound moves, line scans and clouds around the warm start
        bounds = np.repeat(z_start[:, None, :], 2 * dim, axis=1)
        for j in range(dim):
            bounds[:, j, j] = 0.0
            bounds[:, dim + j, j] = 1.0
        parts = [
            z_start[:, None, :],
            np.broadcast_to(self._global, (n, *self._global.shape)),
            bounds,
        ]
        line_at = 1 + len(self._global) + 2 * dim
        parts.append(z_start[:, None, :] + radius[:, None, :] * self._line[None])
        parts += [z_start[:, None, :] + cloud[None] for cloud in self._clouds]
        z = np.clip(np.concatenate(parts, axis=1), 0.0, 1.0)
        candidates = warp.to_action(z)
        candidates[:, 0] = start  # exactly the warm start, whatever the warp's rounding
        terms = problem.evaluate(candidates)
        start_terms = terms.take((rows, 0))
        total = terms.total
        n_evaluations = np.full(n, candidates.shape[1], dtype=np.int64)
        moves, improves = self._best_moves(
            self._line, total[:, line_at : line_at + len(self._line)], total[:, 0]
        )
        # refinement starts: the k best round-0 candidates (the best first; stable on ties)
        k = max(1, min(config.refine_starts, candidates.shape[1]))
        order = np.argsort(-total, axis=1, kind="stable")[:, :k]  # (n, k)
        best_z = np.take_along_axis(z, order[:, :, None], axis=1)  # (n, k, d)
        best_action = np.take_along_axis(candidates, order[:, :, None], axis=1)
        best_value = np.take_along_axis(total, order, axis=1)  # (n, k)
        best_terms = terms.take((rows[:, None], order))
        step = np.where(improves, 2.0 * np.abs(radius * moves), radius * config.refine_shrink)
        radius = np.repeat(step[:, None, :], k, axis=1)  # (n, k, d)
        combined = np.repeat(z_start[:, None, :], k, axis=1)
        combined[:, 0] = z_start + config.line_radius * moves  # the line scans' joint move

        previous = problem.previous
        n_line = len(self._refine_line)
        for cloud in self._refine_clouds:
            centre = best_z
            parts = [
                combined[:, :, None, :],
                centre[:, :, None, :] + radius[:, :, None, :] * self._refine_line[None, None],
                centre[:, :, None, :] + radius[:, :, None, :] * cloud[None, None],
            ]
            z = np.clip(np.concatenate(parts, axis=2), 0.0, 1.0)  # (n, k, m, d)
            # plus a_{k-1} projected onto each start's best cell: same critic value, least move
            projected = warp.project_into_cells(previous[:, None, :], best_action)
            z = np.concatenate([z, warp.to_search(projected)[:, :, None, :]], axis=2)
            candidates = warp.to_action(z)
            candidates[:, :, -1] = projected
            m = z.shape[2]
            terms = problem.evaluate(candidates.reshape(n, k * m, dim))
            total = terms.total.reshape(n, k, m)
            line_values = total[:, :, 1 : 1 + n_line].reshape(n * k, n_line)
            moves, improves = self._best_moves(
                self._refine_line, line_values, best_value.reshape(n * k)
            )
            moves, improves = moves.reshape(n, k, dim), improves.reshape(n, k, dim)
            combined = centre + radius * moves
            radius = np.where(improves, 2.0 * np.abs(radius * moves), radius * config.refine_shrink)
            index = np.argmax(total, axis=2)  # (n, k)
            value = np.take_along_axis(total, index[:, :, None], axis=2)[:, :, 0]
            better = value > best_value
            at = index[:, :, None, None]
            best_z = np.where(
                better[:, :, None], np.take_along_axis(z, at, axis=2)[:, :, 0], best_z
            )
            chosen = np.take_along_axis(candidates, at, axis=2)[:, :, 0]
            best_action = np.where(better[:, :, None], chosen, best_action)
            best_value = np.where(better, value, best_value)
            flat_index = np.arange(k)[None, :] * m + index
            best_terms = _select(better, terms.take((rows[:, None], flat_index)), best_terms)
            n_evaluations += k * m
        winner = np.argmax(best_value, axis=1)  # the earliest start on ties
        action, value = best_action[rows, winner], best_value[rows, winner]
        terms_at = best_terms.take((rows, winner))
        if config.line_rounds and warp.has_cells and problem.has_lines:
            action, value, terms_at, extra = self._line_searches(
                problem, (action, value, terms_at), (start, start_terms)
            )
            n_evaluations += extra
        if config.polish_rounds and warp.has_cells:
            action, terms_at, extra = self._polish(problem, action, value, terms_at)
            n_evaluations += extra
        return SolveResult(action, terms_at, n_evaluations)

    def _line_search(
        self, problem: StepProblem, action: np.ndarray, value: np.ndarray, terms: ObjectiveTerms
    ) -> tuple[np.ndarray, np.ndarray, ObjectiveTerms, int]:
        """Exact coordinate line searches on the critic's grid (Gauss–Seidel over the actions).

        For each action in turn, Q̂ at every critic cell along it comes from the trees at once
        (:meth:`StepProblem.critic_line`) and φ_lat from one AAE pass; the action moves to the
        best cell (each cell's point nearest a_{k−1}) when that beats the current value. This is
        Powell's coordinate search made exact and global along each line, without a critic
        call: the values from the trees equal the critic's up to float32 rounding, and
        :meth:`_line_searches` re-scores the ends with the critic itself. Only the cells that
        could beat the current value with φ_lat = 0 go to the AAE.

        Returns:
            The ends, their estimated values and terms, and the cells scored per episode.
        """
        spent = 0
        for _ in range(self.config.line_rounds):
            for axis in range(self.dim):
                candidates, estimate, valid = problem.critic_line(action, terms.q_hat, axis)
                trial = problem.evaluate_in_cell(candidates, estimate, beat=value, only=valid)
                spent += candidates.shape[1]
                action, value, terms = _keep_best(
                    candidates, trial.total, trial, action, value, terms
                )
        return action, value, terms, spent

    def _line_searches(
        self,
        problem: StepProblem,
        found: tuple[np.ndarray, np.ndarray, ObjectiveTerms],
        start: tuple[np.ndarray, ObjectiveTerms],
    ) -> tuple[np.ndarray, np.ndarray, ObjectiveTerms, int]:
        """Line searches from the refined action (and from a_{k−1}), re-scored in one call.

        With ``line_from_previous`` the two searches run as 2n episodes of one problem. Their
        ends are then scored with the critic and the AAE in one call, and each episode keeps
        the best of the refined action and the ends (the refined action on ties), so float32
        rounding in the trees' values can never make the result worse.
        """
        action, value, terms = found
        n = len(action)
        starts = [(action, value, terms)]
        if self.config.line_from_previous:
            starts.append((start[0], start[1].total, start[1]))
        k = len(starts)
        pool = problem if k == 1 else problem.subset(np.tile(np.arange(n), k))
        ends, _, _, spent = self._line_search(
            pool,
            np.concatenate([s[0] for s in starts]),
            np.concatenate([s[1] for s in starts]),
            _concatenate([s[2] for s in starts]),
        )
        if pool is not problem:
            problem.absorb_counts(pool)
        ends = ends.reshape(k, n, self.dim).transpose(1, 0, 2)  # (n, k, d)
        scored = problem.evaluate(ends)
        action, value, terms = _keep_best(ends, scored.total, scored, action, value, terms)
        return action, value, terms, k * (spent + 1)

    def _polish(
        self, problem: StepProblem, action: np.ndarray, value: np.ndarray, terms: ObjectiveTerms
    ) -> tuple[np.ndarray, ObjectiveTerms, int]:
        """Optimise the smooth terms inside the winner's critic cell (the AAE only).

        Inside one cell (same bound flags) the critic is constant, so only φ_lat and the move
        penalty change: a pattern search over the cell's inner box needs no critic call (and
        candidates whose move penalty alone rules them out need no AAE row).
        """
        n, dim = action.shape
        lower, upper = self.warp.cell_box(action)
        half = (upper - lower) / 2
        pattern = self._polish_line
        spent = 0
        for _ in range(self.config.polish_rounds):
            candidates = np.clip(
                action[:, None, :] + half[:, None, :] * pattern[None],
                lower[:, None],
                upper[:, None],
            )
            trial = problem.evaluate_in_cell(candidates, terms.q_hat, beat=value)
            spent += candidates.shape[1]
            total = trial.total
            moves, improves = self._best_moves(pattern, total, value)
            action, value, terms = _keep_best(candidates, total, trial, action, value, terms)
            half = np.where(improves, 2.0 * np.abs(half * moves), half * 0.5)
        return action, terms, spent


_TERM_NAMES = tuple(f.name for f in fields(ObjectiveTerms))


def _keep_best(
    candidates: np.ndarray,
    total: np.ndarray,
    trial: ObjectiveTerms,
    action: np.ndarray,
    value: np.ndarray,
    terms: ObjectiveTerms,
) -> tuple[np.ndarray, np.ndarray, ObjectiveTerms]:
    """Each episode's best candidate (the earliest on ties) where it beats ``value``.

    Args:
        candidates: (n, m, d) candidates, ``total`` (n, m) their objective, ``trial`` their terms.
        action, value, terms: The current (n, d) actions, (n,) values and terms.
    """
    rows = np.arange(len(value))
    index = np.argmax(total, axis=1)
    better = total[rows, index] > value
    return (
        np.where(better[:, None], candidates[rows, index], action),
        np.where(better, total[rows, index], value),
        _select(better, trial.take((rows, index)), terms),
    )


def _concatenate(parts: Sequence[ObjectiveTerms]) -> ObjectiveTerms:
    """Terms of several batches of episodes, one after the other (arrays of shape (n_i,))."""
    return ObjectiveTerms(
        *(np.concatenate([getattr(p, name) for p in parts]) for name in _TERM_NAMES)
    )


def _select(mask: np.ndarray, a: ObjectiveTerms, b: ObjectiveTerms) -> ObjectiveTerms:
    """Terms of ``a`` where ``mask`` else of ``b`` (arrays of shape (n,))."""
    return ObjectiveTerms(
        *(np.where(mask, getattr(a, name), getattr(b, name)) for name in _TERM_NAMES)
    )


class PortfolioSolver:
    """The authors' portfolio: Nelder–Mead, Powell and DIRECT, one model call per candidate.

    Poly (docs/method.md §6): Nelder–Mead maxiter 250 with its result clipped, Powell with bounds maxiter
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
    config: ControlConfig,
    low: np.ndarray,
    high: np.ndarray,
    knots: Sequence[np.ndarray] | None = None,
) -> BatchedSolver | PortfolioSolver:
    """The solver named by ``config.solver`` (``knots``: the batched solver's warp)."""
    if config.solver == "portfolio":
        return PortfolioSolver(config.portfolio, low, high)
    return BatchedSolver(config.batched, low, high, knots)
