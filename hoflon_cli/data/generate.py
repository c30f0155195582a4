"""Historical dataset generation (the behaviour PI over many runs) and single-episode runs.

Run r of a dataset with root seed s uses ``default_rng(SeedSequence(s).spawn(n_runs)[r])``.
Runs are split into contiguous chunks, each simulated as one lockstep batch (in a joblib
worker when ``jobs > 1``); because an episode's numbers do not depend on its batch, the frame is
identical whatever ``jobs`` is.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from hoflon_cli import __version__
from hoflon_cli.data.io import DATASET_SCHEMA_VERSION
from hoflon_cli.data.rollout import Trajectories, run_episodes, simulator_for
from hoflon_cli.errors import ConfigError
from hoflon_cli.plants.base import Plant
from hoflon_cli.plants.definition import PlantDefinition
from hoflon_cli.plants.registry import get_plant
from hoflon_cli.policies.constant import ConstantPolicy
from hoflon_cli.policies.pi import PIPolicy

if TYPE_CHECKING:  # pragma: no cover
    import pandas as pd

__all__ = [
    "GeneratedDataset",
    "generate_dataset",
    "run_generators",
    "simulate_episode",
    "simulate_trajectories",
]


@dataclass
class GeneratedDataset:
    """A generated dataset: the frame (``spec.columns``) and its metadata (JSON-able)."""

    frame: pd.DataFrame
    """One row per step, columns exactly ``spec.columns``."""
    metadata: dict[str, Any] = field(default_factory=dict)
    """Plant spec, policy and per-run gains, seeds, schema and package versions."""


def run_generators(seed: int, n_runs: int) -> list[np.random.Generator]:
    """Run r's generator: ``default_rng(SeedSequence(seed).spawn(n_runs)[r])``."""
    return [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(n_runs)]


def _chunk_bounds(n_runs: int, n_chunks: int) -> list[tuple[int, int]]:
    size = math.ceil(n_runs / n_chunks)
    return [(lo, min(lo + size, n_runs)) for lo in range(0, n_runs, size)]


def _run_chunk(
    definition: PlantDefinition,
    plant: Plant,
    seed: int,
    n_runs: int,
    lo: int,
    hi: int,
    randomize: bool,
) -> tuple[pd.DataFrame, list[dict[str, Any]]]:
    seqs = np.random.SeedSequence(seed).spawn(n_runs)[lo:hi]
    rngs = [np.random.default_rng(s) for s in seqs]
    policy = PIPolicy(definition, randomize=randomize)
    traj = run_episodes(plant, policy, rngs)
    return traj.to_pandas(run_ids=range(lo, hi)), traj.policy_params


