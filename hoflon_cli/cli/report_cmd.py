"""``hoflon report``: the comparison table (the paper's form), figures, diagnostics, provenance."""

from __future__ import annotations

from typing import Any

import typer

from hoflon_cli.cli.common import console, emit, err_console, open_store, plant_spec

__all__ = ["report"]


_SHORT_HEADERS = {
    "episodes": "n",
    "cumulative reward": "reward",
    "reward / best historical": "÷ best hist.",
}
_TERMINAL_DROPS = ("Σ|Δu|",)  # in the report files; left out so the table fits 80 columns


def _table(title: str, headers: list[str], cells: list[list[str]]) -> Any:
    """A compact rich table: short headers, the first column unwrapped.

    Cells keep their ``mean ± std`` spaces so that a narrow terminal wraps them at the ``±``
    instead of cutting digits off.
    """
    from rich import box
    from rich.table import Table

    keep = [i for i, header in enumerate(headers) if header not in _TERMINAL_DROPS]
    table = Table(title=title, title_justify="left", box=box.SIMPLE_HEAD, pad_edge=False)
    for i in keep:
        header = _SHORT_HEADERS.get(headers[i], headers[i])
        table.add_column(header, justify="left" if i == 0 else "right", no_wrap=i == 0)
    for row in cells:
        label = row[0].replace("Best historical run (run ", "Best hist. (run ")
        table.add_row(label, *[row[i] for i in keep[1:]])
    return table


def _render(summary: dict[str, Any], report: Any) -> None:
    from hoflon_cli.report.tables import comparison_cells, paper_cells

    spec = plant_spec(summary["plant"]["id"])
    headers, cells = comparison_cells(spec, summary["table"], summary["best_historical"])
    title = f"{spec.id}: mean ± std over episodes (historical: {summary['dataset']})"
    console.print(_table(title, headers, cells))
    if summary["paper"]["rows"]:
        headers, cells = paper_cells(spec, summary["paper"]["rows"])
        console.print(_table("the paper's table (SPEC 7)", headers, cells))
        if summary["paper"]["note"]:
            err_console.print(f"note: {summary['paper']['note']}")
    for warning in summary["warnings"]:
        err_console.print(f"[yellow]warning:[/] {warning}")
    console.print(f"report {report.artifact.id}: {report.html_path}")


def report(
    ctx: typer.Context,
    plant: str = typer.Option(..., "--plant", "-p", help="Plant: poly or paper (or the long ids)."),
    rollout: list[str] = typer.Option(
        None,
        "--rollout",
        "-r",
        metavar="REF",
        help=(
            "Rollout to report, repeatable: a full id (polymerization-cstr/rollout/v3), vN or a "
            "tag. Default: the newest rollout of every strategy."
        ),
    ),
) -> None:
    """Compare Historical, IQL, HOFLON and PI: the paper's table, figures and provenance.

    Writes a report artifact: report.md, a self-contained report.html, figures, summary.json.

    Example: hoflon report --plant poly --rollout v3 --rollout v4
    """
    from hoflon_cli.report.build import build_report

    spec = plant_spec(plant)
    store = open_store(ctx)
    result = build_report(store, spec, tuple(rollout or ()))
    data = {**result.summary, "artifact": result.artifact.id, "path": str(result.artifact.path)}
    emit(ctx, data, lambda: _render(result.summary, result))
