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
from hoflon_cli.jobs.models import ModelChoice, load_critic_and_aae, load_iql, resolve_models
from hoflon_cli.jobs.store import Commit, ProgressFactory, no_progress
from hoflon_cli.plants.definition import PlantDefinition
from hoflon_cli.store import Artifact, ArtifactStore

__all__ = ["STRATEGIES", "ControlResult", "control", "build_policy", "control_settings"]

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
        return _at_rest(plant, settings, "initial_plan")
    settings = load_config(ControlConfig, plant, "control", path=config_path, profile=profile)
    if solver is not None:
        settings = dataclasses.replace(settings, solver=solver)
    return _at_rest(plant, settings, "initial_action")


def _at_rest(plant: PlantDefinition, settings: Any, field: str) -> Any:
    """On another grade change, a_{-1} set to the default change's start inputs becomes the
    start grade's: the MVs at rest where the episode starts (docs/method.md §3.6)."""
    if plant.is_default_transition:
        return settings
    grades, change = plant.grades, plant.transition
    assert grades is not None and change is not None
    if tuple(getattr(settings, field)) != tuple(grades.inputs[grades.default.start]):
        return settings  # a value set on purpose stays
    return dataclasses.replace(settings, **{field: tuple(grades.inputs[change.start])})


def build_policy(plant: PlantDefinition, strategy: str, models: ModelChoice, settings: Any) -> Any:
    """The lockstep policy of a strategy with its frozen models."""
    if strategy in ORACLES:
        from hoflon_cli.control.oracle import OracleController

        agent = OracleController(plant, settings)
        agent.name = strategy
        return agent
    if strategy == "pi":
        from hoflon_cli.policies.pi import PIPolicy

        return PIPolicy(plant, randomize=True)
    if strategy == "iql":
        from hoflon_cli.control.iql_policy import IQLController

        return IQLController(plant, load_iql(plant, models))
    from hoflon_cli.control.controller import HoflonController

    critic, aae = load_critic_and_aae(plant, models, manifold_pass=settings.manifold_pass)
    return HoflonController(plant, critic, aae, settings)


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
) -> ControlResult:
    """Run ``episodes`` evaluation episodes of a strategy and commit the rollout.

    ``transition`` (``"C-F"``) runs the episodes on that grade change: they start near its
    first grade, with its second as the set-point; the models are whichever the lineage rule
    picks (they may have been trained on other changes).

    Raises:
        HoflonError: Bad options, missing or mismatched models, a store that cannot take the
            artifact (all before the episodes).
    """
    from hoflon_cli.config import config_to_dict
    from hoflon_cli.evaluate.closed_loop import evaluate
    from hoflon_cli.parallel import check_backend

    plant = plant.for_transition(transition)
    spec = plant.spec
    if strategy not in STRATEGIES:
        raise HoflonError(
            f"unknown --policy {strategy!r} (choose hoflon, iql, pi, oracle or oracle-unconstrained)"
        )
    _check_counts(episodes=episodes, jobs=jobs, steps=steps)
    check_backend(backend, scheduler)
    settings = control_settings(
        plant, strategy, config_path=config_path, profile=profile, solver=solver
    )
    commit = Commit(store, "rollout", spec.id, tag)
    models = resolve_models(
        store, spec, strategy, artifact=artifact, critic=critic, aae=aae, iql=iql
    )
    # read (and validate) the historical runs of this change before the episodes, so a bad
    # dataset file fails before the work
    historical = historical_metrics(models.dataset, plant)
    agent = build_policy(plant, strategy, models, settings)
    with progress(f"{spec.short}: {strategy} episodes", episodes) as advance:
        rollout = evaluate(
            plant, agent, episodes, seed, jobs=jobs, n_steps=steps, progress=advance,
            backend=backend, scheduler=scheduler, safety=True,
        )  # fmt: skip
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
    solver_name = settings.solver if strategy == "hoflon" else None
    if strategy in ORACLES:
        from hoflon_cli.control.oracle import solver_name as oracle_solver

        solver_name = oracle_solver(plant)
    run_config = {
        "strategy": strategy,
        "plant": spec.id,
        "n_episodes": episodes,
        "n_steps": steps or spec.n_steps,
        "seed": seed,
        **plant.transition_record(),
        "jobs": jobs,
        "solver": solver_name,
        "control": config_to_dict(settings) if strategy in ("hoflon", *ORACLES) else None,
        "safety_limits": rollout.metadata.get("safety_limits", []),
    }

    def fill(writer: Any) -> None:
        rollout.frame.to_parquet(writer.path / "steps.parquet", index=False)
        rollout.episodes.to_parquet(writer.path / "episodes.parquet", index=False)
        writer.metrics.update(metrics)
        writer.extra.update(
            {
                "strategy": strategy,
                "artifacts": models.ids(),
                "evaluation_seed": seed,
                "evaluation": rollout.metadata,
                "solver": solver_name,
                "dataset_summary": {
                    "cumulative_reward": historical.get("cumulative_reward"),
                    "best": historical.get("best"),
                },
            }
        )

    parents = [a.id for a in (models.critic, models.aae, models.iql, models.dataset) if a]
    art = commit.write(fill, config=run_config, seed=seed, parents=parents)
    return ControlResult(art, models, metrics, historical)
