"""The control job: frozen artifacts in, closed-loop evaluation episodes out (a rollout).

It never trains. It picks the models of the strategy (the lineage rule of
:mod:`hoflon_cli.jobs.models`), builds the policy, runs the episodes through the shared
closed-loop runner and commits a rollout artifact (every step, per-episode metrics, solve times
and, for HOFLON, the objective's terms at the chosen action). On a plant with grades the
episodes run one grade change (``transition``, default the plant's own), recorded in the
rollout's config.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hoflon_cli.errors import HoflonError
from hoflon_cli.jobs.data import historical_metrics
from hoflon_cli.jobs.models import (
    ModelChoice,
    for_change,
    load_critic_and_aae,
    load_iql,
    resolve_models,
)
from hoflon_cli.jobs.store import Commit, ProgressFactory, no_progress
from hoflon_cli.plants.definition import PlantDefinition
from hoflon_cli.store import Artifact, ArtifactStore

__all__ = [
    "STRATEGIES",
    "ControlResult",
    "control",
    "build_policy",
    "control_settings",
    "load_strategy_models",
    "at_rest",
]

STRATEGIES = ("hoflon", "iql", "pi", "oracle", "oracle-unconstrained")
"""What ``hoflon control --policy`` runs."""

ORACLES = ("oracle", "oracle-unconstrained")
"""The true-model oracle keeping the plant's safety limits, and the one that ignores them."""


@dataclass(frozen=True)
class ControlResult:
    """A committed rollout artifact."""

    artifact: Artifact
    models: ModelChoice
    metrics: dict[str, Any]
    """Episode counts, per-metric summaries, the best episode and (logged) solve times."""
    historical: dict[str, Any]
    """The metrics of the dataset the models came from (the comparison's reference)."""


def control_settings(
    plant: PlantDefinition,
    strategy: str,
    *,
    config_path: Path | None = None,
    profile: str | None = None,
    solver: str | None = None,
) -> Any:
    """The strategy's settings: ``[oracle]`` for the oracle, ``[control]`` for the others."""
    from hoflon_cli.config import load_config
    from hoflon_cli.control.config import ControlConfig

    if strategy in ORACLES:  # its own table; it has no learned models and no --solver
        from hoflon_cli.control.oracle import OracleConfig

        settings = load_config(OracleConfig, plant, "oracle", path=config_path, profile=profile)
        if strategy == "oracle-unconstrained":
            settings = dataclasses.replace(settings, honour_limits=False)
        return at_rest(plant, settings, "initial_plan")
    settings = load_config(ControlConfig, plant, "control", path=config_path, profile=profile)
    if solver is not None:
        settings = dataclasses.replace(settings, solver=solver)
    return at_rest(plant, settings, "initial_action")


def at_rest(plant: PlantDefinition, settings: Any, field: str = "initial_action") -> Any:
    """On another grade change, a_{-1} set to the default change's start inputs becomes the
    start grade's: the MVs at rest where the episode starts (docs/method.md §3.6)."""
    if plant.is_default_transition:
        return settings
    grades, change = plant.grades, plant.transition
    assert grades is not None and change is not None
    if tuple(getattr(settings, field)) != tuple(grades.inputs[grades.default.start]):
        return settings  # a value set on purpose stays
    return dataclasses.replace(settings, **{field: tuple(grades.inputs[change.start])})


def load_strategy_models(
    plant: PlantDefinition,
    strategy: str,
    models: ModelChoice,
    settings: Any,
    *,
    select: bool = True,
) -> tuple[Any, ...]:
    """The frozen models a strategy acts with: (critic, AAE) for HOFLON, (policy,) for IQL,
    () for the PI and the oracles. ``select=False`` keeps per-target models whole (for
    :func:`build_policy` to pick each change's)."""
    if strategy == "iql":
        return (load_iql(plant, models, select=select),)
    if strategy == "hoflon":
        return load_critic_and_aae(
            plant, models, manifold_pass=settings.manifold_pass, select=select
        )
    return ()


