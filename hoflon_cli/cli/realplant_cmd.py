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

from hoflon_cli.cli import options
from hoflon_cli.cli.common import (
    console,
    emit,
    err_console,
    key_value_table,
    open_store,
    progress,
    resolve_plant,
)

__all__ = ["import_data", "shadow"]

PLANT_SPEC = typer.Option(
    ...,
    "--plant-spec",
    help="A plant description .toml, an imported plant's name, or poly/paper for the authors' "
    "CSV layouts.",
)
INPUT = typer.Option(..., "--input", "-i", help="The historian log: a .csv or .parquet file.")
LAYOUT = typer.Option(
    None,
    "--layout",
    help="A built-in plant's log layout: authors-poly, authors-paper or hoflon "
    "\\[default: recognised from the header].",
)
RECOMPUTE = typer.Option(
    None,
    "--recompute",
    metavar="COLUMN",
    help="Replace a derived column the log carries (e.g. int1) by its recomputation instead of "
    "checking it; repeatable or comma-separated.",
)


def import_data(
    ctx: typer.Context,
    plant_description: str = PLANT_SPEC,
    input_path: Path = INPUT,
    tag: str = options.TAG,
    layout: str = LAYOUT,
    recompute: list[str] = RECOMPUTE,
) -> None:
    """Validate a plant's log and store it as a dataset, recomputing what the log does not carry.

    Checks columns, units, bounds, missing values, sampling gaps and episode boundaries, and
    every derived column the log carries against its recomputation; every problem is one line
    naming the column and row.
    Example: hoflon import-data --plant-spec plant.toml --input logs.csv --tag first-logs
    """
    from hoflon_cli.jobs.importing import import_data as run

    columns = [c.strip() for item in recompute or [] for c in item.split(",") if c.strip()]
    result = run(
        open_store(ctx), plant_description, input_path, tag=tag, layout=layout, recompute=columns
    )
    imported, art = result.imported, result.artifact
    data = {
        "artifact": art.id,
        "path": str(art.path),
        "plant": imported.spec.id,
        "layout": imported.metadata["source"]["layout"],
        "tag": tag,
        "units_checked": imported.units,
        "checked": imported.metadata["checked"],
        "recomputed": imported.metadata["recomputed"],
        "episodes": imported.episodes,
        **result.metrics,
    }
    emit(ctx, data, lambda: _render_import(result, input_path, tag))


def _render_import(result: Any, input_path: Path, tag: str | None) -> None:
    imported, metrics, art = result.imported, result.metrics, result.artifact
    reward = metrics["cumulative_reward"]
    lengths = [e["n_steps"] for e in imported.episodes]
    units = ", ".join(f"{c} [{u}]" for c, u in imported.units.items())
    rows = [
        ("artifact", art.id),
        ("layout", imported.metadata["source"]["layout"]),
        (
            "rows",
            f"{metrics['rows']:,} ({metrics['n_runs']} episodes, {min(lengths)}–{max(lengths)} steps)",
        ),
        (
            "units checked",
            units
            or (
                "none stated by the log (the description's assumed)"
                if imported.description is not None
                else "— (the plant's scaled units)"
            ),
        ),
        ("checked against their recomputation", ", ".join(imported.metadata["checked"]) or "—"),
        ("cumulative reward", f"{reward['mean']:.1f} ± {reward['std']:.1f}"),
    ]
    if tag:
        rows.append(("tag", tag))
    key_value_table(f"{imported.spec.id}: imported {input_path.name}", rows)
    by_reason: dict[str, list[str]] = {}
    for column, reason in imported.metadata["recomputed"].items():
        by_reason.setdefault(reason, []).append(column)
    for reason, columns in by_reason.items():
        err_console.print(f"recomputed {', '.join(columns)}: {reason}")
    err_console.print(f"stored in {art.path}; next: hoflon train-critic --plant {imported.spec.id}")


RUNS = typer.Option(
    None, "--runs", help="Logged runs to replay: '0,3,7-9' or 'last:5' \\[default: all]."
)
PERCENTILE = typer.Option(
    99.0,
    "--threshold-percentile",
    help="Far-off threshold: this percentile (50/90/95/99) of φ_lat on the training rows.",
)
THRESHOLD = typer.Option(
    None, "--threshold", help="An explicit far-off threshold on φ_lat (overrides)."
)
PLOT_RUN = typer.Option(
    None, "--plot-run", help="Run shown in the figures \\[default: the first replayed]."
)
LOGS = typer.Option(
    "latest", "--dataset", "-d", help="Logs to replay: latest, vN, a tag, an id or a .parquet."
)


def shadow(
    ctx: typer.Context,
    plant: str = options.PLANT,
    dataset: str = LOGS,
    artifact: str = options.ARTIFACT,
    critic: str = options.CRITIC,
    aae: str = options.AAE,
    runs: str = RUNS,
    percentile: float = PERCENTILE,
    threshold: float = THRESHOLD,
    solver: str = options.SOLVER,
    config: Path = options.CONFIG,
    profile: str = options.PROFILE,
    plot_run: int = PLOT_RUN,
    tag: str = options.TAG,
) -> None:
    """Replay logged episodes and show what HOFLON would have done at every logged step.

    Reports per-MV action mismatch, the critic's predicted return of the logged and the
    recommended action, φ_lat of both, and flags far-off recommendations.
    Example: hoflon shadow --plant r101-reactor --dataset latest --artifact latest
    """
    from hoflon_cli.jobs.shadow import shadow as run

    definition = resolve_plant(ctx, plant)
    result = run(
        open_store(ctx), definition, dataset=dataset, artifact=artifact, critic=critic, aae=aae,
        runs=runs, percentile=percentile, threshold=threshold, solver=solver,
        config_path=config, profile=profile, plot_run=plot_run, tag=tag, progress=progress,
    )  # fmt: skip
    art = result.artifact
    data = {
        "artifact": art.id,
        "path": str(art.path),
        "artifacts": result.models.ids(),
        "dataset": result.dataset,
        "summary": result.summary,
        "figures": result.figures,
    }
    emit(ctx, data, lambda: _render_shadow(definition.spec, result))


def _render_shadow(spec: Any, result: Any) -> None:
    from rich.table import Table

    summary = result.summary
    title = (
        f"{spec.id}: shadow replay of {summary['n_runs']} logged run(s), "
        f"{summary['n_steps']} steps ({result.dataset})"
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
    _render_scores(summary)
    console.print(f"shadow {result.artifact.id} ({', '.join(result.models.ids().values())})")
    err_console.print(
        f"stored in {result.artifact.path} (steps.parquet, {', '.join(result.figures)})"
    )


def _render_scores(summary: dict[str, Any]) -> None:
    q, phi, gain = summary["q"], summary["phi"], summary["predicted_improvement"]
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
        ("far-off recommendations", f"{phi['n_far_off']} ({100 * phi['far_off_fraction']:.1f}%)"),
        ("logged rows beyond the threshold", str(phi["n_logged_far_off"])),
    ]
    key_value_table("critic and manifold", rows)
