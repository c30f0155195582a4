"""The HOFLON controller: a Policy that maximises the decision-time objective each step (SPEC 6).

At step k, for each of N lockstep episodes::

    e_k  = errors of y_k                       (the plant's LoopFeatures, as in the dataset)
    I_k  = I_{k−1} advanced by e_k, except integrator i is held when action i sits on a bound
    a_k* = argmax_a  w_Q·Q̂(y_k, e_k, I_k, a)/q_scale − w_AE·φ_lat(y_k, e_k, a)/φ_scale
                     − w_dU·‖a − a_{k−1}‖²

The integrator a candidate is scored with is the one dataset row k would hold for that action
(held for the integrators whose action is on a bound), so the features at the chosen action are
exactly the logged row. Weights follow the tighten_weights schedule: the settled set replaces
the transient one once the errors stay inside the corridor for ``corridor_steps`` steps (or
once k > ``settle_after_step``). All memory — a_{k−1}, the integrators, the corridor counters,
the step log — lives on the instance and is reset by :meth:`HoflonController.reset`.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from hoflon_cli.control.config import ControlConfig
from hoflon_cli.control.objective import (
    CriticLike,
    ManifoldLike,
    Objective,
    ObjectiveScales,
    ObjectiveTerms,
    critic_action_knots,
)
from hoflon_cli.control.solvers import make_solver
from hoflon_cli.errors import ArtifactError, ConfigError, PlantError

if TYPE_CHECKING:
    from hoflon_cli.plants.base import PlantSpec

__all__ = [
    "HoflonController",
    "WeightSchedule",
    "objective_scales",
    "initial_action",
    "constant_action",
    "loop_features_for",
    "STEP_LOG_COLUMNS",
]

STEP_LOG_COLUMNS = (
    "q_hat",
    "phi_lat",
    "move_sq",
    "term_value",
    "term_manifold",
    "term_move",
    "objective",
    "settled",
    "n_evaluations",
    "solve_ms",
)
"""Per-step columns a HOFLON controller adds to a rollout frame (see ``step_log``)."""


def loop_features_for(spec: PlantSpec) -> Any:
    """A fresh LoopFeatures of the plant (the builder the dataset's PI policy uses)."""
    from hoflon_cli.policies import make_loop_features

    return make_loop_features(spec)


def constant_action(spec: PlantSpec, values: Sequence[float], name: str) -> np.ndarray:
    """A configured constant action ``values`` (the setting ``name``), or the box's middle if empty.

    Raises:
        ConfigError: Wrong length or outside the bounds.
    """
    low, high = spec.action_low, spec.action_high
    if not values:
        return (low + high) / 2
    action = np.asarray(values, dtype=np.float64)
    if action.shape != low.shape:
        raise ConfigError(
            f"{name} needs {len(low)} values for plant {spec.short}, got {len(action)}"
        )
    if np.any(action < low) or np.any(action > high):
        raise ConfigError(f"{name} {list(action)} is outside the action bounds")
    return action


def initial_action(spec: PlantSpec, config: ControlConfig) -> np.ndarray:
    """a_{−1}: ``config.initial_action`` or, if empty, the middle of the action box.

    Raises:
        ConfigError: Wrong length or outside the bounds.
    """
    return constant_action(spec, config.initial_action, "initial_action")


def objective_scales(critic: Any, aae: Any, config: ControlConfig) -> ObjectiveScales:
    """Term divisors from the models' training statistics (all 1 unless ``config.normalize``).

    q_scale is the standard deviation of the critic's training returns; φ_scale is the
    ``config.phi_percentile``-th percentile of φ_lat on the AAE's training rows, in
    ``config.phi_space``.

    Raises:
        ArtifactError: A model does not carry the statistics.
        ConfigError: The percentile is not one the AAE recorded.
    """
    if not config.normalize:
        return ObjectiveScales()
    stats = getattr(critic, "return_stats_", None)
    if not stats or "std" not in stats:
        raise ArtifactError("critic carries no training-return statistics (needed by normalize)")
    phi_stats = getattr(aae, "phi_stats_", None)
    if not phi_stats or config.phi_space not in phi_stats:
        raise ArtifactError(
            f"AAE carries no φ_lat statistics in the {config.phi_space} space (needed by normalize)"
        )
    table = phi_stats[config.phi_space]
    key = f"p{config.phi_percentile:g}"
    if key not in table:
        known = ", ".join(k[1:] for k in sorted(table) if k.startswith("p"))
        raise ConfigError(
            f"phi_percentile {config.phi_percentile:g} is not recorded by the AAE (known: {known})"
        )
    q_scale, phi_scale = float(stats["std"]), float(table[key])
    if not (q_scale > 0 and phi_scale > 0):
        raise ArtifactError(f"degenerate normalisation scales q={q_scale:g}, phi={phi_scale:g}")
    return ObjectiveScales(q=q_scale, phi=phi_scale)


class WeightSchedule:
    """tighten_weights: per-episode transient/settled weights (SPEC 6).

    An episode is settled at step k when its errors were inside the corridor for the last
    ``corridor_steps`` steps (this one included) or when k > ``settle_after_step``; with
    ``latch`` it stays settled.
    """

    def __init__(self, config: ControlConfig, n_errors: int) -> None:
        self.config = config
        self.corridor = np.asarray(config.corridor, dtype=np.float64)
        if len(self.corridor) not in (0, n_errors):
            raise ConfigError(
                f"corridor needs {n_errors} thresholds (one per error), got {len(self.corridor)}"
            )
        t, s = config.transient, config.settled
        self._transient = np.array([t.w_q, t.w_ae, t.w_du])
        self._settled = np.array([s.w_q, s.w_ae, s.w_du])
        self.reset(0)

    def reset(self, n: int) -> None:
        """Forget every episode's history (n new episodes)."""
        self.counter = np.zeros(n, dtype=np.int64)
        self.settled = np.zeros(n, dtype=bool)

    def update(self, step: int, errors: np.ndarray) -> np.ndarray:
        """Advance the corridor counters with e_k; returns the (n, 3) weights for step k."""
        config = self.config
        if len(self.corridor):
            size = np.abs(errors)
            inside = (
                (size <= self.corridor) if config.corridor_inclusive else (size < self.corridor)
            )
            self.counter = np.where(inside.all(axis=1), self.counter + 1, 0)
            now = self.counter >= config.corridor_steps
        else:
            now = np.zeros(len(errors), dtype=bool)
        if config.settle_after_step >= 0 and step > config.settle_after_step:
            now = np.ones(len(errors), dtype=bool)
        self.settled = (self.settled | now) if config.latch else now
        return np.where(self.settled[:, None], self._settled, self._transient)


class HoflonController:
    """HOFLON as a lockstep Policy over N episodes (``reset(rngs)``, ``act(obs)``).

    Args:
        spec: The plant spec.
        critic: Frozen Q-critic (``predict(X)`` on the model's features, default
            ``spec.critic_features``).
        aae: Frozen AAE (``reconstruction_error(X, space=...)`` on raw rows of its features,
            default ``spec.aae_features``).
        config: Controller settings.
        scales: Term divisors; default :func:`objective_scales` of the models.
        features: A LoopFeatures of the plant (default: the plant's own, as in the dataset).

    Attributes:
        features: The LoopFeatures; after ``act`` at step k it holds row k's errors/integrators.
        step_log: One dict of (n,) arrays per step taken since ``reset`` (``STEP_LOG_COLUMNS``).
    """

    name = "hoflon"

    def __init__(
        self,
        spec: PlantSpec,
        critic: CriticLike,
        aae: ManifoldLike,
        config: ControlConfig | None = None,
        *,
        scales: ObjectiveScales | None = None,
        features: Any = None,
    ) -> None:
        self.spec = spec
        self.config = config if config is not None else ControlConfig()
        if len(spec.integrators) != spec.n_actions:
            raise PlantError(f"plant {spec.short}: HOFLON needs one integrator per action")
        self.scales = scales if scales is not None else objective_scales(critic, aae, self.config)
        # the critic's split thresholds: exact cell sharing and the batched solver's warp
        knots = critic_action_knots(critic, spec)
        self.objective = Objective(
            spec,
            critic,
            aae,
            phi_space=self.config.phi_space,
            scales=self.scales,
            knots=knots,
            exact_lines=self.config.exact_lines,
        )
        warp = knots if self.config.batched.warp == "critic" else None
        self.solver = make_solver(self.config, spec.action_low, spec.action_high, warp)
        self.features = features if features is not None else loop_features_for(spec)
        self.schedule = WeightSchedule(self.config, len(spec.errors))
        self.initial = initial_action(spec, self.config)
        self.low, self.high = spec.action_low, spec.action_high
        self._previous: np.ndarray | None = None
        self.step = 0
        self.step_log: list[dict[str, np.ndarray]] = []

    # ------------------------------------------------------------------------------ Policy

    def reset(self, rngs: Sequence[np.random.Generator]) -> None:
        """Start len(rngs) new episodes (draws nothing: HOFLON has no random parameters)."""
        n = len(rngs)
        self.features.reset(n)
        self.schedule.reset(n)
        self._previous = np.tile(self.initial, (n, 1))
        self.step = 0
        self.step_log = []

    def params(self) -> list[dict[str, Any]]:
        """Per-episode parameters for metadata (none: every episode runs the same controller)."""
        n = 0 if self._previous is None else len(self._previous)
        return [{} for _ in range(n)]

    def act(self, observations: np.ndarray) -> np.ndarray:
        """Choose a_k for every episode from y_k; advances the integrators and the schedule."""
        if self._previous is None:
            raise PlantError("HoflonController.act() called before reset()")
        observations = np.asarray(observations, dtype=np.float64)
        if observations.shape != (len(self._previous), self.spec.n_observations):
            raise PlantError(
                f"expected observations of shape {(len(self._previous), self.spec.n_observations)}, "
                f"got {observations.shape}"
            )
        errors = np.asarray(self.features.errors(observations), dtype=np.float64)
        weights = self.schedule.update(self.step, errors)
        held = np.array(self.features.integrators, dtype=np.float64)
        advanced = self._advanced_integrators(errors)
        start = (
            self._previous if self.config.warm_start else np.tile(self.initial, (len(errors), 1))
        )
        started = time.perf_counter()
        problem = self.objective.problem(
            observations, errors, advanced, self._previous, weights, held
        )
        result = self.solver.solve(problem, start)
        seconds = time.perf_counter() - started
        actions = np.clip(result.actions, self.low, self.high)
        on_bound = (actions <= self.low) | (actions >= self.high)
        self.features.advance(errors, on_bound)
        self._log(result.terms, self.schedule.settled, result.n_evaluations, seconds)
        self._previous = actions
        self.step += 1
        return actions.copy()

    # --------------------------------------------------------------------------- internals

    def _advanced_integrators(self, errors: np.ndarray) -> np.ndarray:
        """I_k if no integrator were held, without touching the real LoopFeatures."""
        trial = copy.deepcopy(self.features)
        trial.advance(errors, np.zeros((len(errors), len(self.spec.integrators)), dtype=bool))
        return np.array(trial.integrators, dtype=np.float64)

    def _log(
        self, terms: ObjectiveTerms, settled: np.ndarray, evaluations: np.ndarray, seconds: float
    ) -> None:
        n = len(settled)
        self.step_log.append(
            {
                "q_hat": np.asarray(terms.q_hat, dtype=np.float64),
                "phi_lat": np.asarray(terms.phi_lat, dtype=np.float64),
                "move_sq": np.asarray(terms.move_sq, dtype=np.float64),
                "term_value": np.asarray(terms.value, dtype=np.float64),
                "term_manifold": np.asarray(terms.manifold, dtype=np.float64),
                "term_move": np.asarray(terms.move, dtype=np.float64),
                "objective": np.asarray(terms.total, dtype=np.float64),
                "settled": settled.copy(),
                "n_evaluations": np.asarray(evaluations, dtype=np.int64),
                # the batch's wall time shared evenly: per-episode amortised cost
                "solve_ms": np.full(n, 1e3 * seconds / max(n, 1)),
            }
        )
