"""``hoflon train-critic``, ``train-aae`` and ``train-iql``: dataset in, frozen artifact out."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import typer

from hoflon_cli.cli import options
from hoflon_cli.cli.common import console, emit, open_store, progress, resolve_plant, stored

__all__ = ["train_critic", "train_aae", "train_iql"]

Headline = Callable[[dict[str, Any]], list[tuple[str, str]]]


def _train(
    ctx: typer.Context, kind: str, plant: str, dataset: str, config: Path | None, seed: int,
    profile: str | None, headline: Headline,
) -> None:  # fmt: skip
    from hoflon_cli.jobs.train import train

    definition = resolve_plant(ctx, plant)
    result = train(
        open_store(ctx), definition, kind, dataset=dataset, config_path=config, seed=seed,
        profile=profile, progress=progress,
    )  # fmt: skip
    art = result.artifact
    data = {"artifact": art.id, "path": str(art.path), "dataset": result.dataset}
    emit(ctx, {**data, "metrics": result.metrics}, lambda: _render(definition, result, headline))


def _render(definition: Any, result: Any, headline: Headline) -> None:
    from rich.table import Table

    kind = result.artifact.kind
    table = Table(title=f"{definition.id}: {kind} trained", show_header=False, title_justify="left")
    table.add_column("what", style="bold")
    table.add_column("value", justify="right")
    table.add_row("artifact", result.artifact.id)
    table.add_row("dataset", result.dataset)
    for what, value in headline(result.metrics):
        table.add_row(what, value)
    targets = result.metrics.get("targets")
    if targets:  # condition = "per-target": one model per target grade
        table.add_row("one model per target", f"{', '.join(targets)} (above: their mean)")
    console.print(table)
    stored(result.artifact)


def _critic_headline(m: dict[str, Any]) -> list[tuple[str, str]]:
    rows = [
        ("hold-out R² (whole runs)", f"{m['r2_holdout_runs']:.4f}"),
        ("train R²", f"{m['r2_train']:.4f}"),
        ("train / test runs", f"{m['n_train_runs']} / {m['n_test_runs']}"),
    ]
    if m.get("members", 1) > 1:  # a bootstrap ensemble: its mean above, its spread below
        rows.append(
            ("members", f"{m['members']} (member 0 alone: R² {m['r2_holdout_runs_member0']:.4f})")
        )
    if m.get("model") == "sparse-gp":
        rows.append(("model", f"sparse GP, {m['inducing']} inducing inputs"))
    if "coverage95_holdout_runs" in m:
        rows += [
            ("95 % intervals cover (hold-out)", f"{100 * m['coverage95_holdout_runs']:.1f} %"),
            (
                "mean σ hold-out / train",
                f"{m['sigma_holdout_mean']:.1f} / {m['sigma_train_mean']:.1f}",
            ),
        ]
    return [*rows, ("train time", f"{m['train_seconds']:.1f} s")]


def _aae_headline(m: dict[str, Any]) -> list[tuple[str, str]]:
    return [
        ("test MSE (scaled [-1,1])", f"{m['test_mse']:.3e}"),
        ("test MSE (dataset units)", f"{m['test_mse_raw']:.3e}"),
        ("epochs", str(m["epochs_run"])),
        ("train time", f"{m['train_seconds']:.1f} s"),
    ]


def _iql_headline(m: dict[str, Any]) -> list[tuple[str, str]]:
    rows = [(f"policy hold-out R² {a}", f"{r:.3f}") for a, r in m["policy_r2_holdout"].items()]
    return [*rows, ("train time", f"{m['train_seconds']:.1f} s")]


def train_critic(
    ctx: typer.Context,
    plant: str = options.PLANT,
    dataset: str = options.DATASET,
    config: Path = options.CONFIG,
    seed: int = options.SEED,
    profile: str = options.PROFILE,
) -> None:
    """Train the XGBoost Q-critic on discounted Monte-Carlo returns.

    Reports R² on whole held-out runs. Example: hoflon train-critic --plant poly --dataset latest
    """
    _train(ctx, "critic", plant, dataset, config, seed, profile, _critic_headline)


def train_aae(
    ctx: typer.Context,
    plant: str = options.PLANT,
    dataset: str = options.DATASET,
    config: Path = options.CONFIG,
    seed: int = options.SEED,
    profile: str = options.PROFILE,
) -> None:
    """Train the adversarial autoencoder that defines the data manifold.

    Shows reconstruction and adversarial losses per epoch and the test MSE on held-out runs.
    Example: hoflon train-aae --plant paper
    """
    _train(ctx, "aae", plant, dataset, config, seed, profile, _aae_headline)


def train_iql(
    ctx: typer.Context,
    plant: str = options.PLANT,
    dataset: str = options.DATASET,
    config: Path = options.CONFIG,
    seed: int = options.SEED,
    profile: str = options.PROFILE,
) -> None:
    """Train the IQL baseline: expectile V, TD Q and an advantage-weighted XGBoost policy.

    Reports the policy's hold-out R² per action. Example: hoflon train-iql --plant poly
    """
    _train(ctx, "iql", plant, dataset, config, seed, profile, _iql_headline)
