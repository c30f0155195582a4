"""``hoflon train-critic``, ``train-aae`` and ``train-iql``: dataset in, frozen artifact out.

All three share one flow (:func:`_train`): resolve the plant and the effective config, read and
validate the dataset, train, then write the model, its diagnostics and its manifest atomically
into the store. Nothing is written when any step fails.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import typer

from hoflon_cli.cli.common import console, emit, err_console, open_store, plant_spec
from hoflon_cli.cli.common import progress as progress_bar

__all__ = ["train_critic", "train_aae", "train_iql"]

PLANT = typer.Option(
    ...,
    "--plant",
    "-p",
    help="Plant: poly or paper (or the long ids), a plant description .toml, or a plant "
    "imported with import-data.",
)
DATASET = typer.Option(
    "latest",
    "--dataset",
    "-d",
    help="Dataset: latest, vN, a tag, an artifact id, or a .parquet file.",
)
CONFIG = typer.Option(
    None, "--config", "-c", help="TOML file whose [section] overrides the defaults."
)
SEED = typer.Option(0, "--seed", help="Training seed (same seed, same model).")
PROFILE = typer.Option(
    None, "--profile", help="Named settings overlay, e.g. 'small' for a seconds-long toy training."
)


def _physical(spec: Any) -> tuple[dict[str, str], dict[str, Callable[[Any], Any]]]:
    """Units and dataset->physical transforms for figure axes, from the plant's signal spec."""
    units = {s.name: s.unit for s in spec.signals}
    transforms = {s.name: s.to_physical for s in spec.signals}
    units["time_min"] = "min"
    return units, transforms


def _train(
    ctx: typer.Context,
    *,
    kind: str,
    section: str,
    plant: str,
    dataset: str,
    config_path: Path | None,
    seed: int,
    profile: str | None,
    config_cls: type,
    trainer: Callable[..., tuple[Any, dict[str, Any]]],
    total: Callable[[Any], int | None],
    figures: Callable[[Any, Any, Any, Path], list[str]],
    headline: Callable[[dict[str, Any]], list[tuple[str, str]]],
) -> None:
    from hoflon_cli.config import config_to_dict, load_config
    from hoflon_cli.data.io import load_dataset
    from hoflon_cli.learn.features import library_versions

    spec = plant_spec(plant)
    config = load_config(config_cls, spec.short, section, path=config_path, profile=profile)
    store = open_store(ctx)
    data = load_dataset(store, dataset, spec)
    store.check_writable(kind, spec.id)  # before the training, not after it
    with progress_bar(f"{spec.short}: {kind}", total=total(config)) as advance:

        def report(i: int, **fields: Any) -> None:
            advance(1, **fields)

        model, metrics = trainer(data.frame, spec, config, seed, progress=report)
    parents = [data.artifact.id] if data.artifact is not None else []
    effective = config_to_dict(config)
    with store.create(
        kind=kind, plant=spec.id, config=effective, seed=seed, parents=parents
    ) as writer:
        model.save(writer.path)
        figure_files = figures(model, data.frame, spec, writer.path)
        writer.metrics.update(metrics)
        writer.extra.update(
            {
                "dataset": data.source,
                "profile": profile,
                "config_file": str(config_path) if config_path else None,
                "libraries": library_versions(torch=(kind == "aae")),
                "figures": figure_files,
            }
        )
    artifact = writer.artifact
    result = {"artifact": artifact.id, "path": str(artifact.path), "dataset": data.source}
    result["metrics"] = metrics

    def render() -> None:
        from rich.table import Table

        table = Table(title=f"{spec.id}: {kind} trained", show_header=False, title_justify="left")
        table.add_column("what", style="bold")
        table.add_column("value", justify="right")
        table.add_row("artifact", artifact.id)
        table.add_row("dataset", data.source)
        for what, value in headline(metrics):
            table.add_row(what, value)
        console.print(table)
        err_console.print(f"stored in {artifact.path}")

    emit(ctx, result, render)


# ------------------------------------------------------------------------------------- critic


def _critic_figures(model: Any, frame: Any, spec: Any, directory: Path) -> list[str]:
    from hoflon_cli.learn.diagnostics import (
        critic_surface_figure,
        representative_state,
        save_figure,
    )

    actions = [s.name for s in spec.actions]
    if len(actions) != 2:  # a 2-D surface only makes sense for two actions (the poly plant)
        return []
    units, transforms = _physical(spec)
    state = representative_state(frame, spec.critic_features)
    fig = critic_surface_figure(
        model,
        state,
        actions,
        low=spec.action_low,
        high=spec.action_high,
        data_actions=frame[actions].to_numpy(),
        units=units,
        transforms=transforms,
        title=f"{spec.title}: Q̂ over the action space (median state at mid-episode)",
    )
    save_figure(fig, directory / "critic_surface.png")
    return ["critic_surface.png"]


