"""``hoflon report``: the comparison table (the paper's form), figures, diagnostics, provenance."""

from __future__ import annotations

from typing import Any

import typer

from hoflon_cli.cli import options
from hoflon_cli.cli.common import console, emit, err_console, open_store, resolve_plant

__all__ = ["report"]


_SHORT_HEADERS = {
    "episodes": "n",
    "cumulative reward": "reward",
    "reward / best historical": "÷ best",
    "fraction of oracle": "÷ oracle",
}
_SHORT_LABELS = {
    "Oracle (true model, safety limits kept; not available on a real plant)": "Oracle*",
    "Oracle ignoring the safety limits": "Oracle*, no limits",
    "Best historical run (run ": "Best hist. (run ",
}
_FOOTNOTE = (
    "÷ best: mean reward ÷ the best historical run's; ÷ oracle: ÷ the oracle's mean; "
    "* true model and state, not available on a real plant; 'no limits': ignoring the plant's "
    "safety limits. RMSEs to 3 decimals (all digits in "
    "the report files)."
)
# in the report files; dropped to fit 100 columns (a non-finite episode also counts as failed)
_TERMINAL_DROPS = ("Σ|Δu|", "episodes", "not finite")


def _table(title: str, headers: list[str], cells: list[list[str]]) -> Any:
    """A compact rich table: short headers, no wrapping inside a cell.

    A ``mean ± std`` cell is kept on one line (its spaces are non-breaking), so a narrow
    terminal crops the table instead of breaking a value from its spread.
    """
    from rich import box
    from rich.table import Table

    keep = [i for i, header in enumerate(headers) if header not in _TERMINAL_DROPS]
    table = Table(
        title=title, title_justify="left", box=box.SIMPLE_HEAD, pad_edge=False, show_edge=False,
        collapse_padding=True,
    )  # fmt: skip
    for i in keep:
        header = _SHORT_HEADERS.get(headers[i], headers[i])
        table.add_column(header, justify="left" if i == 0 else "right", no_wrap=True)
    for row in cells:
        label = row[0]
        for long, short in _SHORT_LABELS.items():
            label = label.replace(long, short)
        table.add_row(label, *[row[i].replace(" ± ", "\u00a0±\u00a0") for i in keep[1:]])
    return table


def _render(definition: Any, summary: dict[str, Any], report: Any) -> None:
    from hoflon_cli.report.result_robustness import result_cells
    from hoflon_cli.report.tables import comparison_cells, paper_cells

    spec = definition.spec
    headers, cells = comparison_cells(spec, summary["table"], summary["best_historical"], 3)
    counts = "/".join(dict.fromkeys(str(row["n_episodes"]) for row in summary["table"]))
    change = "".join(f" {label}" for label in definition.transition_record().values())
    title = (
        f"{spec.id}{change}: mean ± std over {counts} episodes (historical: {summary['dataset']})"
    )
    console.print(_table(title, headers, cells))
    console.print(_FOOTNOTE, width=100)
    if summary.get("result_robustness"):
        section = summary["result_robustness"]
        headers, cells = result_cells(section)
        console.print(_table("robustness of the result: reward per episode", headers, cells))
        console.print(section["caption"], width=100)
    if summary.get("scaling"):  # "how much data is enough": the reward columns only
        _render_scaling(summary["scaling"])
    if summary.get("grades"):
        _render_grades(summary["grades"])
    if summary["paper"]["rows"]:
        headers, cells = paper_cells(spec, summary["paper"]["rows"])
        console.print(_table("the paper's Table 10", headers, cells))
        if summary["paper"]["note"]:
            err_console.print(f"note: {summary['paper']['note']}")
    for warning in summary["warnings"]:
        err_console.print(f"[yellow]warning:[/] {warning}")
    console.print(f"report {report.artifact.id}: {report.html_path}")


_SCALING_COLUMNS = (
    "logged runs", "HOFLON median", "HOFLON lowest", "IQL median", "best logged",
    "critic R² (held out)",
)  # fmt: skip


