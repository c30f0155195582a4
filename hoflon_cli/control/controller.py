"""The HOFLON controller: a Policy that takes the decision of docs/method.md §6 every step.

At step k, for each of N lockstep episodes::

    e_k  = errors of y_k                       (the plant's LoopFeatures, as in the dataset)
    I_k  = I_{k−1} advanced by e_k, except integrator i is held when action i sits on a bound
    a_k* = DecisionMaker.decide(y_k, e_k, I_k, a_{k−1}, weights of step k)

The decision itself (:mod:`hoflon_cli.control.decision`) is shared with shadow mode. Weights
follow the tighten_weights schedule: the settled set replaces the transient one once the errors
stay inside the corridor for ``corridor_steps`` steps (or once k > ``settle_after_step``). All
memory — a_{k−1}, the integrators, the corridor counters, the step log — lives on the instance
and is reset by :meth:`HoflonController.reset`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from hoflon_cli.control.config import ControlConfig
from hoflon_cli.control.decision import (
    Decision,
    DecisionMaker,
    DecisionState,
    constant_action,
    initial_action,
    objective_scales,
)
from hoflon_cli.control.objective import CriticLike, ManifoldLike, ObjectiveScales
from hoflon_cli.errors import ConfigError, PlantError

if TYPE_CHECKING:
    from hoflon_cli.plants.definition import PlantDefinition

__all__ = [
    "HoflonController",
    "WeightSchedule",
    "objective_scales",
    "initial_action",
    "constant_action",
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


class WeightSchedule:
    """tighten_weights: per-episode transient/settled weights (docs/method.md §6).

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
        plant: The plant's definition.
        critic: Frozen Q-critic (``predict(X)`` on the model's features, default
            ``spec.critic_features``).
        aae: Frozen AAE (``reconstruction_error(X, space=...)`` on raw rows of its features,
            default ``spec.aae_features``).
        config: Controller settings.
        scales: Term divisors; default :func:`objective_scales` of the models.

    Attributes:
        decision: The :class:`~hoflon_cli.control.decision.DecisionMaker` of every step.
        features: The LoopFeatures; after ``act`` at step k it holds row k's errors/integrators.
        step_log: One dict of (n,) arrays per step taken since ``reset`` (``STEP_LOG_COLUMNS``).
    """

    name = "hoflon"

    def __init__(
        self,
        plant: PlantDefinition,
        critic: CriticLike,
        aae: ManifoldLike,
        config: ControlConfig | None = None,
        *,
        scales: ObjectiveScales | None = None,
    ) -> None:
        spec = plant.spec
        self.spec = spec
        self.config = config if config is not None else ControlConfig()
        if len(spec.integrators) != spec.n_actions:
            raise PlantError(f"plant {spec.short}: HOFLON needs one integrator per action")
        self.decision = DecisionMaker(plant, critic, aae, self.config, scales=scales)
        self.scales = self.decision.scales
        self.objective = self.decision.objective
        self.solver = self.decision.solver
        self.features = plant.loop_features()
        self.schedule = WeightSchedule(self.config, len(spec.errors))
        self.initial = self.decision.initial
        self._previous: np.ndarray | None = None
        self._pending: tuple[np.ndarray, Decision] | None = None
        self.step = 0
        self.step_log: list[dict[str, np.ndarray]] = []

    # ------------------------------------------------------------------------------ Policy

    def reset(self, rngs: Sequence[np.random.Generator]) -> None:
        """Start len(rngs) new episodes (draws nothing: HOFLON has no random parameters)."""
        n = len(rngs)
        self.features.reset(n)
        self.schedule.reset(n)
        self._previous = np.tile(self.initial, (n, 1))
        self._pending = None
        self.step = 0
        self.step_log = []

    def params(self) -> list[dict[str, Any]]:
        """Per-episode parameters for metadata (none: every episode runs the same controller)."""
        n = 0 if self._previous is None else len(self._previous)
        return [{} for _ in range(n)]

    def act(self, observations: np.ndarray) -> np.ndarray:
        """Choose a_k for every episode from y_k; advances the integrators and the schedule."""
        decision = self.propose(observations)
        self.commit(decision.actions)
        return decision.actions.copy()

    def propose(self, observations: np.ndarray) -> Decision:
        """The decision for y_k, without advancing anything (:meth:`commit` does).

        A supervisor (``hoflon_cli.control.supervisor``) or a live service may apply something
        else than the proposal (a clamped move, the fallback PI's action): it commits what was
        applied, so the integrators and a_{k−1} follow the plant.
        """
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
        held = None if self.features.rule.hold == "never" else self.features.integrators
        state = DecisionState(
            observations, errors, self.features.preview(errors), held, self._previous, weights
        )
        decision = self.decision.decide(state)
        self._pending = (errors, decision)
        return decision

    def commit(self, actions: np.ndarray, *, observations: np.ndarray | None = None) -> None:
        """Record the actions applied at step k: integrators, a_{k−1}, the step log.

        After :meth:`propose`; when the proposal failed (a supervisor handed the loop to its
        fallback), pass the step's ``observations`` instead and the log records no terms.
        """
        actions = np.asarray(actions, dtype=np.float64)
        if self._pending is not None:
            errors, decision = self._pending
            self.features.advance(errors, self.features.hold_mask(actions))
            self._log(decision, self.schedule.settled)
        elif observations is not None:
            errors = np.asarray(self.features.errors(observations), dtype=np.float64)
            self.features.advance(errors, self.features.hold_mask(actions))
            self._log_missing(len(actions))
        else:
            raise PlantError("HoflonController.commit() called without a proposal")
        self._previous = actions.copy()
        self._pending = None
        self.step += 1

    # --------------------------------------------------------------------------- internals

    def _log_missing(self, n: int) -> None:
        """A step without a decision: every term NaN, nothing evaluated."""
        entry = {name: np.full(n, np.nan) for name in STEP_LOG_COLUMNS}
        entry["settled"] = self.schedule.settled.copy()
        entry["n_evaluations"] = np.zeros(n, dtype=np.int64)
        self.step_log.append(entry)

    def _log(self, decision: Decision, settled: np.ndarray) -> None:
        terms, n = decision.terms, len(settled)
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
                "n_evaluations": np.asarray(decision.n_evaluations, dtype=np.int64),
                # the batch's wall time shared evenly: per-episode amortised cost
                "solve_ms": np.full(n, 1e3 * decision.seconds / max(n, 1)),
            }
        )
