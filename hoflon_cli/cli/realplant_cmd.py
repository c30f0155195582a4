"""``hoflon import-data`` and ``hoflon shadow``: use hoflon on a real plant's historian logs.

``import-data`` validates a log against a plant description (or reads the authors' CSV layout
of a built-in plant) and stores it as a dataset artifact; the description travels with it, so
the plant's name works as ``--plant`` for every offline command afterwards. ``shadow`` replays
logged episodes through the frozen critic + AAE and reports what HOFLON would have done at
every logged step, without touching the plant.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer

from hoflon_cli.cli.common import (
    console,
    emit,
    err_console,
    get_state,
    key_value_table,
    open_store,
    plant_spec,
    tag_new_artifact,
)
from hoflon_cli.cli.common import progress as progress_bar
from hoflon_cli.errors import ArtifactError

__all__ = ["import_data", "shadow"]


def import_data(
    ctx: typer.Context,
    plant_description: str = typer.Option(
        ...,
        "--plant-spec",
        help="A plant description .toml, an imported plant's name, or poly/paper for the "
        "authors' CSV layouts (SPEC 2.5 / 3.5).",
    ),
    input_path: Path = typer.Option(
        ..., "--input", "-i", help="The historian log: a .csv or .parquet file."
    ),
    tag: str = typer.Option(
        None, "--tag", help="Also tag the new dataset artifact with this name."
    ),
) -> None:
    """Validate a historian log against a plant description and store it as a dataset.

    Checks columns, units, bounds, missing values, sampling gaps and episode boundaries; every
    problem is one line naming the column and row.
    Example: hoflon import-data --plant-spec plant.toml --input logs.csv --tag first-logs
    """
    from hoflon_cli.data.importer import import_log, save_import
    from hoflon_cli.plants.description import resolve_description

    description = resolve_description(plant_description, get_state(ctx).store_path)
    store = open_store(ctx)
    if tag is not None:
        from hoflon_cli.store import check_tag_name

        check_tag_name(tag)
    if description is None:
        from hoflon_cli.plants.registry import canonical_name

        imported = import_log(canonical_name(plant_description), input_path)
    else:
        imported = import_log(description, input_path)
    spec = imported.spec
    if tag is not None:
        store.tags("dataset", spec.id)  # a corrupt tags file fails now, not after the commit
    artifact, metrics = save_import(store, imported)
    if tag is not None:
        tag_new_artifact(store, artifact.id, tag)
    layout = imported.metadata["source"]["layout"]
    result = {
        "artifact": artifact.id,
        "path": str(artifact.path),
        "plant": spec.id,
        "layout": layout,
        "tag": tag,
        "units_checked": imported.units,
        "episodes": imported.episodes,
        **metrics,
    }

    def render() -> None:
        reward = metrics["cumulative_reward"]
        lengths = [e["n_steps"] for e in imported.episodes]
        rows = [
            ("artifact", artifact.id),
            ("layout", layout),
            (
                "rows",
                f"{metrics['rows']:,} ({metrics['n_runs']} episodes, {min(lengths)}–"
                f"{max(lengths)} steps)",
            ),
            (
                "units checked",
                ", ".join(f"{c} [{u}]" for c, u in imported.units.items())
                or "none stated by the log (the description's assumed)",
            ),
            ("cumulative reward", f"{reward['mean']:.1f} ± {reward['std']:.1f}"),
        ]
        if tag:
            rows.append(("tag", tag))
        key_value_table(f"{spec.id}: imported {input_path.name}", rows)
        err_console.print(f"stored in {artifact.path}; next: hoflon train-critic --plant {spec.id}")

    emit(ctx, result, render)


def shadow(
    ctx: typer.Context,
    plant: str = typer.Option(
        ..., "--plant", "-p", help="Plant: poly, paper, a description .toml or an imported name."
    ),
    dataset: str = typer.Option(
        "latest", "--dataset", "-d", help="Logs to replay: latest, vN, a tag, an id or a .parquet."
    ),
    artifact: str = typer.Option(
        "latest",
        "--artifact",
        "-a",
        help="latest: the newest critic + AAE of one dataset; or a dataset ref: the newest "
        "models trained on it.",
    ),
    critic: str = typer.Option(None, "--critic", help="Explicit critic artifact (vN, tag or id)."),
    aae: str = typer.Option(None, "--aae", help="Explicit AAE artifact (vN, tag or id)."),
    runs: str = typer.Option(
        None, "--runs", help="Logged runs to replay: '0,3,7-9' or 'last:5' [default: all]."
    ),
    percentile: float = typer.Option(
        99.0,
        "--threshold-percentile",
        help="Far-off threshold: this percentile (50/90/95/99) of φ_lat on the training rows.",
    ),
    threshold: float = typer.Option(
        None, "--threshold", help="An explicit far-off threshold on φ_lat (overrides)."
    ),
    solver: str = typer.Option(None, "--solver", help="HOFLON solver: batched or portfolio."),
    config: Path = typer.Option(
        None, "--config", "-c", help="TOML file whose [control] table overrides the defaults."
    ),
    profile: str = typer.Option(None, "--profile", help="Named settings overlay (e.g. small)."),
    plot_run: int = typer.Option(
        None, "--plot-run", help="Run shown in the figures [default: the first replayed]."
    ),
    tag: str = typer.Option(None, "--tag", help="Also tag the shadow artifact with this name."),
) -> None:
    """Replay logged episodes and show what HOFLON would have done at every logged step.

    Reports per-MV action mismatch, the critic's predicted return of the logged and the
    recommended action, φ_lat of both, and flags far-off recommendations.
    Example: hoflon shadow --plant r101-reactor --dataset latest --artifact latest
    """
    import dataclasses
    import json

    import numpy as np

    from hoflon_cli.cli.control_cmd import resolve_models
    from hoflon_cli.config import config_to_dict, load_config
    from hoflon_cli.control.config import ControlConfig
    from hoflon_cli.data.io import load_dataset
    from hoflon_cli.learn.aae import AdversarialAutoencoder
    from hoflon_cli.learn.critic import QCritic
    from hoflon_cli.shadow import ShadowConfig, parse_runs, shadow_figures, shadow_replay

    spec = plant_spec(plant)
    shadow_config = ShadowConfig(threshold_percentile=percentile, threshold=threshold)
    control = load_config(ControlConfig, spec.short, "control", path=config, profile=profile)
    if solver is not None:
        control = dataclasses.replace(control, solver=solver)  # type: ignore[arg-type]
    if tag is not None:
        from hoflon_cli.store import check_tag_name

        check_tag_name(tag)
    store = open_store(ctx)
    if tag is not None:
        store.tags("shadow", spec.id)
    models = resolve_models(store, spec, "hoflon", artifact=artifact, critic=critic, aae=aae)
    data = load_dataset(store, dataset, spec)
    chosen = parse_runs(runs, [int(r) for r in np.unique(data.frame["run_id"].to_numpy())])
    if plot_run is not None and plot_run not in chosen:
        from hoflon_cli.errors import HoflonError

        raise HoflonError(f"--plot-run {plot_run} is not among the replayed runs")
    q_model = QCritic.load(models.critic.path, plant=spec.id, features=spec.critic_features)
    manifold = AdversarialAutoencoder.load(models.aae.path, plant=spec.id)
    allowed = (tuple(spec.aae_features), tuple(spec.aae_features_with_integrators))
    if tuple(manifold.features) not in allowed:
        raise ArtifactError(
            f"{models.aae.id} has features {list(manifold.features)} unknown to {spec.id}"
        )
    n_rows = int(data.frame["run_id"].isin(chosen).sum())
    store.check_writable("shadow", spec.id)  # before the replay, not after it
    with progress_bar(f"{spec.short}: shadow replay", total=n_rows) as advance:
        result = shadow_replay(
            data.frame,
            spec,
            q_model,
            manifold,
            control,
            shadow_config,
            runs=chosen,
            progress=advance,
        )
    summary = result.summary
    parents = [models.critic.id, models.aae.id]
    if data.artifact is not None and data.artifact.id not in parents:
        parents.append(data.artifact.id)
    if models.dataset.id not in parents:
        parents.append(models.dataset.id)
    run_config = {
        "plant": spec.id,
        "dataset": data.source,
        "runs": chosen,
        "threshold_percentile": percentile,
        "threshold": threshold,
        "control": config_to_dict(control),
    }
    with store.create(
        kind="shadow", plant=spec.id, config=run_config, seed=0, parents=parents
    ) as writer:
        result.steps.to_parquet(writer.path / "steps.parquet", index=False)
        result.episodes.to_parquet(writer.path / "episodes.parquet", index=False)
        (writer.path / "summary.json").write_text(
            json.dumps(summary, indent=2, allow_nan=False) + "\n", encoding="utf-8"
        )
        figures = shadow_figures(result, spec, writer.path, run=plot_run)
        writer.metrics.update(summary)
        writer.extra.update(
            {
                "artifacts": {**models.ids(), "replayed": data.source},
                "figures": figures,
                "profile": profile,
            }
        )
    art = writer.artifact
    if tag is not None:
        tag_new_artifact(store, art.id, tag)
    out: dict[str, Any] = {
        "artifact": art.id,
        "path": str(art.path),
        "artifacts": models.ids(),
        "dataset": data.source,
        "summary": summary,
        "figures": figures,
    }

    def render() -> None:
        from rich.table import Table

        q, phi = summary["q"], summary["phi"]
        title = (
            f"{spec.id}: shadow replay of {summary['n_runs']} logged run(s), "
            f"{summary['n_steps']} steps ({data.source})"
        )
        table = Table(title=title, title_justify="left")
        for column in ("manipulated variable", "mean |a* − a|", "RMS", "max", "steps differing"):
            table.add_column(column, justify="left" if column.startswith("manip") else "right")
        for name, m in summary["actions"].items():
            unit = f" {m['unit']}" if m["unit"] else ""
            table.add_row(
                name,
                f"{m['mean_abs_delta']:.4g}{unit}",
                f"{m['rms_delta']:.4g}{unit}",
                f"{m['max_abs_delta']:.4g}{unit}",
                f"{100 * m['fraction_different']:.0f}%",
            )
        console.print(table)
        gain = summary["predicted_improvement"]
        rows = [
            ("Q̂ of the logged actions (mean)", f"{q['logged_mean']:.2f}"),
            ("Q̂ of the recommendations (mean)", f"{q['recommended_mean']:.2f}"),
            (
                "predicted improvement (mean Q̂ gain, not far off)",
                "—" if gain is None else f"{gain:+.2f}",
            ),
            ("steps with a predicted gain", f"{100 * q['fraction_improved']:.0f}%"),
            (
                "φ_lat logged / recommended (median)",
                f"{phi['logged']['median']:.3g} / {phi['recommended']['median']:.3g}",
            ),
            ("far-off threshold", f"{summary['threshold']:.3g} ({summary['threshold_source']})"),
            (
                "far-off recommendations",
                f"{phi['n_far_off']} ({100 * phi['far_off_fraction']:.1f}%)",
            ),
            ("logged rows beyond the threshold", str(phi["n_logged_far_off"])),
        ]
        key_value_table("critic and manifold", rows)
        console.print(f"shadow {art.id} ({', '.join(models.ids().values())})")
        err_console.print(f"stored in {art.path} (steps.parquet, {', '.join(figures)})")

    emit(ctx, out, render)
