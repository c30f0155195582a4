"""The decision of HOFLON: from one step's state to the action, with the objective's terms.

At step k, for each of N episodes (docs/method.md §6)::

    a_k* = argmax_{a ∈ bounds}  w_Q·Q̂(y_k, e_k, I_k(a), a)/q_scale − w_AE·φ_lat(y_k, e_k, a)/φ_scale
                                − w_dU·‖a − a_{k−1}‖²

where I_k(a) is the integrator dataset row k would hold for action a: advanced by e_k, except
integrator i keeps I_{k−1} when action i sits on a bound (the plant's hold rule). The caller
supplies the state (measurement, errors, both integrator variants, a_{k−1} and the weights);
:meth:`DecisionMaker.decide` builds the step's problem, runs the configured solver and returns a
:class:`Decision`. The closed-loop controller, shadow mode and any online service call this one
function, so the same state always gets the same action.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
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
from hoflon_cli.errors import ArtifactError, ConfigError

if TYPE_CHECKING:
    from collections.abc import Sequence

    from hoflon_cli.plants.base import PlantSpec
    from hoflon_cli.plants.definition import PlantDefinition

__all__ = [
    "DecisionState",
    "Decision",
    "DecisionMaker",
    "objective_scales",
    "initial_action",
    "constant_action",
]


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


@dataclass(frozen=True)
class DecisionState:
    """What the decision at step k sees, for N episodes (arrays with one row per episode)."""

    observations: np.ndarray
    """(n, n_obs) measurements y_k."""
    errors: np.ndarray
    """(n, n_err) errors e_k."""
    integrators: np.ndarray
    """(n, n_int) I_k after an unheld update with e_k."""
    held: np.ndarray | None
    """(n, n_int) I_{k−1}: the integrator of a candidate whose action sits on a bound (None:
    the plant never holds)."""
    previous: np.ndarray
    """(n, n_act) a_{k−1}."""
    weights: np.ndarray
    """(n, 3) [w_Q, w_AE, w_dU] of step k (the weight schedule's)."""


@dataclass(frozen=True)
class Decision:
    """The chosen actions and why."""

    actions: np.ndarray
    """(n, n_act) chosen actions, inside the bounds."""
    terms: ObjectiveTerms
    """The objective's terms at the chosen actions, arrays of shape (n,)."""
    n_evaluations: np.ndarray
    """(n,) objective evaluations spent on each episode."""
    seconds: float
    """Wall time of the whole batch's decision."""


def _manifold_pass(aae: ManifoldLike, kind: str) -> ManifoldLike:
    """``aae`` scoring with the pass ``kind`` (an AAE without a choice of pass as it is)."""
    select = getattr(aae, "with_scoring", None)
    return aae if select is None else select(kind)


class DecisionMaker:
    """The frozen critic and AAE with the controller's settings: state in, action out.

    Args:
        plant: The plant's definition.
        critic: Frozen Q-critic (``predict`` on its features, default ``critic_features``).
        aae: Frozen AAE (``reconstruction_error(X, space=...)`` on raw rows of its features).
        config: Controller settings (weights' space, solver and its budget, warm start).
        scales: Term divisors; default :func:`~hoflon_cli.control.controller.objective_scales`.
    """

    def __init__(
        self,
        plant: PlantDefinition,
        critic: CriticLike,
        aae: ManifoldLike,
        config: ControlConfig,
        *,
        scales: ObjectiveScales | None = None,
    ) -> None:
        spec = plant.spec
        self.spec = spec
        self.config = config
        aae = _manifold_pass(aae, config.manifold_pass)
        self.scales = scales if scales is not None else objective_scales(critic, aae, config)
        # the critic's split thresholds: exact cell sharing and the batched solver's warp
        knots = critic_action_knots(critic, spec)
        self.objective = Objective(
            spec,
            critic,
            aae,
            phi_space=config.phi_space,
            scales=self.scales,
            knots=knots,
            exact_lines=config.exact_lines,
            critic_backend=config.critic_backend,
            kappa=config.kappa,
        )
        warp = knots if config.batched.warp == "critic" else None
        self.solver = make_solver(config, spec.action_low, spec.action_high, warp)
        self.initial = initial_action(spec, config)
        self.low, self.high = spec.action_low, spec.action_high

    def decide(self, state: DecisionState) -> Decision:
        """The action of every episode for one step's state (module docstring)."""
        start = (
            state.previous
            if self.config.warm_start
            else np.tile(self.initial, (len(state.previous), 1))
        )
        started = time.perf_counter()
        problem = self.objective.problem(
            state.observations,
            state.errors,
            state.integrators,
            state.previous,
            state.weights,
            state.held,
        )
        result = self.solver.solve(problem, start)
        seconds = time.perf_counter() - started
        actions = np.clip(result.actions, self.low, self.high)
        return Decision(actions, result.terms, result.n_evaluations, seconds)

    def logged_terms(self, rows: Any) -> tuple[np.ndarray, np.ndarray]:
        """(Q̂, φ_lat) of logged rows exactly as logged (a frame with the models' columns)."""
        objective = self.objective
        q = objective.q_hat(rows[list(objective.critic_layout.features)].to_numpy(np.float64))
        phi = objective.phi_lat(rows[list(objective.aae_layout.features)].to_numpy(np.float64))
        return q, phi
