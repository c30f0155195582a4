"""The comparison table in the paper's form, the paper's own numbers, and table rendering.

A row of the comparison is one strategy evaluated over many episodes: mean ± std of the RMSE of
every scaled tracking error and of the cumulative reward (docs/method.md §7), plus the ratio of the mean
reward to the best historical run's reward. Statistics come from
:func:`hoflon_cli.evaluate.metrics.summarize` (population std), the one place that defines them.

Rows are plain JSON-able dicts (they go into ``summary.json`` unchanged); the renderers here
turn lists of cells into Markdown or HTML tables.
"""

from __future__ import annotations

import html
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from hoflon_cli.evaluate.metrics import MOVES, REWARD, metric_columns, metric_label, summarize

if TYPE_CHECKING:
    from hoflon_cli.plants.base import PlantSpec
    from hoflon_cli.plants.definition import ReferenceTable

__all__ = [
    "STRATEGY_ORDER",
    "STRATEGY_LABELS",
    "ORACLE",
    "FRACTION_OF_ORACLE",
    "oracle_fraction",
    "add_oracle_fractions",
    "table_columns",
    "finite_episodes",
    "median_episode",
    "reward_ratio",
    "strategy_row",
    "best_run_row",
    "paper_rows",
    "format_metric",
    "format_mean_std",
    "format_ratio",
    "format_paper",
    "comparison_cells",
    "paper_cells",
    "markdown_table",
    "html_table",
]

STRATEGY_ORDER = ("historical", "iql", "hoflon", "pi", "oracle", "oracle-unconstrained")
"""Display order of the strategies (the paper's: Historical, IQL, HOFLON), the PI loop, then the
true-model oracle (the ceiling, keeping the plant's safety limits) and the oracle that ignores
them."""

ORACLE = "oracle"
"""Strategy name of the true-model oracle (``hoflon control --policy oracle``)."""

STRATEGY_LABELS = {
    "historical": "Historical",
    "iql": "IQL",
    "hoflon": "HOFLON",
    "pi": "PI closed-loop",
    ORACLE: "Oracle (true model, safety limits kept; not available on a real plant)",
    "oracle-unconstrained": "Oracle ignoring the safety limits",
    "hoflon-supervised": "HOFLON behind the supervisor",
}
"""Display name of each strategy."""

FRACTION_OF_ORACLE = "fraction_of_oracle"
"""Row key of a strategy's mean cumulative reward divided by the oracle's (when there is one)."""


def table_columns(spec: PlantSpec) -> list[str]:
    """Metric columns of the comparison: RMSE per tracking error, reward, then Σ|Δu|."""
    return metric_columns(spec)


def finite_episodes(per_episode: pd.DataFrame, spec: PlantSpec) -> pd.DataFrame:
    """The episodes whose every metric is finite (the ones the statistics are taken over)."""
    values = per_episode[metric_columns(spec)].to_numpy(dtype=float)
    return per_episode[np.isfinite(values).all(axis=1)]


