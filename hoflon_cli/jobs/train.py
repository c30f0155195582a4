"""Training jobs: a dataset in, a frozen model artifact out (critic, AAE or IQL).

All three share one flow (:func:`train`): the effective config (the plant's defaults, a profile,
a user file), the dataset (validated), the writability check, the training, then the model, its
diagnostic figures and its manifest written atomically. Nothing is written when a step fails.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hoflon_cli.errors import HoflonError
from hoflon_cli.jobs.data import load_dataset, relative_to_targets, runs_by_target, with_targets
from hoflon_cli.jobs.store import Commit, ProgressFactory, no_progress
from hoflon_cli.plants.base import PlantSpec
from hoflon_cli.plants.definition import PlantDefinition
from hoflon_cli.store import Artifact, ArtifactStore

__all__ = ["TrainResult", "KINDS", "train"]


@dataclass(frozen=True)
class TrainResult:
    """A committed model artifact."""

    artifact: Artifact
    dataset: str
    """Where the training data came from (artifact id or file)."""
    metrics: dict[str, Any]


def _physical(spec: PlantSpec) -> tuple[dict[str, str], dict[str, Callable[[Any], Any]]]:
    """Units and dataset->physical transforms for figure axes, from the plant's signal spec."""
    units = {s.name: s.unit for s in spec.signals}
    transforms = {s.name: s.to_physical for s in spec.signals}
    units["time_min"] = "min"
    return units, transforms


def _critic_figures(model: Any, frame: Any, spec: PlantSpec, directory: Path) -> list[str]:
    from hoflon_cli.report.figures import (
        critic_surface_figure,
        representative_state,
        save_figure,
    )

    actions = [s.name for s in spec.actions]
    if len(actions) != 2:  # a 2-D surface only makes sense for two actions (the poly plant)
        return []
    units, transforms = _physical(spec)
    fig = critic_surface_figure(
        model,
        representative_state(frame, spec.critic_features),
        actions,
        low=spec.action_low,
        high=spec.action_high,
        data_actions=frame[actions].to_numpy(),
        units=units,
        transforms=transforms,
        title=f"{spec.title}: Q̂ over the action space (median state at mid-episode)",
    )
    save_figure(fig, directory / "critic_surface.png", dpi=120)
    return ["critic_surface.png"]


def _aae_figures(model: Any, frame: Any, spec: PlantSpec, directory: Path) -> list[str]:
    from hoflon_cli.report.figures import reconstruction_figure, save_figure

    units, transforms = _physical(spec)
    held_out = int(frame["run_id"].max())
    fig = reconstruction_figure(
        model,
        frame[frame["run_id"] == held_out],
        units=units,
        transforms=transforms,
        title=f"{spec.title}: AAE reconstruction of held-out run {held_out}",
    )
    save_figure(fig, directory / "aae_reconstruction.png", dpi=120)
    return ["aae_reconstruction.png"]


KINDS = ("critic", "aae", "iql")
"""The model kinds a training job makes."""


@dataclass(frozen=True)
class _Kind:
    """How one model kind is configured, trained and illustrated."""

    config: type
    trainer: Callable[..., tuple[Any, dict[str, Any]]]
    total: Callable[[Any, PlantSpec], int | None]
    """Progress steps of a training (trees, epochs or IQL stages)."""
    figures: Callable[[Any, Any, PlantSpec, Path], list[str]]


def _kind(kind: str) -> _Kind:
    """The trainer of ``kind`` (imported only when it trains: torch and xgboost are heavy)."""
    if kind == "critic":
        from hoflon_cli.learn import critic, critics

        return _Kind(critic.CriticConfig, critics.train_any_critic, _trees, _critic_figures)
    if kind == "aae":
        from hoflon_cli.learn import aae

        return _Kind(aae.AAEConfig, aae.train_aae, _epochs, _aae_figures)
    if kind == "iql":
        from hoflon_cli.learn import iql

        return _Kind(iql.IQLConfig, iql.train_iql, _iql_stages, _no_figures)
    raise HoflonError(f"unknown model kind {kind!r} (known: {', '.join(KINDS)})")


def _trees(config: Any, spec: PlantSpec) -> int:
    if config.model == "sparse-gp":  # its Adam steps
        return int(config.gp.iterations)
    return int(config.n_estimators) * int(config.members)


def _epochs(config: Any, spec: PlantSpec) -> int:
    return int(config.epochs)


