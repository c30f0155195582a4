"""The batched closed-loop rollout engine: N episodes of one plant in lockstep.

Per step k: the policy sees y_k and returns a_k (its loop features then hold row k's errors and
integrators), the plant pays r_k, integrates the interval and measures y_{k+1}. Reset follows
the draw order of docs/method.md §2.3 / §3.3: plant initial state, then the policy's per-episode
parameters, then the first measurement.

Every step is elementwise over episodes, so an episode's numbers do not depend on the batch it
ran in (tests pin this).

True-state hook. A policy with a truthy ``wants_true_state`` attribute (only the true-model
oracle, :class:`hoflon_cli.control.oracle.OracleController`) gets
``policy.observe_state(x, plant)`` — the batch's true states x_k (a copy) and the simulating
plant (a perturbed batch: the list of each episode's own plant) — just before every ``act``. Nothing else changes, and other policies are never called
differently.

Health hook. On a perturbed batch, a policy with ``observe_health`` (the supervised controller)
gets the age of every measurement its timestamps would show (dropped and delayed samples,
:attr:`~hoflon_cli.plants.perturb.PerturbedBatch.sample_age`) before every ``act``.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from hoflon_cli.errors import PlantError
from hoflon_cli.plants.base import Plant, PlantSpec
from hoflon_cli.plants.definition import PlantDefinition
from hoflon_cli.plants.perturb import EpisodePerturbation, PerturbedBatch
from hoflon_cli.plants.registry import get_plant
from hoflon_cli.policies.base import Policy

if TYPE_CHECKING:  # pragma: no cover
    import pandas as pd

__all__ = ["Trajectories", "run_episodes", "simulator_for"]


@dataclass
class Trajectories:
    """N episodes of K steps; row k of every array is dataset row k (docs/method.md §1)."""

    spec: PlantSpec
    """The plant's spec (column names, units)."""
    observations: np.ndarray
    """(n, K, n_obs) scaled measurements y_k."""
    errors: np.ndarray
    """(n, K, n_err) tracking errors of y_k."""
    integrators: np.ndarray
    """(n, K, n_int) integrators after their step-k update, dataset units."""
    actions: np.ndarray
    """(n, K, n_act) applied scaled actions a_k."""
    rewards: np.ndarray
    """(n, K) rewards r_k."""
    metrics: np.ndarray
    """(n, K) tracking metric of y_k (poly e_k, paper m_k = err_metric)."""
    states: np.ndarray
    """(n, K, n_x) true (noise-free) plant states at the start of step k."""
    policy_name: str = ""
    """Name of the policy that acted."""
    policy_params: list[dict[str, Any]] = field(default_factory=list)
    """Per-episode policy parameters (e.g. PI gains)."""
    seen: np.ndarray | None = None
    """(n, K, n_obs) what the policy saw, where it differs from ``observations`` (a perturbed
    plant's faulty sensors, docs/method.md §12); None otherwise."""

    @property
    def n_episodes(self) -> int:
        """Number of episodes."""
        return int(self.rewards.shape[0])

    @property
    def n_steps(self) -> int:
        """Steps per episode."""
        return int(self.rewards.shape[1])

    @property
    def cumulative_reward(self) -> np.ndarray:
        """(n,) undiscounted return of each episode."""
        return self.rewards.sum(axis=1)

    @property
    def rmse(self) -> np.ndarray:
        """(n, n_err) RMSE of each scaled tracking error over the episode."""
        return np.sqrt(np.mean(self.errors**2, axis=1))

    def columns(self, run_ids: Sequence[int] | None = None) -> dict[str, np.ndarray]:
        """Flat column arrays (episode-major, then step) keyed by dataset column name."""
        n, k = self.n_episodes, self.n_steps
        ids = np.arange(n) if run_ids is None else np.asarray(run_ids, dtype=np.int64)
        if ids.shape != (n,):
            raise PlantError(f"need {n} run ids, got {ids.size}")
        spec = self.spec
        steps = np.arange(k, dtype=np.int64)
        data: dict[str, np.ndarray] = {
            "run_id": np.repeat(ids.astype(np.int64), k),
            "step": np.tile(steps, n),
            "time_min": np.tile(np.asarray(spec.time_min(steps), dtype=np.float64), n),
            "reward": self.rewards.reshape(-1).astype(np.float64),
            "err_metric": self.metrics.reshape(-1).astype(np.float64),
        }
        groups = (
            (spec.observation_names, self.observations),
            (spec.errors, self.errors),
            (spec.integrators, self.integrators),
            (spec.action_names, self.actions),
        )
        for names, values in groups:
            for j, name in enumerate(names):
                data[name] = values[:, :, j].reshape(-1).astype(np.float64)
        out = {c: data[c] for c in spec.columns}
        if self.seen is not None:
            for j, name in enumerate(spec.observation_names):
                out[f"seen_{name}"] = self.seen[:, :, j].reshape(-1).astype(np.float64)
        return out

    def to_pandas(self, run_ids: Sequence[int] | None = None) -> pd.DataFrame:
        """A frame with exactly ``spec.columns`` (float64 signals, int64 run_id/step)."""
        import pandas as pd

        return pd.DataFrame(self.columns(run_ids))