def build_policy(
    plant: PlantDefinition,
    strategy: str,
    models: ModelChoice,
    settings: Any,
    loaded: tuple[Any, ...] | None = None,
) -> Any:
    """The lockstep policy of a strategy with its frozen models (``loaded``: the models of
    :func:`load_strategy_models`, read once for several grade changes; None reads them)."""
    if strategy in ORACLES:
        from hoflon_cli.control.oracle import OracleController

        agent = OracleController(plant, settings)
        agent.name = strategy
        return agent
    if strategy == "pi":
        from hoflon_cli.policies.pi import PIPolicy

        return PIPolicy(plant, randomize=True)
    if loaded is None:
        loaded = load_strategy_models(plant, strategy, models, settings, select=False)
    loaded = tuple(for_change(model, plant) for model in loaded)  # per-target: the change's
    if strategy == "iql":
        from hoflon_cli.control.iql_policy import IQLController

        return IQLController(plant, *loaded)
    from hoflon_cli.control.controller import HoflonController

    return HoflonController(plant, *loaded, settings)


def _solve_stats(frame: Any) -> dict[str, float] | None:
    if "solve_ms" not in frame.columns:
        return None
    import numpy as np

    solve = frame["solve_ms"].to_numpy()
    return {
        "mean": float(np.mean(solve)),
        "median": float(np.median(solve)),
        "p95": float(np.percentile(solve, 95)),
        "max": float(np.max(solve)),
    }


def _check_counts(**counts: int | None) -> None:
    for name, value in counts.items():
        if value is not None and value < 1:
            raise HoflonError(f"--{name} must be at least 1, got {value}")