def _render_scaling(section: dict[str, Any]) -> None:
    """The scaling section's table, narrowed to 100 columns (all of it in the report files)."""
    from hoflon_cli.report.scaling import scaling_blocks

    for block in scaling_blocks(section):
        if block[0] == "table":
            headers, cells = block[1], block[2]
            keep = [headers.index(h) for h in _SCALING_COLUMNS if h in headers]
            console.print(
                _table(
                    f"how much data is enough ({section['artifact']})",
                    [headers[i] for i in keep],
                    [[row[i] for i in keep] for row in cells],
                )
            )


_GRADE_HEADERS = {
    "HOFLON mean": "HOFLON", "IQL mean": "IQL", "PI mean": "PI", "oracle mean": "oracle",
    "HOFLON ÷ oracle": "H÷oracle", "HOFLON > IQL": "H>IQL",
    "HOFLON > best logged": "H>best", "HOFLON > PI median": "H>PI med",
    "models' dataset": "dataset", "episodes": "n", "÷ specialist": "÷ spec.",
}  # fmt: skip
_GRADE_FOOTNOTE = (
    "H÷oracle: HOFLON's mean ÷ the oracle's; H>IQL, H>best, H>PI med: the changes where "
    "HOFLON's mean beats IQL's, the best logged run (seen changes only), the PI's median episode."
)
_GRADE_GROUPS = {"seen (the dataset has runs)": "seen", "unseen, not held out": "unseen"}


def _render_grades(section: dict[str, Any]) -> None:
    """The grade-change section: its table, the default change and the HOFLON ÷ oracle map,
    narrowed to 100 columns (all of it, and the figure, in the report files)."""
    from hoflon_cli.report.grades import default_change_cells, grade_cells, map_cells

    def short(headers: list[str]) -> list[str]:
        return [_GRADE_HEADERS.get(h, h) for h in headers]

    counts = ", ".join(
        f"{strategy} {entry['episodes_per_change']}"
        for strategy, entry in section["rollouts"].items()
    )
    headers, cells = grade_cells(section)
    keep = [i for i, header in enumerate(headers) if header != "IQL ÷ oracle"]  # in the figure
    headers = [headers[i] for i in keep]
    cells = [[_GRADE_GROUPS.get(row[0], row[0]), *[row[i] for i in keep[1:]]] for row in cells]
    title = f"every grade change, mean reward (episodes per change: {counts})"
    console.print(_table(title, short(headers), cells))
    console.print(_GRADE_FOOTNOTE, width=100)
    headers, cells = default_change_cells(section)
    if cells:
        plant = section["dataset"].split("/")[0] + "/" if section["dataset"] else ""
        cells = [[cell.removeprefix(plant) for cell in row] for row in cells]
        console.print(
            _table(f"{headers[0]}: every change beside the specialist", short(headers), cells)
        )
    headers, cells = map_cells(section, "hoflon_vs_oracle")
    console.print(_table("HOFLON ÷ oracle († held out, * unseen)", headers, cells))
    for note in section["notes"]:
        console.print(f"note: {note}", width=100)


def report(
    ctx: typer.Context,
    plant: str = options.PLANT,
    rollout: list[str] = typer.Option(
        None,
        "--rollout",
        "-r",
        metavar="REF",
        help="Rollout to report, repeatable: a full id (polymerization-cstr/rollout/v3), vN or "
        "a tag. Default: the newest rollout of every strategy.",
    ),
    transition: str = options.TRANSITION,
) -> None:
    """Compare Historical, IQL, HOFLON and PI: the paper's table, figures and provenance.

    Writes a report artifact: report.md, a self-contained report.html, figures, summary.json.

    Example: hoflon report --plant poly --rollout v3 --rollout v4; on a grade change of the
    paper machine: hoflon report --plant paper --transition C-F
    """
    from hoflon_cli.jobs.report import report as run

    definition = resolve_plant(ctx, plant).for_transition(transition)
    result = run(open_store(ctx), definition, tuple(rollout or ()))
    data = {**result.summary, "artifact": result.artifact.id, "path": str(result.artifact.path)}
    emit(ctx, data, lambda: _render(definition, result.summary, result))