def simulator_for(
    plant: str | PlantDefinition | Plant,
    *,
    n_steps: int | None = None,
    plant_params: dict[str, Any] | None = None,
) -> Plant:
    """A simulator from a plant definition (or its name) or an instance (params/n_steps applied).

    Raises:
        PlantError: An unknown plant or parameter, or a plant without a simulator.
    """
    if isinstance(plant, Plant):
        if plant_params:
            raise PlantError("plant_params cannot be combined with a plant instance")
        if n_steps is not None and int(n_steps) != plant.n_steps:
            plant = copy.copy(plant)
            plant.n_steps = int(n_steps)
            if plant.n_steps < 1:
                raise PlantError(f"n_steps must be at least 1 (got {plant.n_steps})")
        return plant
    return get_plant(plant).make_simulator(n_steps=n_steps, **(plant_params or {}))


def run_episodes(
    plant: str | PlantDefinition | Plant,
    policy: Policy,
    rngs: Sequence[np.random.Generator],
    *,
    n_steps: int | None = None,
    plant_params: dict[str, Any] | None = None,
    on_step: Callable[[int], None] | None = None,
    perturbations: Sequence[EpisodePerturbation] | None = None,
    resting: np.ndarray | None = None,
) -> Trajectories:
    """Run ``len(rngs)`` closed-loop episodes in lockstep, one generator per episode.

    Args:
        plant: plant definition (or its name) or simulator instance.
        policy: a batched :class:`~hoflon_cli.policies.base.Policy`.
        rngs: one generator per episode; the plant and the policy draw from it in docs/method.md order.
        n_steps: override the episode length.
        plant_params: overrides of the plant's params dataclass.
        on_step: called with k after every step (progress).
        perturbations: one drawn perturbation per episode: the episodes run on a
            :class:`~hoflon_cli.plants.perturb.PerturbedBatch` (observations are then the true
            measurements, ``seen`` what the policy saw).
        resting: the action on the valves before a delayed first action arrives.

    Returns:
        The episodes' :class:`Trajectories`.
    """
    sim = simulator_for(plant, n_steps=n_steps, plant_params=plant_params)
    rngs = list(rngs)
    batch: Any = (
        sim.batch(rngs)
        if perturbations is None
        else PerturbedBatch(sim, rngs, perturbations, resting=resting)
    )
    plants = getattr(batch, "plants", sim)
    n, k_max = batch.n, sim.n_steps
    pspec = sim.spec

    states = batch.reset_state()
    policy.reset(rngs)
    obs = batch.observe()

    out_obs = np.empty((n, k_max, pspec.n_observations))
    out_err = np.empty((n, k_max, len(pspec.errors)))
    out_int = np.empty((n, k_max, len(pspec.integrators)))
    out_act = np.empty((n, k_max, pspec.n_actions))
    out_state = np.empty((n, k_max, states.shape[1]))
    out_rew = np.empty((n, k_max))
    out_metric = np.empty((n, k_max))
    out_seen = None if perturbations is None else np.empty_like(out_obs)
    wants_state = bool(getattr(policy, "wants_true_state", False))
    wants_health = out_seen is not None and hasattr(policy, "observe_health")
    for k in range(k_max):
        if out_seen is None:
            out_obs[:, k] = obs
        else:
            out_obs[:, k] = batch.true_observation
            out_seen[:, k] = obs
        out_state[:, k] = batch.x
        if wants_state:
            policy.observe_state(batch.x.copy(), plants)  # type: ignore[attr-defined]
        if wants_health:
            policy.observe_health(batch.sample_age)  # type: ignore[attr-defined]
        actions = np.asarray(policy.act(obs), dtype=float)
        out_err[:, k] = policy.features.last_errors
        out_int[:, k] = policy.features.integrators
        result = batch.step(actions)
        out_act[:, k] = batch.last_actions  # the validated (fuzz-clipped) applied action
        out_rew[:, k] = result.reward
        out_metric[:, k] = result.metric
        obs = result.observation
        if on_step is not None:
            on_step(k)
    return Trajectories(
        spec=pspec,
        observations=out_obs,
        errors=out_err,
        integrators=out_int,
        actions=out_act,
        rewards=out_rew,
        metrics=out_metric,
        states=out_state,
        policy_name=str(getattr(policy, "name", type(policy).__name__)),
        policy_params=list(policy.params()),
        seen=out_seen,
    )