def control(
    store: ArtifactStore,
    plant: PlantDefinition,
    strategy: str = "hoflon",
    *,
    episodes: int = 100,
    seed: int = 0,
    jobs: int = 1,
    backend: str = "local",
    scheduler: str | None = None,
    artifact: str = "latest",
    critic: str | None = None,
    aae: str | None = None,
    iql: str | None = None,
    solver: str | None = None,
    config_path: Path | None = None,
    profile: str | None = None,
    steps: int | None = None,
    tag: str | None = None,
    progress: ProgressFactory = no_progress,
    transition: str | None = None,
    transitions: str | None = None,
    validation: bool = False,
) -> ControlResult:
    """Run ``episodes`` evaluation episodes of a strategy and commit the rollout.

    ``transition`` (``"C-F"``) runs the episodes on that grade change: they start near its
    first grade, with its second as the set-point; the models are whichever the lineage rule
    picks (they may have been trained on other changes). ``transitions`` (``"all"`` or
    ``"A-D,C-F"``) runs ``episodes`` episodes of every listed change into one rollout: each
    change's episodes are exactly those of ``transition`` alone, with the same models
    (read once), and the rollout's ``transition`` and ``episode`` columns say which; ``jobs``
    workers (or the Dask backend) then run whole changes side by side.
    ``validation`` draws the episodes from the validation streams (for choosing settings or
    models; the evaluation streams are for the final table), recorded in the rollout's config.

    Raises:
        HoflonError: Bad options, missing or mismatched models, a store that cannot take the
            artifact (all before the episodes).
    """
    from hoflon_cli.config import config_to_dict
    from hoflon_cli.parallel import check_backend

    changes = _changes(plant, transition, transitions)
    spec = changes[0].spec
    if strategy not in STRATEGIES:
        raise HoflonError(
            f"unknown --policy {strategy!r} (choose hoflon, iql, pi, oracle or oracle-unconstrained)"
        )
    _check_counts(episodes=episodes, jobs=jobs, steps=steps)
    check_backend(backend, scheduler)
    options = {"config_path": config_path, "profile": profile, "solver": solver}
    settings = [control_settings(change, strategy, **options) for change in changes]
    commit = Commit(store, "rollout", spec.id, tag)
    models = resolve_models(
        store, spec, strategy, artifact=artifact, critic=critic, aae=aae, iql=iql
    )
    # read (and validate) the historical runs of this change before the episodes, so a bad
    # dataset file fails before the work
    historical = [historical_metrics(models.dataset, change) for change in changes]
    loaded = load_strategy_models(changes[0], strategy, models, settings[0], select=False)
    mixed = transitions is not None
    label = f"{spec.short}: {strategy} episodes" + (f", {len(changes)} changes" if mixed else "")
    purpose = "validation" if validation else "evaluation"
    with progress(label, episodes * len(changes)) as advance:
        if not mixed:  # one change: its chunks of episodes run in parallel
            agent = build_policy(changes[0], strategy, models, settings[0], loaded)
            # an oracle on a plant whose episodes all start alike plans one sequence for all
            # of them, once per worker: one worker is the same episodes for half the work
            workers = 1 if strategy in ORACLES and _one_start(changes[0]) else jobs
            rollout = _episodes(changes[0], agent, episodes, seed, steps, purpose, jobs=workers,
                                progress=advance, backend=backend, scheduler=scheduler)  # fmt: skip
        else:  # several: whole changes run in parallel, each exactly as it runs alone
            from hoflon_cli.parallel import run_chunks

            tasks = [
                (change, build_policy(change, strategy, models, setting, loaded), episodes,
                 seed, steps, purpose)
                for change, setting in zip(changes, settings, strict=True)
            ]  # fmt: skip
            parts = []
            calls = run_chunks(_episodes, tasks, jobs=jobs, backend=backend, scheduler=scheduler)
            for part in calls:
                parts.append(part)
                advance(episodes)
            rollout = _joined(changes, parts, episodes)
    metrics = _rollout_metrics(rollout, episodes * len(changes))
    if mixed:
        metrics["by_transition"] = _by_transition(rollout)
    solver_name = settings[0].solver if strategy == "hoflon" else None
    if strategy in ORACLES:
        from hoflon_cli.control.oracle import solver_name as oracle_solver

        solver_name = oracle_solver(changes[0])
    run_config = {
        "strategy": strategy,
        "plant": spec.id,
        "n_episodes": episodes,
        "n_steps": steps or spec.n_steps,
        "seed": seed,
        **(
            _mixed_record(changes, models.dataset, plant)
            if mixed
            else changes[0].transition_record()
        ),
        "jobs": jobs,
        "solver": solver_name,
        "control": config_to_dict(settings[0]) if strategy in ("hoflon", *ORACLES) else None,
        "safety_limits": rollout.metadata.get("safety_limits", []),
    }
    if validation:
        run_config["purpose"] = "validation"
    extra: dict[str, Any] = {
        "strategy": strategy,
        "artifacts": models.ids(),
        "evaluation_seed": seed,
        "evaluation": rollout.metadata,
        "solver": solver_name,
        "dataset_summary": {
            "cumulative_reward": historical[0].get("cumulative_reward"),
            "best": historical[0].get("best"),
        },
    }
    if mixed:
        extra["dataset_summary"] = {
            change.transition_label: {
                "cumulative_reward": h.get("cumulative_reward"),
                "best": h.get("best"),
            }
            for change, h in zip(changes, historical, strict=True)
        }

    def fill(writer: Any) -> None:
        rollout.frame.to_parquet(writer.path / "steps.parquet", index=False)
        rollout.episodes.to_parquet(writer.path / "episodes.parquet", index=False)
        writer.metrics.update(metrics)
        writer.extra.update(extra)

    parents = [a.id for a in (models.critic, models.aae, models.iql, models.dataset) if a]
    art = commit.write(fill, config=run_config, seed=seed, parents=parents)
    return ControlResult(art, models, metrics, historical[0] if not mixed else {})


def _changes(
    plant: PlantDefinition, transition: str | None, transitions: str | None
) -> list[PlantDefinition]:
    """The plant on each grade change a control run evaluates (one without ``transitions``)."""
    if transitions is None:
        return [plant.for_transition(transition)]
    if transition is not None:
        raise HoflonError("give --transition (one change) or --transitions (several), not both")
    if plant.grades is None:
        raise HoflonError(
            f"plant {plant.short} has no grades: --transitions is for a plant with grade "
            "changes (paper)"
        )
    return [plant.for_transition(t.label) for t in plant.grades.parse_list(transitions)]


def _one_start(plant: PlantDefinition) -> bool:
    """Whether every episode of the plant starts from the same state (the CSTR's does)."""
    import numpy as np

    simulator = plant.make_simulator()
    starts = simulator.initial_state([np.random.default_rng(0), np.random.default_rng(1)])
    return bool(np.array_equal(starts[0], starts[1]))


