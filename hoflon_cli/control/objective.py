"""The decision-time objective of HOFLON (docs/method.md §6) and the feature layout it is evaluated on.

At step k, with the state s_k, errors e_k and integrators I_k fixed::

    J(a) = w_Q·Q̂(s_k, e_k, I_k, a)/q_scale − w_AE·φ_lat(s_k, a)/φ_scale − w_dU·‖a − a_{k−1}‖²

:func:`objective_terms` is the pure arithmetic. :class:`Objective` holds the frozen models and
the feature layout; :meth:`Objective.problem` fixes one step's states for N lockstep episodes
and returns a :class:`StepProblem` whose :meth:`~StepProblem.evaluate` scores a batch of
candidate actions for all episodes with ONE critic prediction and ONE AAE pass.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from hoflon_cli.control.features import FeatureLayout, FeatureRows, model_features
from hoflon_cli.control.lines import ActionLattice, critic_lines
from hoflon_cli.control.trees import (
    EnsembleReduced,
    ReducedTrees,
    critic_action_knots,
    critic_members,
    critic_trees,
)

if TYPE_CHECKING:
    from hoflon_cli.plants.base import PlantSpec

__all__ = [
    "CRITIC_BACKENDS",
    "MIN_AAE_ROWS",
    "CriticLike",
    "ManifoldLike",
    "ObjectiveScales",
    "ObjectiveTerms",
    "objective_terms",
    "FeatureLayout",
    "FeatureRows",
    "model_features",
    "critic_action_knots",
    "Objective",
    "StepProblem",
]


MIN_AAE_ROWS = 8
"""Smallest batch handed to the AAE (see :meth:`Objective.phi_lat`)."""

CRITIC_BACKENDS = ("compiled", "xgboost")
"""How an XGBoost critic is evaluated (see :class:`Objective`)."""


@contextmanager
def _single_torch_thread() -> Iterator[None]:
    """Run torch on one CPU thread (restored on exit), if torch is in use at all.

    The AAE is a tiny MLP called on a few hundred rows: one thread is faster than two (much
    faster on a busy machine) and gives the same numbers on any machine.
    """
    torch = sys.modules.get("torch")
    if torch is None:
        yield
        return
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


class CriticLike(Protocol):
    """What the controller needs from a critic: Q̂ for rows in ``critic_features`` order."""

    def predict(self, X: np.ndarray) -> np.ndarray: ...


class ManifoldLike(Protocol):
    """What the controller needs from an AAE: φ_lat per row of raw (dataset-unit) features."""

    def reconstruction_error(self, X: np.ndarray, space: str = ...) -> np.ndarray: ...


@dataclass(frozen=True)
class ObjectiveScales:
    """Divisors that make the critic and manifold terms dimensionless (1 = off)."""

    q: float = 1.0
    """Critic scale, e.g. the standard deviation of the training returns."""
    phi: float = 1.0
    """φ_lat scale, e.g. a high percentile of φ_lat on the training rows."""

    def to_dict(self) -> dict[str, float]:
        """JSON-able form."""
        return {"q": self.q, "phi": self.phi}


@dataclass(frozen=True)
class ObjectiveTerms:
    """The objective's pieces at some candidate actions (arrays of one common shape).

    ``total = value − manifold − move``; all three weighted terms are non-negative-signed
    contributions as written in docs/method.md §6 (``value`` may be negative when Q̂ is).
    """

    q_hat: np.ndarray
    """Critic prediction Q̂ (raw, in return units)."""
    phi_lat: np.ndarray
    """Manifold error φ_lat in the configured space (unweighted, unnormalised)."""
    move_sq: np.ndarray
    """‖a − a_{k−1}‖²."""
    value: np.ndarray
    """w_Q·Q̂/q_scale."""
    manifold: np.ndarray
    """w_AE·φ_lat/φ_scale."""
    move: np.ndarray
    """w_dU·‖a − a_{k−1}‖²."""

    @property
    def total(self) -> np.ndarray:
        """J = value − manifold − move."""
        return self.value - self.manifold - self.move

    def take(self, index: Any) -> ObjectiveTerms:
        """The terms at ``index`` (any numpy index, applied to every array)."""
        return ObjectiveTerms(
            *(np.asarray(getattr(self, name))[index] for name in _TERM_FIELDS)  # type: ignore[arg-type]
        )


_TERM_FIELDS = ("q_hat", "phi_lat", "move_sq", "value", "manifold", "move")


def objective_terms(
    q_hat: np.ndarray,
    phi_lat: np.ndarray,
    actions: np.ndarray,
    previous: np.ndarray,
    w_q: Any,
    w_ae: Any,
    w_du: Any,
    scales: ObjectiveScales | None = None,
) -> ObjectiveTerms:
    """J(a) = w_Q·Q̂/q_scale − w_AE·φ_lat/φ_scale − w_dU·‖a − a_prev‖², term by term.

    Args:
        q_hat: Critic values, shape S.
        phi_lat: Manifold errors, shape S.
        actions: Candidate actions, shape S + (n_actions,).
        previous: a_{k−1}, broadcastable to ``actions``.
        w_q, w_ae, w_du: Weights, scalars or arrays broadcastable to S.
        scales: Divisors of the critic and manifold terms (default: none).

    Returns:
        The :class:`ObjectiveTerms` (each of shape S).
    """
    scales = scales if scales is not None else ObjectiveScales()
    q_hat = np.asarray(q_hat, dtype=np.float64)
    phi_lat = np.asarray(phi_lat, dtype=np.float64)
    delta = np.asarray(actions, dtype=np.float64) - np.asarray(previous, dtype=np.float64)
    move_sq = np.sum(delta * delta, axis=-1)
    return ObjectiveTerms(
        q_hat=q_hat,
        phi_lat=phi_lat,
        move_sq=move_sq,
        value=np.asarray(w_q, dtype=np.float64) * q_hat / scales.q,
        manifold=np.asarray(w_ae, dtype=np.float64) * phi_lat / scales.phi,
        move=np.asarray(w_du, dtype=np.float64) * move_sq,
    )


class Objective:
    """The frozen critic and AAE with their feature layouts: builds one step's problem.

    Args:
        spec: The plant spec.
        critic: Anything with ``predict(X) -> (n,)`` on ``critic_features`` rows.
        aae: Anything with ``reconstruction_error(X, space=...) -> (n,)`` on raw AAE rows.
        phi_space: "raw" (dataset units) or "scaled" (the AAE's [-1, 1] space).
        scales: Term divisors (see :class:`ObjectiveScales`).
        knots: The critic's split thresholds on each action (:func:`critic_action_knots`). With
            them, candidates of one episode that fall in the same cell of every action (and sit
            on the same bounds) share one critic row: a tree ensemble cannot tell them apart.
        exact_lines: With knots and an XGBoost critic, also read the trees for
            :meth:`StepProblem.critic_line` (Q̂ at every cell along one action at once).
        critic_backend: How an XGBoost critic is evaluated: "compiled" (its trees reduced
            once per step to their action splits, :mod:`hoflon_cli.control.trees`; values
            bit-identical to XGBoost's) or "xgboost" (``critic.predict`` on full rows, the line
            searches over the full trees). A critic without trees always uses ``predict``.
        kappa: With a critic ensemble (``critic.members``), the critic term is μ − κσ over its
            members (κ = 0: their mean); with a critic that has ``predict_mean_std`` (the
            sparse GP), its mean minus κ standard deviations; a single XGBoost critic has σ = 0.
    """

    def __init__(
        self,
        spec: PlantSpec,
        critic: CriticLike,
        aae: ManifoldLike,
        *,
        phi_space: str = "raw",
        scales: ObjectiveScales | None = None,
        knots: Sequence[np.ndarray] | None = None,
        exact_lines: bool = False,
        critic_backend: str = "compiled",
        kappa: float = 0.0,
    ) -> None:
        if critic_backend not in CRITIC_BACKENDS:
            raise ValueError(f"unknown critic backend {critic_backend!r}")
        self.spec = spec
        self.critic = critic
        self.kappa = float(kappa)
        self._members = critic_members(critic)
        self.aae = aae
        self.phi_space = phi_space
        self.scales = scales if scales is not None else ObjectiveScales()
        self.critic_layout = FeatureLayout(
            spec, model_features(critic, spec.critic_features), "critic"
        )
        self.aae_layout = FeatureLayout(spec, model_features(aae, spec.aae_features), "AAE")
        self.low = spec.action_low
        self.high = spec.action_high
        self.knots = None
        if knots is not None:
            # XGBoost compares float32(x) < threshold: cells are counted in float32
            self.knots = [np.unique(np.asarray(k, dtype=np.float32)) for k in knots]
        lattice = None
        if exact_lines and knots is not None:
            lattice = ActionLattice(spec.action_low, spec.action_high, knots)
        self.trees = critic_trees(critic, self.critic_layout, spec, lattice, self.kappa)
        self.lines = None
        if lattice is not None and self.trees is not None:
            self.lines = critic_lines(self.trees)
        # the reduced trees score candidates; None: the critic's own predict
        self.compiled = self.trees if critic_backend == "compiled" else None
        # which held-integrator column belongs to each action (−1: none)
        sources = self.critic_layout.integrator_sources.tolist()
        self._held_column = np.array(
            [sources.index(j) if j in sources else -1 for j in range(spec.n_actions)],
            dtype=np.int64,
        )

    def q_hat(self, rows: np.ndarray) -> np.ndarray:
        """Critic predictions for critic rows, as float64."""
        if self.compiled is not None:
            return self.compiled.predict(rows).astype(np.float64)
        spread = getattr(self.critic, "predict_mean_std", None)
        if spread is not None:  # a critic with a standard deviation (the sparse GP)
            mean, std = spread(rows)
            return np.asarray(mean - self.kappa * std, dtype=np.float64).reshape(len(rows))
        if len(self._members) > 1:
            from hoflon_cli.learn.ensemble import lower_bound

            values = [np.asarray(m.predict(rows), dtype=np.float64) for m in self._members]
            return lower_bound(np.stack(values, axis=-1), self.kappa).reshape(len(rows))
        return np.asarray(self.critic.predict(rows), dtype=np.float64).reshape(len(rows))

    def reduce(self, base: FeatureRows) -> ReducedTrees | EnsembleReduced:
        """The critic's trees reduced to their action splits for each episode of ``base``."""
        if self.trees is None:
            raise ValueError("the critic has no trees to reduce")
        held = None
        if base.held is not None:
            column = self._held_column
            held = np.where(column >= 0, base.held[:, np.maximum(column, 0)], 0.0)
        return self.trees.reduce(base.rows, held)

    def cell_keys(self, candidates: np.ndarray) -> np.ndarray | None:
        """One integer per candidate (n, m, d) naming its episode, critic cell and bound flags.

        Two candidates with equal keys have identical critic rows up to values the critic cannot
        distinguish: for every split threshold t on action j, ``t <= a_j`` holds for both or for
        neither (the cell index is the count of thresholds at or below float32(a_j)), and the
        same actions sit on a bound (so the same integrators are held). None without knots.
        """
        if self.knots is None:
            return None
        n, m, d = candidates.shape
        flat = candidates.reshape(n * m, d)
        single = np.float32(0)
        columns = [np.repeat(np.arange(n, dtype=np.int64), m)]
        radices = [n]
        for j, knots in enumerate(self.knots):
            values = flat[:, j].astype(type(single))
            columns.append(np.searchsorted(knots, values, side="right").astype(np.int64))
            radices.append(len(knots) + 1)
        on_bound = (flat <= self.low) | (flat >= self.high)
        columns.append(on_bound.astype(np.int64) @ (1 << np.arange(d, dtype=np.int64)))
        radices.append(1 << d)
        if int(np.prod(np.array(radices, dtype=object))) >= 2**62:  # too many cells: tuples
            stacked = np.stack(columns, axis=1)
            return np.unique(stacked, axis=0, return_inverse=True)[1].reshape(-1)
        key = np.zeros(n * m, dtype=np.int64)
        for column, radix in zip(columns, radices, strict=True):
            key = key * radix + column
        return key

    def q_hat_candidates(self, rows: np.ndarray, candidates: np.ndarray) -> tuple[np.ndarray, int]:
        """Critic values of candidate rows, predicting each distinct cell once.

        Returns:
            (values (n·m,), number of rows the critic actually predicted).
        """
        keys = self.cell_keys(candidates)
        if keys is None:
            return self.q_hat(rows), len(rows)
        _, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
        return self.q_hat(rows[first])[inverse.reshape(-1)], len(first)

    def phi_lat(self, rows: np.ndarray) -> np.ndarray:
        """φ_lat for AAE rows in the configured space, as float64.

        Calls with fewer than ``MIN_AAE_ROWS`` rows are padded by repeating the last row: torch's
        CPU kernels for one to three rows round differently from larger batches, and padding
        keeps a row's φ_lat independent of how many rows share its call.
        """
        n = len(rows)
        if 0 < n < MIN_AAE_ROWS:
            rows = np.concatenate([rows, np.repeat(rows[-1:], MIN_AAE_ROWS - n, axis=0)])
        with _single_torch_thread():
            values = self.aae.reconstruction_error(rows, space=self.phi_space)
        return np.asarray(values, dtype=np.float64).reshape(len(rows))[:n]

    def problem(
        self,
        observations: np.ndarray,
        errors: np.ndarray,
        integrators: np.ndarray,
        previous: np.ndarray,
        weights: np.ndarray,
        held: np.ndarray | None = None,
    ) -> StepProblem:
        """Fix step k's states for N episodes.

        Args:
            observations: (n, n_obs) measurements y_k.
            errors: (n, n_err) errors e_k.
            integrators: (n, n_int) I_k after an unheld update at step k.
            previous: (n, n_act) a_{k−1}.
            weights: (n, 3) per-episode [w_Q, w_AE, w_dU].
            held: (n, n_int) I_k if held (I_{k−1}); used for candidates on a bound.
        """
        return StepProblem(
            self,
            self.critic_layout.base(observations, errors, integrators, held),
            self.aae_layout.base(observations, errors, integrators, held),
            np.asarray(previous, dtype=np.float64),
            np.asarray(weights, dtype=np.float64),
        )


class StepProblem:
    """One step's objective for N episodes: J_i(a) for each episode i.

    Attributes:
        n: Number of episodes.
        previous: (n, n_act) a_{k−1}.
        low, high: (n_act,) action bounds.
        n_rows: Candidate rows evaluated so far (the AAE sees every one).
        n_critic_rows: Rows the critic actually predicted (distinct cells, see ``knots``).
        n_calls: Model calls so far (an AAE call, with a critic call unless the critic values
            were known).
        n_critic_calls: Critic predictions so far.
    """

    def __init__(
        self,
        objective: Objective,
        critic_base: FeatureRows,
        aae_base: FeatureRows,
        previous: np.ndarray,
        weights: np.ndarray,
        reduced: ReducedTrees | EnsembleReduced | None = None,
    ) -> None:
        self.objective = objective
        self._critic_base = critic_base
        self._reduced = reduced
        self._aae_base = aae_base
        self.previous = previous
        self.weights = weights
        self.n = len(previous)
        self.low = objective.low
        self.high = objective.high
        self.n_rows = 0
        self.n_critic_rows = 0
        self.n_calls = 0
        self.n_critic_calls = 0

    def evaluate(self, candidates: np.ndarray) -> ObjectiveTerms:
        """Terms at candidates (n, m, n_act) for all episodes: one critic and one AAE call.

        Returns:
            :class:`ObjectiveTerms` with arrays of shape (n, m).
        """
        candidates = np.asarray(candidates, dtype=np.float64)
        n, m, _ = candidates.shape
        objective = self.objective
        scored = None
        if objective.compiled is not None:
            scored = self.reduced.score(candidates, self.low, self.high)
        if scored is not None:
            q_hat, predicted = scored.astype(np.float64), n * m
        else:
            q_hat, predicted = objective.q_hat_candidates(
                objective.critic_layout.with_actions(self._critic_base, candidates), candidates
            )
        phi = self._phi(candidates)
        self.n_rows += n * m
        self.n_critic_rows += predicted
        self.n_calls += 1
        self.n_critic_calls += 1
        return self._terms(q_hat.reshape(n, m), phi.reshape(n, m), candidates)

    def _terms(self, q_hat: np.ndarray, phi: np.ndarray, candidates: np.ndarray) -> ObjectiveTerms:
        """The objective's terms at candidates (n, m, n_act) from their Q̂ and φ_lat (n, m)."""
        w = self.weights
        return objective_terms(
            q_hat,
            phi,
            candidates,
            self.previous[:, None, :],
            w[:, 0:1],
            w[:, 1:2],
            w[:, 2:3],
            self.objective.scales,
        )

    def evaluate_in_cell(
        self,
        candidates: np.ndarray,
        q_hat: np.ndarray,
        beat: np.ndarray | None = None,
        only: np.ndarray | None = None,
    ) -> ObjectiveTerms:
        """Terms at candidates (n, m, n_act) whose critic values are already known.

        For candidates inside the critic cell (and bound flags) of a point whose Q̂ is known, the
        critic cannot differ; only the AAE is called.

        Args:
            candidates: (n, m, n_act) actions.
            q_hat: (n,) one critic value per episode (each episode's candidates inside one
                cell), or (n, m) one per candidate.
            beat: (n,) values to beat, or None. A candidate whose objective cannot exceed its
                episode's value even with φ_lat = 0 is not passed to the AAE: its φ_lat and
                manifold term are +inf (total −inf). This is exact, since φ_lat (a mean squared
                error) and the weights are never negative; a search that only accepts a
                candidate beating ``beat`` chooses the same one.
            only: (m,) or (n, m) bool, the candidates to score; the others are treated as
                pruned. None scores all.
        """
        candidates = np.asarray(candidates, dtype=np.float64)
        n, m, _ = candidates.shape
        q_hat = np.asarray(q_hat, dtype=np.float64)
        q_hat = np.broadcast_to(q_hat[:, None] if q_hat.ndim == 1 else q_hat, (n, m)).copy()
        keep = np.ones((n, m), dtype=bool)
        if only is not None:
            keep &= np.broadcast_to(np.asarray(only, dtype=bool), (n, m))
        if beat is not None:
            bound = self._terms(q_hat, np.zeros((n, m)), candidates).total
            keep &= bound > np.asarray(beat, dtype=np.float64).reshape(n)[:, None]
        phi = np.full((n, m), np.inf)
        if keep.all():
            phi = self._phi(candidates).reshape(n, m)
        elif keep.any():
            episodes, _ = np.nonzero(keep)
            phi[keep] = self._phi(candidates[keep][:, None, :], episodes)
        self.n_rows += int(keep.sum())
        self.n_calls += int(keep.any())
        found = self._terms(q_hat, np.where(keep, phi, 0.0), candidates)
        found.phi_lat[~keep] = np.inf
        found.manifold[~keep] = np.inf
        return found

    def _phi(self, candidates: np.ndarray, episodes: np.ndarray | None = None) -> np.ndarray:
        """φ_lat at candidates (n, m, d), or at (k, 1, d) candidates of ``episodes`` (k,)."""
        base = self._aae_base if episodes is None else self._aae_base.take(episodes)
        objective = self.objective
        return objective.phi_lat(objective.aae_layout.with_actions(base, candidates))

    @property
    def reduced(self) -> ReducedTrees | EnsembleReduced:
        """The critic's trees reduced to this step's action splits (built on first use)."""
        if self._reduced is None:
            self._reduced = self.objective.reduce(self._critic_base)
        return self._reduced

    @property
    def has_lines(self) -> bool:
        """Whether :meth:`critic_line` is available (the objective reads the critic's trees)."""
        return self.objective.lines is not None

    def critic_line(
        self, actions: np.ndarray, q_at: np.ndarray, axis: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Candidates at every critic cell along action ``axis`` and their Q̂, without predicting.

        Each episode's other actions stay at ``actions``; in every cell along ``axis`` the
        candidate is a_{k−1} projected onto the cell (the least move the cell allows). The
        values come from the trees (:class:`~hoflon_cli.control.lines.CriticLines`), shifted so
        that the cell of ``actions`` has the value ``q_at`` (its Q̂ as the critic predicted it):
        they agree with the critic up to float32 rounding. Requires ``Objective.lines``.

        Args:
            actions: (n, n_act) the current actions.
            q_at: (n,) Q̂ at ``actions``.
            axis: The action to vary.

        Returns:
            Candidates (n, L, n_act), Q̂ estimates (n, L) and the (L,) mask of non-empty cells.
        """
        lines = self.objective.lines
        if lines is None:
            raise ValueError("critic_line needs an Objective built with exact_lines")
        actions = np.asarray(actions, dtype=np.float64)
        if self.objective.compiled is not None:
            edges = lines.lattice.edges(axis)
            sums = self.reduced.line(actions, axis, edges, self.low, self.high)
        else:
            sums = self._full_line(actions, axis)
        points, valid = lines.lattice.points(axis, self.previous[:, axis])
        at = lines.lattice.index_along(actions, axis)
        rows_n = np.arange(self.n)
        estimate = sums + (np.asarray(q_at, dtype=np.float64) - sums[rows_n, at])[:, None]
        candidates = np.repeat(actions[:, None, :], points.shape[1], axis=1)
        candidates[:, :, axis] = points
        return candidates, estimate, valid

    def _full_line(self, actions: np.ndarray, axis: int) -> np.ndarray:
        """:meth:`CriticLines.line` over the full trees at (n, d) ``actions``."""
        layout = self.objective.critic_layout
        base = self._critic_base
        rows = layout.with_actions(base, actions[:, None, :])
        unheld = np.zeros_like(actions)  # each action's integrator, unheld and held
        held = None if base.held is None else np.zeros_like(actions)
        owners = layout.integrator_sources.tolist()
        for j in range(actions.shape[1]):
            if j in owners:
                c = owners.index(j)
                unheld[:, j] = base.rows[:, layout.integrator_columns[c]]
                if held is not None and base.held is not None:
                    held[:, j] = base.held[:, c]
        assert self.objective.lines is not None
        return self.objective.lines.line(rows, held, unheld, axis)

    def evaluate_one(self, episode: int, action: np.ndarray) -> float:
        """J of one episode at one action (one single-row critic and AAE call, like the authors)."""
        objective = self.objective
        candidate = np.asarray(action, dtype=np.float64).reshape(1, 1, -1)
        scored = None
        if objective.compiled is not None:
            scored = self.reduced.take([episode]).score(candidate, self.low, self.high)
        if scored is not None:
            q_hat = scored[0].astype(np.float64)
        else:
            q_hat = objective.q_hat(
                objective.critic_layout.with_actions(self._critic_base.take([episode]), candidate)
            )
        phi = objective.phi_lat(
            objective.aae_layout.with_actions(self._aae_base.take([episode]), candidate)
        )
        self.n_rows += 1
        self.n_critic_rows += 1
        self.n_calls += 1
        self.n_critic_calls += 1
        w = self.weights[episode]
        terms = objective_terms(
            q_hat, phi, candidate[0], self.previous[episode], w[0], w[1], w[2], objective.scales
        )
        return float(terms.total[0])

    def absorb_counts(self, other: StepProblem) -> None:
        """Add the rows and calls spent on ``other`` (a :meth:`subset` of this step)."""
        self.n_rows += other.n_rows
        self.n_critic_rows += other.n_critic_rows
        self.n_calls += other.n_calls
        self.n_critic_calls += other.n_critic_calls

    def subset(self, episodes: np.ndarray) -> StepProblem:
        """The same step restricted to some episodes (shares the call counters' meaning)."""
        return StepProblem(
            self.objective,
            self._critic_base.take(episodes),
            self._aae_base.take(episodes),
            self.previous[episodes],
            self.weights[episodes],
            None if self._reduced is None else self._reduced.take(episodes),
        )
