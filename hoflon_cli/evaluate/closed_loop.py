"""Closed-loop evaluation of any lockstep Policy (PI, IQL, HOFLON) on fresh episodes (docs/method.md §7).

Episode seeds. Datasets use ``SeedSequence(seed).spawn(n_runs)[r]``, i.e. spawn key ``(r,)``.
Evaluation episode i uses ``SeedSequence(seed, spawn_key=(EVALUATION_SPAWN_KEY, i))`` and
validation episode i (for choosing controller weights) uses
``SeedSequence(seed, spawn_key=(VALIDATION_SPAWN_KEY, i))``. Spawn keys of different lengths or
different first entries give independent streams, so evaluation, validation and every dataset
drawn from the same root seed never share an episode's noise or initial state.

Episodes run in lockstep chunks of ``chunk_size`` (fixed, independent of ``jobs``) through the
shared rollout engine :func:`hoflon_cli.data.rollout.run_episodes`; with ``jobs > 1`` the chunks
run in joblib workers, and with ``backend="dask"`` on a Dask cluster. An episode's numbers depend neither on its chunk's composition (the
plants, the critic and the stand-in models are elementwise over rows) nor on ``jobs``.

Faults. The engine raises :class:`~hoflon_cli.errors.PlantError` for a whole batch when the
simulator fails (e.g. the stiff integrator underflows); the chunk is then re-run one episode at
a time and the failing episode is reported with status ``failed`` and no rows. An episode whose
observations, actions or rewards turn non-finite keeps its rows with status ``non-finite``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from hoflon_cli.errors import ConfigError, PlantError
from hoflon_cli.plants.base import Plant

if TYPE_CHECKING:
    import pandas as pd

    from hoflon_cli.plants.base import PlantSpec
    from hoflon_cli.plants.definition import PlantDefinition
    from hoflon_cli.plants.perturb import EpisodePerturbation, PerturbationLevel

__all__ = [
    "EVALUATION_SPAWN_KEY",
    "VALIDATION_SPAWN_KEY",
    "DEFAULT_CHUNK_SIZE",
    "Rollout",
    "evaluate",
    "episode_seeds",
    "STATUS_OK",
    "STATUS_FAILED",
    "STATUS_NON_FINITE",
]

EVALUATION_SPAWN_KEY = 0x6576616C
"""First spawn-key entry of evaluation episodes ("eval")."""
VALIDATION_SPAWN_KEY = 0x76616C69
"""First spawn-key entry of validation episodes used to choose weights ("vali")."""
_SPAWN_KEYS = {"evaluation": EVALUATION_SPAWN_KEY, "validation": VALIDATION_SPAWN_KEY}

DEFAULT_CHUNK_SIZE = 50
"""Episodes per lockstep batch (large enough to amortise model calls, fixed for determinism)."""

STATUS_OK = "ok"
STATUS_FAILED = "failed"
STATUS_NON_FINITE = "non-finite"


def episode_seeds(
    seed: int, n_episodes: int, purpose: str = "evaluation"
) -> list[np.random.SeedSequence]:
    """Seed sequences of episodes 0 … n−1 for ``purpose`` ("evaluation" or "validation")."""
    if purpose not in _SPAWN_KEYS:
        raise ConfigError(f"unknown episode purpose '{purpose}' (known: evaluation, validation)")
    key = _SPAWN_KEYS[purpose]
    return [np.random.SeedSequence(int(seed), spawn_key=(key, i)) for i in range(n_episodes)]


@dataclass
class Rollout:
    """Closed-loop episodes of one policy: the per-step frame and per-episode metrics."""

    spec: PlantSpec
    """The plant's spec."""
    frame: pd.DataFrame
    """One row per step: the dataset columns, the policy's step log (HOFLON: objective terms and
    solve time), and ``status``."""
    episodes: pd.DataFrame
    """One row per episode: ``run_id``, the metrics of ``episode_metrics``, ``status``,
    ``message`` and (when logged) ``mean_solve_ms``."""
    metadata: dict[str, Any] = field(default_factory=dict)
    """Policy name, seed, purpose, spawn key, episode count, steps, chunk size."""

    def to_pandas(self) -> pd.DataFrame:
        """The per-step frame."""
        return self.frame

    @property
    def ok(self) -> np.ndarray:
        """Run ids of the episodes that finished with status ok."""
        table = self.episodes
        return table.loc[table["status"] == STATUS_OK, "run_id"].to_numpy()

    def summary(self) -> dict[str, Any]:
        """``summarize`` over the ok episodes plus the count of the others."""
        from hoflon_cli.evaluate.metrics import summarize

        table = self.episodes
        good = table[table["status"] == STATUS_OK]
        out = summarize(good, self.spec) if len(good) else {"n_episodes": 0, "metrics": {}}
        out["n_not_ok"] = int(len(table) - len(good))
        return out


@dataclass
class _ChunkResult:
    frame: pd.DataFrame | None
    status: dict[int, tuple[str, str]]
    perturbations: dict[int, dict[str, Any]] = field(default_factory=dict)