def train_critic(
    ctx: typer.Context,
    plant: str = PLANT,
    dataset: str = DATASET,
    config: Path = CONFIG,
    seed: int = SEED,
    profile: str = PROFILE,
) -> None:
    """Train the XGBoost Q-critic on discounted Monte-Carlo returns (SPEC 5.1).

    Reports R² on whole held-out runs. Example: hoflon train-critic --plant poly --dataset latest
    """
    from hoflon_cli.learn.critic import CriticConfig
    from hoflon_cli.learn.critic import train_critic as fit

    _train(
        ctx,
        kind="critic",
        section="critic",
        plant=plant,
        dataset=dataset,
        config_path=config,
        seed=seed,
        profile=profile,
        config_cls=CriticConfig,
        trainer=fit,
        total=lambda c: c.n_estimators,
        figures=_critic_figures,
        headline=lambda m: [
            ("hold-out R² (whole runs)", f"{m['r2_holdout_runs']:.4f}"),
            ("train R²", f"{m['r2_train']:.4f}"),
            ("train / test runs", f"{m['n_train_runs']} / {m['n_test_runs']}"),
            ("train time", f"{m['train_seconds']:.1f} s"),
        ],
    )


# ---------------------------------------------------------------------------------------- aae


def _aae_figures(model: Any, frame: Any, spec: Any, directory: Path) -> list[str]:
    from hoflon_cli.learn.diagnostics import reconstruction_figure, save_figure

    units, transforms = _physical(spec)
    held_out = int(frame["run_id"].max())
    run = frame[frame["run_id"] == held_out]
    fig = reconstruction_figure(
        model,
        run,
        units=units,
        transforms=transforms,
        title=f"{spec.title}: AAE reconstruction of held-out run {held_out}",
    )
    save_figure(fig, directory / "aae_reconstruction.png")
    return ["aae_reconstruction.png"]


def train_aae(
    ctx: typer.Context,
    plant: str = PLANT,
    dataset: str = DATASET,
    config: Path = CONFIG,
    seed: int = SEED,
    profile: str = PROFILE,
) -> None:
    """Train the adversarial autoencoder that defines the data manifold (SPEC 5.2).

    Shows reconstruction and adversarial losses per epoch and the test MSE on held-out runs.
    Example: hoflon train-aae --plant paper
    """
    from hoflon_cli.learn.aae import AAEConfig
    from hoflon_cli.learn.aae import train_aae as fit

    _train(
        ctx,
        kind="aae",
        section="aae",
        plant=plant,
        dataset=dataset,
        config_path=config,
        seed=seed,
        profile=profile,
        config_cls=AAEConfig,
        trainer=fit,
        total=lambda c: c.epochs,
        figures=_aae_figures,
        headline=lambda m: [
            ("test MSE (scaled [-1,1])", f"{m['test_mse']:.3e}"),
            ("test MSE (dataset units)", f"{m['test_mse_raw']:.3e}"),
            ("epochs", str(m["epochs_run"])),
            ("train time", f"{m['train_seconds']:.1f} s"),
        ],
    )


# ---------------------------------------------------------------------------------------- iql


def train_iql(
    ctx: typer.Context,
    plant: str = PLANT,
    dataset: str = DATASET,
    config: Path = CONFIG,
    seed: int = SEED,
    profile: str = PROFILE,
) -> None:
    """Train the IQL baseline: expectile V, TD Q and an advantage-weighted XGBoost policy (SPEC 5.3).

    Reports the policy's hold-out R² per action. Example: hoflon train-iql --plant poly
    """
    from hoflon_cli.learn.iql import IQLConfig, iql_stage_count
    from hoflon_cli.learn.iql import train_iql as fit

    _train(
        ctx,
        kind="iql",
        section="iql",
        plant=plant,
        dataset=dataset,
        config_path=config,
        seed=seed,
        profile=profile,
        config_cls=IQLConfig,
        trainer=fit,
        total=lambda c: iql_stage_count(c, len(plant_spec(plant).actions)),
        figures=lambda *args: [],
        headline=lambda m: [
            *[(f"policy hold-out R² {a}", f"{r:.3f}") for a, r in m["policy_r2_holdout"].items()],
            ("train time", f"{m['train_seconds']:.1f} s"),
        ],
    )