def _episodes(
    plant: PlantDefinition,
    agent: Any,
    episodes: int,
    seed: int,
    steps: int | None,
    purpose: str,
    *,
    jobs: int = 1,
    progress: Any = None,
    backend: str = "local",
    scheduler: str | None = None,
) -> Any:
    """The rollout of ``episodes`` episodes of one change (a picklable top-level function: a
    worker runs one change of several with it)."""
    from hoflon_cli.evaluate.closed_loop import evaluate

    return evaluate(
        plant, agent, episodes, seed, jobs=jobs, n_steps=steps, progress=progress,
        backend=backend, scheduler=scheduler, safety=True, purpose=purpose,
    )  # fmt: skip


def _joined(changes: list[PlantDefinition], parts: list[Any], episodes: int) -> Any:
    """One rollout of the episodes of several grade changes.

    Change c's episode e becomes run ``c·episodes + e``; its ``transition`` and its ``episode``
    (e, the evaluation stream it ran on) are columns of both tables.
    """
    import pandas as pd

    from hoflon_cli.evaluate.closed_loop import Rollout

    frames, tables = [], []
    for c, (change, part) in enumerate(zip(changes, parts, strict=True)):
        for table, out in ((part.frame, frames), (part.episodes, tables)):
            table = table.copy()
            table.insert(0, "transition", change.transition_label)
            table.insert(1, "episode", table["run_id"].to_numpy())
            table["run_id"] = table["run_id"] + c * episodes
            out.append(table)
    metadata = dict(parts[0].metadata)
    metadata["n_episodes"] = int(sum(p.metadata.get("n_episodes", 0) for p in parts))
    metadata["n_not_ok"] = int(sum(p.metadata.get("n_not_ok", 0) for p in parts))
    metadata["chunks"] = int(sum(p.metadata.get("chunks", 0) for p in parts))
    metadata["transitions"] = [change.transition_label for change in changes]
    return Rollout(
        parts[0].spec,
        pd.concat(frames, ignore_index=True),
        pd.concat(tables, ignore_index=True),
        metadata,
    )


def _rollout_metrics(rollout: Any, episodes: int) -> dict[str, Any]:
    summary = rollout.summary()
    metrics: dict[str, Any] = {
        "n_episodes": episodes,
        "n_not_ok": summary["n_not_ok"],
        **{k: v.to_dict() for k, v in summary.get("metrics", {}).items()},
        "best": summary.get("best"),
    }
    if "violations" in rollout.episodes.columns:
        done = rollout.episodes[rollout.episodes["status"] == "ok"]
        metrics["violations"] = {
            "episodes": int((done["violations"] > 0).sum()),
            "steps": int(done["violations"].sum()),
        }
    solve = _solve_stats(rollout.frame)
    if solve is not None:
        metrics["solve_ms"] = solve
    return metrics


def _by_transition(rollout: Any) -> dict[str, dict[str, Any]]:
    """Cumulative reward of each grade change's finished episodes: n, mean, std, median, min."""
    import numpy as np

    table = rollout.episodes
    done = table[table["status"] == "ok"]
    out: dict[str, dict[str, Any]] = {}
    for label in dict.fromkeys(table["transition"]):
        reward = done.loc[done["transition"] == label, "cumulative_reward"].to_numpy(float)
        out[label] = {
            "n": int(len(reward)),
            "n_not_ok": int((table["transition"] == label).sum() - len(reward)),
            **(
                {
                    "mean": float(np.mean(reward)),
                    "std": float(np.std(reward)),  # as summarize: over the episodes, ddof 0
                    "median": float(np.median(reward)),
                    "min": float(np.min(reward)),
                    "max": float(np.max(reward)),
                }
                if len(reward)
                else {}
            ),
        }
    return out


def _mixed_record(
    changes: list[PlantDefinition], dataset: Artifact | None, plant: PlantDefinition
) -> dict[str, Any]:
    """What a rollout of several changes records: the changes, which of them the models'
    dataset has no runs of (``unseen``), and which of those it held out by its seed."""
    from hoflon_cli.jobs.data import dataset_transitions

    seen = set(dataset_transitions(dataset, plant)) if dataset is not None else set()
    held_out = set((dataset.config.get("held_out") or ()) if dataset is not None else ())
    labels = [change.transition_label for change in changes]
    return {
        "transitions": labels,
        "unseen": [t for t in labels if t not in seen],
        "held_out": [t for t in labels if t in held_out],
    }