def _check_int(name: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or int(value) != value or int(value) < minimum:
        raise ConfigError(f"{name} must be an integer >= {minimum} (got {value!r})")
    return int(value)


def generate_dataset(
    plant: str | PlantDefinition,
    n_runs: int,
    seed: int = 0,
    *,
    jobs: int = 1,
    progress: Callable[[int], None] | None = None,
    n_steps: int | None = None,
    plant_params: dict[str, Any] | None = None,
    randomize_gains: bool = True,
    n_chunks: int | None = None,
    backend: str = "local",
    scheduler: str | None = None,
) -> GeneratedDataset:
    """Simulate ``n_runs`` historical PI runs of ``plant``.

    Args:
        plant: the plant's definition (or a registered plant's name).
        n_runs: number of runs (episodes).
        seed: root seed; run r uses ``default_rng(SeedSequence(seed).spawn(n_runs)[r])``.
        jobs: worker processes (joblib); the result does not depend on it.
        progress: called with the number of runs just finished, as chunks complete.
        n_steps: override the episode length.
        plant_params: overrides of the plant's params dataclass (e.g. ``{"integrator": "bdf"}``).
        randomize_gains: False runs every episode with the base gains.
        n_chunks: number of batches to split the runs into (default: ``jobs``); more chunks give
            finer progress at some speed cost. Does not change the result.
        backend: "local" (joblib) or "dask" (see :func:`hoflon_cli.parallel.run_chunks`).
        scheduler: Dask scheduler address; None starts a local cluster of ``jobs`` workers.

    Returns:
        A :class:`GeneratedDataset` (frame with ``spec.columns``; metadata).
    """
    n_runs = _check_int("runs", n_runs, 1)
    jobs = _check_int("jobs", jobs, 1)
    seed = _check_int("seed", seed, 0)
    definition = get_plant(plant)
    sim = simulator_for(definition, n_steps=n_steps, plant_params=plant_params)
    n_chunks = min(n_runs, jobs if n_chunks is None else _check_int("chunks", n_chunks, 1))
    bounds = _chunk_bounds(n_runs, n_chunks)

    from hoflon_cli.parallel import run_chunks

    tasks = [(definition, sim, seed, n_runs, lo, hi, randomize_gains) for lo, hi in bounds]
    parts: list[tuple[pd.DataFrame, list[dict[str, Any]]]] = []
    results = run_chunks(_run_chunk, tasks, jobs=jobs, backend=backend, scheduler=scheduler)
    for (lo, hi), part in zip(bounds, results, strict=True):
        parts.append(part)
        if progress is not None:
            progress(hi - lo)

    import pandas as pd

    frame = pd.concat([p[0] for p in parts], ignore_index=True)
    gains = [g for p in parts for g in p[1]]
    spec = sim.spec
    metadata = {
        "schema_version": DATASET_SCHEMA_VERSION,
        "hoflon_version": __version__,
        "plant_id": spec.id,
        "plant_version": spec.version,
        "plant": spec.to_dict(),
        "plant_params": _jsonable(asdict(sim.params)),
        "n_runs": n_runs,
        "n_steps": sim.n_steps,
        "root_seed": seed,
        "run_seeds": [{"entropy": seed, "spawn_key": [r]} for r in range(n_runs)],
        "policy": "pi" if randomize_gains else "pi-base-gains",
        "policy_params": gains,
    }
    return GeneratedDataset(frame=frame, metadata=metadata)


def simulate_episode(
    plant: str | PlantDefinition,
    *,
    seed: int = 0,
    policy: str = "pi",
    action: Sequence[float] | None = None,
    n_steps: int | None = None,
    plant_params: dict[str, Any] | None = None,
) -> pd.DataFrame:
    """One episode as a dataset-shaped frame (``spec.columns``, run_id 0), for ``hoflon simulate``.

    Arguments as :func:`simulate_trajectories`.
    """
    traj = simulate_trajectories(
        plant,
        seed=seed,
        policy=policy,
        action=action,
        n_steps=n_steps,
        plant_params=plant_params,
    )
    return traj.to_pandas(run_ids=[0])


def simulate_trajectories(
    plant: str | PlantDefinition,
    *,
    seed: int = 0,
    policy: str = "pi",
    action: Sequence[float] | None = None,
    n_steps: int | None = None,
    plant_params: dict[str, Any] | None = None,
) -> Trajectories:
    """One episode as :class:`Trajectories` (with true states and the policy's parameters).

    The generator is ``default_rng(SeedSequence(seed).spawn(1)[0])``; a spawned child depends
    only on its index, so with ``policy="pi"`` the episode equals run 0 of
    ``generate_dataset(plant, n_runs, seed)`` for any ``n_runs``.

    Args:
        plant: the plant's definition (or a registered plant's name).
        seed: root seed of the episode.
        policy: "pi" (gains drawn from the seed), "pi-base" (base gains) or "constant".
        action: the scaled action of ``policy="constant"``.
        n_steps: override the episode length.
        plant_params: overrides of the plant's params dataclass.
    """
    definition = get_plant(plant)
    sim = simulator_for(definition, n_steps=n_steps, plant_params=plant_params)
    rngs = run_generators(_check_int("seed", seed, 0), 1)
    if policy == "constant":
        if action is None:
            raise ConfigError("a constant policy needs an action")
        chosen: Any = ConstantPolicy(definition, action)
    elif policy in ("pi", "pi-base"):
        if action is not None:
            raise ConfigError("an action can only be given with the constant policy")
        chosen = PIPolicy(definition, randomize=policy == "pi")
    else:
        raise ConfigError(f"unknown policy '{policy}' (known: pi, pi-base, constant)")
    return run_episodes(sim, chosen, rngs)


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    return value