def _iql_stages(config: Any, spec: PlantSpec) -> int:
    from hoflon_cli.learn.iql import iql_stage_count

    return iql_stage_count(config, spec.n_actions)


def _no_figures(model: Any, frame: Any, spec: PlantSpec, directory: Path) -> list[str]:
    return []


def _per_target(
    kind: str,
    how: _Kind,
    groups: dict[str, Any],
    spec: PlantSpec,
    config: Any,
    seed: int,
    report: Callable[..., None],
) -> tuple[Any, dict[str, Any]]:
    """One ``kind`` model per target grade, each on the runs towards it (method.md §5.5).

    The members train with ``condition = "none"`` and the same seed. The metrics keep every
    member's under ``targets``; a number is their mean (``train_seconds``: their sum), a list of
    run ids their union (the hold-out runs of every member), a count (``n_…``) their sum.
    """
    import dataclasses

    from hoflon_cli.config import config_to_dict
    from hoflon_cli.learn.per_target import PerTargetModels

    member_config = dataclasses.replace(config, condition="none")
    models, per_target = {}, {}
    for grade, rows in groups.items():
        models[grade], per_target[grade] = how.trainer(
            rows, spec, member_config, seed, progress=report
        )
    metrics: dict[str, Any] = {}
    for key in next(iter(per_target.values())):
        values = [m.get(key) for m in per_target.values()]
        numbers = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)
        if numbers and (key == "train_seconds" or key.startswith("n_")):  # times, counts: sums
            metrics[key] = sum(values)
        elif numbers:
            metrics[key] = float(sum(values) / len(values))
        elif all(isinstance(v, list) and all(isinstance(r, int) for r in v) for v in values):
            metrics[key] = sorted({r for v in values for r in v})
        elif all(isinstance(v, dict) for v in values):  # e.g. IQL's R² per action: the mean
            keys = [k for k in values[0] if all(isinstance(v.get(k), (int, float)) for v in values)]
            metrics[key] = {k: float(sum(v[k] for v in values) / len(values)) for k in keys}
    metrics["targets"] = per_target
    metrics["condition"] = "per-target"
    model = PerTargetModels(kind, spec.id, models, config_to_dict(config), seed)
    return model, metrics


def train(
    store: ArtifactStore,
    plant: PlantDefinition,
    kind: str,
    *,
    dataset: str = "latest",
    config_path: Path | None = None,
    seed: int = 0,
    profile: str | None = None,
    progress: ProgressFactory = no_progress,
) -> TrainResult:
    """Train a ``kind`` model ("critic", "aae" or "iql") on a dataset and commit it.

    Raises:
        HoflonError: An unknown kind or config key, a bad dataset or reference, a store that
            cannot take the artifact (all before the training).
    """
    from hoflon_cli.config import config_to_dict, load_config
    from hoflon_cli.learn.features import library_versions

    how = _kind(kind)
    spec = plant.spec
    config = load_config(how.config, plant, kind, path=config_path, profile=profile)
    data = load_dataset(store, dataset, spec)
    frame = data.frame
    if config.condition == "target":  # the set-point joins the features (method.md §5.5)
        frame = with_targets(frame, plant)
        spec = spec.conditioned()
    elif config.condition == "deviation":  # relative to each run's target (method.md §5.5)
        frame = relative_to_targets(frame, plant)
        spec = spec.relative()
    groups = runs_by_target(frame, plant) if config.condition == "per-target" else None
    commit = Commit(store, kind, spec.id)
    total = how.total(config, spec)
    with progress(f"{spec.short}: {kind}", total * len(groups or [0])) as advance:

        def report(i: int, **fields: Any) -> None:
            advance(1, **fields)

        if groups is None:
            model, metrics = how.trainer(frame, spec, config, seed, progress=report)
        else:
            model, metrics = _per_target(kind, how, groups, spec, config, seed, report)

    def fill(writer: Any) -> None:
        model.save(writer.path)
        figures = [] if groups else how.figures(model, frame, spec, writer.path)
        writer.metrics.update(metrics)
        writer.extra.update(
            {
                "dataset": data.source,
                "profile": profile,
                "config_file": str(config_path) if config_path else None,
                "libraries": library_versions(torch=(kind == "aae")),
                "figures": figures,
            }
        )

    parents = [data.artifact.id] if data.artifact is not None else []
    artifact = commit.write(fill, config=config_to_dict(config), seed=seed, parents=parents)
    return TrainResult(artifact, data.source, metrics)