def _draw(
    sim: Plant, level: PerturbationLevel | None, seeds: Sequence[np.random.SeedSequence]
) -> list[EpisodePerturbation] | None:
    """Each episode's perturbation, from its own stream (the same for every policy)."""
    if level is None:
        return None
    from hoflon_cli.plants.perturb import draw_perturbation, perturbation_seed

    return [
        draw_perturbation(
            level,
            sim,
            sim.parameter_groups,
            sim.sensor_spans,
            np.random.default_rng(perturbation_seed(s)),
        )
        for s in seeds
    ]


def _log_columns(policy: Any, n: int, n_steps: int) -> dict[str, np.ndarray]:
    """The policy's step log as flat episode-major columns (empty if it keeps none)."""
    log = getattr(policy, "step_log", None)
    if not log or len(log) != n_steps:
        return {}
    columns = {}
    for name in log[0]:
        values = np.stack([np.asarray(step[name]) for step in log])  # (K, n)
        columns[name] = values.T.reshape(n * n_steps)
    return columns


def _simulate(
    plant: Any,
    policy: Any,
    seeds: Sequence[np.random.SeedSequence],
    run_ids: Sequence[int],
    n_steps: int | None,
    stress: tuple[PerturbationLevel, np.ndarray] | None = None,
    safety: bool = False,
) -> _ChunkResult:
    from hoflon_cli.data.rollout import run_episodes

    rngs = [np.random.default_rng(s) for s in seeds]
    level, resting = (None, None) if stress is None else stress
    drawn = _draw(plant, level, seeds)
    with np.errstate(all="ignore"):
        trajectories = run_episodes(
            plant, policy, rngs, n_steps=n_steps, perturbations=drawn, resting=resting
        )
    n, k = trajectories.n_episodes, trajectories.n_steps
    frame = trajectories.to_pandas(run_ids)
    for name, values in _log_columns(policy, n, k).items():
        frame[name] = values
    if safety:  # on the true states (a noisy reading above a limit is no crossing)
        states = trajectories.states
        true = plant.state_to_observation(states.reshape(n * k, -1)).reshape(n, k, -1)
        first = None if drawn is None else np.array([1 + p.action_delay for p in drawn])
        frame["violation"] = plant.safety.violations(
            trajectories.spec, true, trajectories.actions, first_move=first
        ).reshape(-1)
    finite = (
        np.isfinite(trajectories.observations).all(axis=(1, 2))
        & np.isfinite(trajectories.actions).all(axis=(1, 2))
        & np.isfinite(trajectories.rewards).all(axis=1)
    )
    status = {
        int(r): (STATUS_OK, "") if ok else (STATUS_NON_FINITE, "non-finite signals")
        for r, ok in zip(run_ids, finite, strict=True)
    }
    frame["status"] = np.repeat([status[int(r)][0] for r in run_ids], k)
    described = (
        {}
        if drawn is None
        else {int(r): d.describe(plant) for r, d in zip(run_ids, drawn, strict=True)}
    )
    return _ChunkResult(frame, status, described)


def _run_chunk(
    plant: Any,
    policy: Any,
    seeds: Sequence[np.random.SeedSequence],
    run_ids: Sequence[int],
    n_steps: int | None,
    stress: tuple[PerturbationLevel, np.ndarray] | None = None,
    safety: bool = False,
) -> _ChunkResult:
    """One lockstep batch; on a simulator fault, the episodes one by one."""
    import pandas as pd

    try:
        return _simulate(plant, policy, seeds, run_ids, n_steps, stress, safety)
    except PlantError as err:
        if len(seeds) == 1:
            return _ChunkResult(None, {int(run_ids[0]): (STATUS_FAILED, str(err))})
    frames, status, described = [], {}, {}
    for s, r in zip(seeds, run_ids, strict=True):
        result = _run_chunk(plant, policy, [s], [r], n_steps, stress, safety)
        status.update(result.status)
        described.update(result.perturbations)
        if result.frame is not None:
            frames.append(result.frame)
    frame = pd.concat(frames, ignore_index=True) if frames else None
    return _ChunkResult(frame, status, described)