def median_episode(per_episode: pd.DataFrame) -> int:
    """``run_id`` of the median-reward episode (the lower middle one for an even count).

    Ties in reward are broken by ``run_id``, so the choice is deterministic.
    """
    ordered = per_episode.sort_values([REWARD, "run_id"], kind="mergesort")
    return int(ordered["run_id"].iloc[(len(ordered) - 1) // 2])


def reward_ratio(mean_reward: float, best_reward: float) -> float | None:
    """mean reward / best historical run's reward; None when the best reward is zero."""
    if best_reward == 0 or not np.isfinite(best_reward):
        return None
    return float(mean_reward / best_reward)


def oracle_fraction(mean_reward: float | None, oracle_reward: float | None) -> float | None:
    """mean reward / the oracle's mean reward; None without a (finite, non-zero) oracle."""
    if mean_reward is None or oracle_reward is None:
        return None
    if oracle_reward == 0 or not np.isfinite(oracle_reward) or not np.isfinite(mean_reward):
        return None
    return float(mean_reward / oracle_reward)


def add_oracle_fractions(rows: Sequence[dict[str, Any]], best: dict[str, Any]) -> float | None:
    """Give every row and the best historical run its fraction of the oracle's mean reward.

    The oracle is the first row whose strategy is :data:`ORACLE`. Without one nothing is added
    (the report then has no "fraction of oracle" column) and None is returned.

    Returns:
        The oracle's mean cumulative reward, or None.
    """
    oracle = next((row for row in rows if row["strategy"] == ORACLE), None)
    if oracle is None:
        return None
    stats = oracle["metrics"].get(REWARD)
    oracle_mean = None if not stats else float(stats["mean"])
    for row in rows:
        mean = (row["metrics"].get(REWARD) or {}).get("mean")
        row[FRACTION_OF_ORACLE] = oracle_fraction(mean, oracle_mean)
    best[FRACTION_OF_ORACLE] = oracle_fraction(best["metrics"][REWARD], oracle_mean)
    return oracle_mean


def strategy_row(
    spec: PlantSpec,
    per_episode: pd.DataFrame,
    *,
    key: str,
    strategy: str,
    label: str,
    source: str,
    best_reward: float,
) -> dict[str, Any]:
    """One row of the comparison: statistics over the finite episodes of one strategy.

    Args:
        spec: The plant spec (metric columns).
        per_episode: One row per episode: ``run_id`` and the metric columns.
        key: Unique key of the row (``historical`` or the rollout's artifact id).
        strategy: ``historical``, ``hoflon``, ``iql``, ``pi`` (or another strategy name).
        label: Display name.
        source: Artifact id the episodes come from.
        best_reward: The best historical run's cumulative reward (for the ratio).

    Returns:
        ``{key, strategy, label, source, n_episodes, n_excluded, metrics: {column: {mean, std,
        min, max}}, reward_ratio_to_best_historical, median_episode: {run_id, reward}}``.
    """
    finite = finite_episodes(per_episode, spec)
    row: dict[str, Any] = {
        "key": key,
        "strategy": strategy,
        "label": label,
        "source": source,
        "n_episodes": int(len(finite)),
        "n_excluded": int(len(per_episode) - len(finite)),
    }
    if finite.empty:
        row.update(metrics={}, reward_ratio_to_best_historical=None, median_episode=None)
        return row
    stats = summarize(finite, spec)
    row["metrics"] = {column: stats["metrics"][column].to_dict() for column in metric_columns(spec)}
    row["reward_ratio_to_best_historical"] = reward_ratio(
        stats["metrics"][REWARD].mean, best_reward
    )
    median = median_episode(finite)
    reward = float(finite.loc[finite["run_id"] == median, REWARD].iloc[0])
    row["median_episode"] = {"run_id": median, REWARD: reward}
    return row


def best_run_row(spec: PlantSpec, per_episode: pd.DataFrame, *, source: str) -> dict[str, Any]:
    """The best historical run (highest cumulative reward): ``{run_id, source, metrics}``."""
    best = summarize(finite_episodes(per_episode, spec), spec)["best"]
    return {
        "run_id": int(best["run_id"]),
        "source": source,
        "metrics": {column: float(best[column]) for column in metric_columns(spec)},
    }


def paper_rows(reference: ReferenceTable | None) -> list[dict[str, Any]]:
    """The paper's rows for a plant (its definition's ``reference``; empty without one).

    Each row: ``{strategy, label, metrics: {column: {mean, std} | None}}``.
    """
    table = reference.rows if reference is not None else {}
    rows = []
    for strategy in STRATEGY_ORDER:
        if strategy not in table:
            continue
        metrics = {
            column: None if value is None else {"mean": value[0], "std": value[1]}
            for column, value in table[strategy].items()
        }
        rows.append({"strategy": strategy, "label": STRATEGY_LABELS[strategy], "metrics": metrics})
    return rows


def format_metric(column: str, value: float | None, rmse_digits: int = 4) -> str:
    """A table cell for one number: RMSE to 4 decimals, reward and Σ|Δu| to 1; "—" for None."""
    if value is None or not np.isfinite(value):
        return "—"
    if column.startswith("rmse_"):
        return f"{value:.{rmse_digits}f}"
    return f"{value:.1f}"


def format_mean_std(column: str, stats: dict[str, float] | None, rmse_digits: int = 4) -> str:
    """``mean ± std`` of a ``{mean, std}`` dict in the column's format; "—" for None."""
    if not stats:
        return "—"
    mean = format_metric(column, stats["mean"], rmse_digits)
    return f"{mean} ± {format_metric(column, stats['std'], rmse_digits)}"


def format_ratio(value: float | None) -> str:
    """A reward ratio to 3 decimals; "—" for None."""
    return "—" if value is None else f"{value:.3f}"


def _headers(spec: PlantSpec, columns: Sequence[str]) -> list[str]:
    return [metric_label(spec, column) for column in columns]


def comparison_cells(
    spec: PlantSpec, rows: Sequence[dict[str, Any]], best: dict[str, Any], rmse_digits: int = 4
) -> tuple[list[str], list[list[str]]]:
    """Header and cells of the comparison table (strategies, then the best historical run).

    A "fraction of oracle" column (mean reward / the oracle's mean reward) follows when the rows
    carry :data:`FRACTION_OF_ORACLE` (see :func:`add_oracle_fractions`). ``rmse_digits`` = 3
    gives the paper's precision (the terminal's compact table).
    """
    columns = table_columns(spec)
    with_oracle = any(FRACTION_OF_ORACLE in row for row in rows)
    headers = ["strategy", "episodes", *_headers(spec, columns), "reward / best historical"]
    if with_oracle:
        headers.append("fraction of oracle")
    cells = []
    for row in rows:
        cells.append(
            [
                row["label"],
                str(row["n_episodes"]),
                *[format_mean_std(c, row["metrics"].get(c), rmse_digits) for c in columns],
                format_ratio(row["reward_ratio_to_best_historical"]),
                *([format_ratio(row.get(FRACTION_OF_ORACLE))] if with_oracle else []),
            ]
        )
    best_reward = best["metrics"][REWARD]
    cells.append(
        [
            f"Best historical run (run {best['run_id']})",
            "1",
            *[format_metric(c, best["metrics"][c], rmse_digits) for c in columns],
            format_ratio(reward_ratio(best_reward, best_reward)),
            *([format_ratio(best.get(FRACTION_OF_ORACLE))] if with_oracle else []),
        ]
    )
    return headers, cells


def paper_cells(
    spec: PlantSpec, rows: Sequence[dict[str, Any]]
) -> tuple[list[str], list[list[str]]]:
    """Header and cells of the paper's table, in the same columns (Σ|Δu| is not in the paper)."""
    columns = [c for c in table_columns(spec) if c != MOVES]
    headers = ["strategy (paper)", *_headers(spec, columns)]
    cells = []
    for row in rows:
        cells.append(
            [row["label"], *[format_paper(c, row["metrics"].get(c, None)) for c in columns]]
        )
    return headers, cells


def format_paper(column: str, stats: dict[str, float] | None) -> str:
    """A paper cell: RMSE to the paper's 3 decimals, reward to 0; "—" where not quoted."""
    if not stats:
        return "— (see note)" if column == REWARD else "—"
    if column.startswith("rmse_"):
        return f"{stats['mean']:.3f} ± {stats['std']:.3f}"
    return f"{stats['mean']:.0f} ± {stats['std']:.0f}"


def _markdown_cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _numeric(cells: Sequence[Sequence[str]], column: int) -> bool:
    values = [str(row[column]) for row in cells if str(row[column]) not in ("", "—")]
    return bool(values) and all(v[0].isdigit() or v[0] in "+-−." for v in values)


def markdown_table(headers: Sequence[str], cells: Sequence[Sequence[str]]) -> str:
    """A GitHub-flavoured Markdown table; numeric columns right-aligned, the rest left."""
    lines = ["| " + " | ".join(_markdown_cell(h) for h in headers) + " |"]
    align = ["---:" if i > 0 and _numeric(cells, i) else ":---" for i in range(len(headers))]
    lines.append("|" + "|".join(align) + "|")
    for row in cells:
        lines.append("| " + " | ".join(_markdown_cell(c) for c in row) + " |")
    return "\n".join(lines)


def html_table(
    headers: Sequence[str], cells: Sequence[Sequence[str]], *, css_class: str = ""
) -> str:
    """An HTML ``<table>`` with escaped cells (first column as row headers).

    Cells of non-numeric columns get ``class="text"`` (left-aligned by the report's CSS).
    """
    attr = f' class="{html.escape(css_class)}"' if css_class else ""
    text = [i > 0 and not _numeric(cells, i) for i in range(len(headers))]
    parts = [f"<table{attr}>", "<thead><tr>"]
    parts += [f"<th>{html.escape(str(h))}</th>" for h in headers]
    parts.append("</tr></thead><tbody>")
    for row in cells:
        parts.append("<tr>")
        for i, cell in enumerate(row):
            tag = "th" if i == 0 else "td"
            klass = ' class="text"' if text[i] else ""
            parts.append(f"<{tag}{klass}>{html.escape(str(cell))}</{tag}>")
        parts.append("</tr>")
    parts.append("</tbody></table>")
    return "".join(parts)
