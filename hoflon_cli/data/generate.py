"""Historical dataset generation (the behaviour PI over many runs) and single-episode runs.

Run r of a dataset with root seed s uses ``default_rng(SeedSequence(s).spawn(n_runs)[r])``
(spawn key ``(r,)``). Runs are split into contiguous chunks, each simulated as one lockstep
batch (in a joblib worker when ``jobs > 1``); because an episode's numbers do not depend on its
batch, the frame is identical whatever ``jobs`` is.

Grade changes (docs/method.md §4.1). On a plant with grades, run r of a change other than the
plant's default uses its transition's stream (:meth:`GradeTable.change_spawn_key`), so a
transition's runs are the same in a dataset of that transition alone as in a mixed dataset
(:func:`generate_mixed`, planned once by :func:`plan_mixed`). A dataset holding any such run
has a ``transition`` column; one whose runs are all the default change is written exactly as
before grades existed.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from hoflon_cli import __version__
from hoflon_cli.data.io import TRANSITION_COLUMN, schema_version
from hoflon_cli.data.rollout import Trajectories, run_episodes, simulator_for
from hoflon_cli.errors import ConfigError, PlantError
from hoflon_cli.plants.base import Plant
from hoflon_cli.plants.definition import PlantDefinition
from hoflon_cli.plants.grades import HOLD_OUT_SPAWN_KEY, Transition
from hoflon_cli.plants.registry import get_plant
from hoflon_cli.policies.constant import ConstantPolicy
from hoflon_cli.policies.pi import PIPolicy

if TYPE_CHECKING:  # pragma: no cover
    import pandas as pd

__all__ = [
    "GeneratedDataset",
    "MixedRuns",
    "plan_mixed",
    "generate_dataset",
    "generate_mixed",
    "run_spawn_key",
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


def run_spawn_key(definition: PlantDefinition, run: int) -> tuple[int, ...]:
    """Spawn key of run ``run`` of the plant's task: ``(run,)``, or its grade change's stream."""
    if definition.is_default_transition:
        return (int(run),)
    assert definition.grades is not None and definition.transition is not None
    return definition.grades.change_spawn_key(definition.transition, run)


def _chunk_bounds(n_runs: int, n_chunks: int) -> list[tuple[int, int]]:
    size = math.ceil(n_runs / n_chunks)
    return [(lo, min(lo + size, n_runs)) for lo in range(0, n_runs, size)]


def _run_chunk(
    definition: PlantDefinition,
    plant: Plant,
    seed: int,
    runs: range,
    first_id: int,
    randomize: bool,
) -> tuple[pd.DataFrame, list[dict[str, Any]]]:
    """Runs ``runs`` of the definition's task, numbered from ``first_id`` in the frame."""
    keys = [run_spawn_key(definition, r) for r in runs]
    rngs = [np.random.default_rng(np.random.SeedSequence(seed, spawn_key=k)) for k in keys]
    policy = PIPolicy(definition, randomize=randomize)
    traj = run_episodes(plant, policy, rngs)
    run_ids = range(first_id + runs.start, first_id + runs.stop)
    return traj.to_pandas(run_ids=run_ids), traj.policy_params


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
    definition = get_plant(plant)
    options = _Options(
        _check_int("seed", seed, 0), _check_int("jobs", jobs, 1), n_steps, plant_params,
        randomize_gains, None if n_chunks is None else _check_int("chunks", n_chunks, 1),
        backend, scheduler,
    )  # fmt: skip
    return _generate(definition, [(definition, n_runs)], options, progress)


@dataclass(frozen=True)
class MixedRuns:
    """A mixed dataset's plan, checked and with its held-out changes drawn (:func:`plan_mixed`)."""

    listed: tuple[Transition, ...]
    """The transitions listed, in order."""
    held_out: tuple[Transition, ...]
    """The ones drawn to get no runs, in list order."""
    runs_per_transition: int
    """Runs of every other transition."""
    seed: int
    """The dataset's root seed (it also drew ``held_out``)."""

    @property
    def generated(self) -> tuple[Transition, ...]:
        """The transitions that get runs, in list order."""
        return tuple(t for t in self.listed if t not in self.held_out)

    @property
    def n_runs(self) -> int:
        """Runs of the whole dataset."""
        return self.runs_per_transition * len(self.generated)

    def record(self) -> dict[str, Any]:
        """The file metadata's ``transitions`` entry (JSON-able)."""
        return {
            "listed": [t.label for t in self.listed],
            "held_out": [t.label for t in self.held_out],
            "generated": [t.label for t in self.generated],
            "runs_per_transition": self.runs_per_transition,
            "hold_out_draw": {"entropy": self.seed, "spawn_key": [HOLD_OUT_SPAWN_KEY]},
        }


def plan_mixed(
    plant: str | PlantDefinition,
    transitions: Sequence[Transition],
    runs_per_transition: int,
    seed: int = 0,
    *,
    n_held_out: int = 0,
) -> MixedRuns:
    """Check a mixed dataset's options and draw its held-out transitions, once.

    ``n_held_out`` of ``transitions`` are drawn from the seed's hold-out stream
    (:meth:`GradeTable.held_out`); the others get ``runs_per_transition`` runs each.

    Raises:
        PlantError: A plant without grades, an empty list, a hold-out that leaves nothing to
            generate.
        ConfigError: Non-positive counts.
    """
    definition = get_plant(plant)
    grades = definition.grades
    if grades is None:
        raise PlantError(f"plant {definition.short} has no grades: it has one task to generate")
    if not transitions:
        raise PlantError("--transitions needs at least one transition")
    per_transition = _check_int("--runs-per-transition", runs_per_transition, 1)
    seed = _check_int("seed", seed, 0)
    held_out = grades.held_out(tuple(transitions), _check_int("--hold-out", n_held_out, 0), seed)
    return MixedRuns(tuple(transitions), held_out, per_transition, seed)