def evaluate(
    plant: PlantDefinition | Plant | str,
    policy: Any,
    n_episodes: int,
    seed: int,
    *,
    jobs: int = 1,
    n_steps: int | None = None,
    progress: Callable[[int], None] | None = None,
    purpose: str = "evaluation",
    plant_params: dict[str, Any] | None = None,
    chunk_size: int = DEFAULT_CHUNK_SIZE,
    backend: str = "local",
    scheduler: str | None = None,
    perturbation: PerturbationLevel | None = None,
    safety: bool = False,
) -> Rollout:
    """Run ``n_episodes`` fresh closed-loop episodes of ``policy`` and score them.

    Args:
        plant: The plant: its definition (or a registered plant's name), or a simulator.
        policy: A lockstep Policy (``reset(rngs)``, ``act(obs)``, ``features``). It is reset
            for every chunk (its memory lives on the instance); with ``jobs > 1`` each worker
            gets a pickled copy. After a ``jobs=1`` call it holds the last chunk's state.
        n_episodes: Number of episodes (run ids 0 … n−1).
        seed: Root seed; episode i uses the ``purpose`` stream (module docstring).
        jobs: joblib workers for the chunks (results do not depend on it).
        n_steps: Episode length (default: the plant's horizon).
        progress: Called with the number of episodes finished, after each chunk.
        purpose: "evaluation" (final scores) or "validation" (choosing weights).
        plant_params: Overrides of the plant's parameters.
        chunk_size: Episodes per lockstep batch.
        backend: "local" (in this process or joblib workers) or "dask" (a Dask cluster); see
            :func:`hoflon_cli.parallel.run_chunks`. Results do not depend on it.
        scheduler: Dask scheduler address; None starts a local cluster of ``jobs`` workers.
        perturbation: A stress level: every episode runs on its own perturbed plant, drawn
            from the episode's stream (docs/method.md §12); ``episodes`` then carries each
            episode's perturbation, and the frame the ``seen_*`` measurements.
        safety: Count the plant's safety-limit crossings of the true state and the applied
            actions (``violation`` per step, ``violations`` per episode).

    Returns:
        The :class:`Rollout`.

    Raises:
        ConfigError: Non-positive counts or an unknown purpose.
    """
    import pandas as pd

    from hoflon_cli.data.rollout import simulator_for
    from hoflon_cli.evaluate.metrics import episode_metrics

    for name, value in (("n_episodes", n_episodes), ("jobs", jobs), ("chunk_size", chunk_size)):
        if isinstance(value, bool) or int(value) != value or int(value) < 1:
            raise ConfigError(f"{name} must be a positive integer (got {value!r})")
    sim = simulator_for(plant, n_steps=n_steps, plant_params=plant_params)
    plant_spec = sim.spec
    seeds = episode_seeds(seed, n_episodes, purpose)
    chunks = [
        list(range(lo, min(lo + chunk_size, n_episodes))) for lo in range(0, n_episodes, chunk_size)
    ]
    tasks = [(sim, [seeds[i] for i in ids], ids) for ids in chunks]

    from hoflon_cli.parallel import run_chunks

    results: list[_ChunkResult] = []
    stress = None
    if perturbation is not None:
        definition = None if isinstance(plant, (str, Plant)) else plant
        bias = (
            None
            if definition is None or definition.behaviour is None
            else definition.behaviour.bias
        )
        resting = np.clip(
            np.zeros(plant_spec.n_actions) if not bias else np.asarray(bias, dtype=float),
            plant_spec.action_low,
            plant_spec.action_high,
        )
        stress = (perturbation, resting)
    calls = [(p, policy, s, ids, None, stress, safety) for p, s, ids in tasks]
    chunk_results = run_chunks(_run_chunk, calls, jobs=jobs, backend=backend, scheduler=scheduler)
    for (_, _, ids), result in zip(tasks, chunk_results, strict=True):
        results.append(result)
        if progress is not None:
            progress(len(ids))

    frames = [r.frame for r in results if r.frame is not None]
    status: dict[int, tuple[str, str]] = {}
    described: dict[int, dict[str, Any]] = {}
    for r in results:
        status.update(r.status)
        described.update(r.perturbations)
    frame = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()
    episodes = pd.DataFrame(
        {
            "run_id": np.arange(n_episodes, dtype=np.int64),
            "status": [status[i][0] for i in range(n_episodes)],
            "message": [status[i][1] for i in range(n_episodes)],
        }
    )
    if len(frame):
        metrics = episode_metrics(frame, plant_spec)
        if safety:
            metrics["violations"] = (
                frame.groupby("run_id", sort=True)["violation"].sum().astype(np.int64).values
            )
        if "solve_ms" in frame.columns:
            metrics["mean_solve_ms"] = frame.groupby("run_id", sort=True)["solve_ms"].mean().values
        episodes = episodes.merge(metrics, on="run_id", how="left")
    if described:
        table = pd.DataFrame([{"run_id": r, **row} for r, row in sorted(described.items())])
        episodes = episodes.merge(table, on="run_id", how="left")
    metadata = {
        "policy": str(getattr(policy, "name", type(policy).__name__)),
        "plant": plant_spec.id,
        "n_episodes": int(n_episodes),
        "n_steps": int(sim.n_steps),
        "seed": int(seed),
        "purpose": purpose,
        "spawn_key": [_SPAWN_KEYS[purpose], "episode index"],
        "chunk_size": int(chunk_size),
        "n_not_ok": int(sum(1 for s, _ in status.values() if s != STATUS_OK)),
        "chunks": math.ceil(n_episodes / chunk_size),
    }
    if perturbation is not None:
        metadata["perturbation"] = perturbation.to_dict()
    if safety:
        metadata["safety_limits"] = sim.safety.describe()
    return Rollout(plant_spec, frame, episodes, metadata)