def generate_mixed(
    plant: str | PlantDefinition,
    runs: MixedRuns,
    *,
    jobs: int = 1,
    progress: Callable[[int], None] | None = None,
    n_steps: int | None = None,
    plant_params: dict[str, Any] | None = None,
    backend: str = "local",
    scheduler: str | None = None,
) -> GeneratedDataset:
    """Behaviour-PI runs of several grade changes in one dataset (docs/method.md §4.1).

    ``runs`` (:func:`plan_mixed`) says which: each generated transition gets
    ``runs.runs_per_transition`` runs, numbered on in list order, each the same as in a dataset
    of that transition alone; the held-out ones get none. The frame's ``transition`` column
    names each run's change; the metadata records the list, the held-out transitions and how
    they were drawn.

    Raises:
        PlantError: A plant without grades.
        ConfigError: A bad worker count.
    """
    definition = get_plant(plant)
    if definition.grades is None:
        raise PlantError(f"plant {definition.short} has no grades: it has one task to generate")
    per_transition = runs.runs_per_transition
    groups = [(definition.for_transition(t.label), per_transition) for t in runs.generated]
    options = _Options(
        runs.seed, _check_int("jobs", jobs, 1), n_steps, plant_params, True, None, backend,
        scheduler,
    )  # fmt: skip
    generated = _generate(definition, groups, options, progress)
    generated.metadata["transitions"] = runs.record()
    return generated


@dataclass(frozen=True)
class _Options:
    seed: int
    jobs: int
    n_steps: int | None
    plant_params: dict[str, Any] | None
    randomize: bool
    n_chunks: int | None
    backend: str
    scheduler: str | None


def _generate(
    definition: PlantDefinition,
    groups: Sequence[tuple[PlantDefinition, int]],
    options: _Options,
    progress: Callable[[int], None] | None,
) -> GeneratedDataset:
    """Runs of each (task, count) group, numbered on from group to group, as one dataset."""
    from hoflon_cli.parallel import run_chunks

    tasks, sizes, first_id = [], [], 0
    sims = [
        simulator_for(task, n_steps=options.n_steps, plant_params=options.plant_params)
        for task, _ in groups
    ]
    for (task, n_runs), sim in zip(groups, sims, strict=True):
        wanted = options.jobs if options.n_chunks is None else options.n_chunks
        for lo, hi in _chunk_bounds(n_runs, min(n_runs, wanted)):
            tasks.append((task, sim, options.seed, range(lo, hi), first_id, options.randomize))
            sizes.append(hi - lo)
        first_id += n_runs
    parts: list[tuple[pd.DataFrame, list[dict[str, Any]]]] = []
    results = run_chunks(
        _run_chunk, tasks, jobs=options.jobs, backend=options.backend, scheduler=options.scheduler
    )
    for size, part in zip(sizes, results, strict=True):
        parts.append(part)
        if progress is not None:
            progress(size)

    import pandas as pd

    frame = pd.concat([p[0] for p in parts], ignore_index=True)
    labelled = not all(task.is_default_transition for task, _ in groups)
    if labelled:  # every run's change, beside the plant's columns, mapped by run id
        labels = [task.transition_label for task, n in groups for _ in range(n)]
        frame[TRANSITION_COLUMN] = np.array(labels, dtype=object)[frame["run_id"].to_numpy()]
    keys = [run_spawn_key(task, r) for task, n in groups for r in range(n)]
    spec = definition.spec if len(groups) > 1 else groups[0][0].spec
    metadata = {
        "schema_version": schema_version(frame),
        "hoflon_version": __version__,
        "plant_id": spec.id,
        "plant_version": spec.version,
        "plant": spec.to_dict(),
        "plant_params": _jsonable(asdict(sims[0].params)),
        "n_runs": len(keys),
        "n_steps": sims[0].n_steps,
        "root_seed": options.seed,
        "run_seeds": [{"entropy": options.seed, "spawn_key": list(k)} for k in keys],
        "policy": "pi" if options.randomize else "pi-base-gains",
        "policy_params": [g for p in parts for g in p[1]],
    }
    if labelled and len(groups) == 1:
        metadata["transitions"] = {"generated": [groups[0][0].transition_label]}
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

    A grade change other than the plant's default adds the ``transition`` column.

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
    frame = traj.to_pandas(run_ids=[0])
    definition = get_plant(plant)
    if not definition.is_default_transition:  # labelled as a dataset of that change would be
        frame[TRANSITION_COLUMN] = definition.transition_label
    return frame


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

    The generator is ``default_rng(SeedSequence(seed).spawn(1)[0])`` (a grade change other
    than the plant's default: its run-0 stream); a spawned child depends only on its key, so
    with ``policy="pi"`` the episode equals run 0 of ``generate_dataset(plant, n_runs, seed)``
    for any ``n_runs``, and the transition's first run in any mixed dataset of seed ``seed``.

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
    key = run_spawn_key(definition, 0)
    rngs = [
        np.random.default_rng(np.random.SeedSequence(_check_int("seed", seed, 0), spawn_key=key))
    ]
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
