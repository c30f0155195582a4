"""The report's layout, rendered as Markdown and as one self-contained HTML file.

:func:`report_document` lays a summary (``summary.json``) out as blocks — headings, paragraphs,
notes, tables, figures, lists — which :func:`render_markdown` and :func:`render_html` render
(every figure embedded in the HTML as base64 PNG: one file, no external resources).
"""

from __future__ import annotations

import base64
import html
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hoflon_cli.report.grades import grade_blocks
from hoflon_cli.report.result_robustness import result_cells
from hoflon_cli.report.robustness import robustness_blocks
from hoflon_cli.report.scaling import scaling_blocks
from hoflon_cli.report.summary import DIAGNOSTIC_LABELS
from hoflon_cli.report.tables import (
    STRATEGY_LABELS,
    comparison_cells,
    html_table,
    markdown_table,
    paper_cells,
)

if TYPE_CHECKING:
    from hoflon_cli.plants.base import PlantSpec

__all__ = ["Block", "report_document", "render_markdown", "render_html"]


Block = tuple[Any, ...]
"""A layout block: ("h", level, text) | ("p", text) | ("note", text) | ("table", headers,
cells) | ("figure", file, title, caption) | ("list", items)."""


def _num(value: Any, digits: int = 4) -> str:
    if value is None:
        return "—"
    if isinstance(value, bool):
        return str(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return f"{value:.{digits}g}"
    return str(value)


def report_document(summary: dict[str, Any], spec: PlantSpec) -> tuple[str, list[Block]]:
    """Title and layout blocks of a report, shared by the Markdown and HTML renderers."""
    plant = summary["plant"]
    title = f"HOFLON report — {plant['title']} ({plant['id']})"
    blocks: list[Block] = []
    blocks.append(
        (
            "p",
            f"Historical data: {summary['dataset']}. Rollouts ({summary['selection']}): "
            + (", ".join(summary["rollouts"]) or "none")
            + ".",
        )
    )
    blocks.append(("h", 2, "Comparison (mean ± std over episodes)"))
    headers, cells = comparison_cells(spec, summary["table"], summary["best_historical"])
    blocks.append(("table", headers, cells))
    units = "; ".join(
        f"one scaled unit of e({u['tracked']}) is {u['per_scaled_unit']:g} {u['unit']}"
        for u in summary["rmse_units"].values()
    )
    blocks.append(
        (
            "p",
            "RMSE of each scaled tracking error over all steps of an episode (as in the paper; "
            f"{units}). Cumulative reward is undiscounted. Σ|Δu| sums the absolute moves of "
            "every action over the episode. 'reward / best historical' divides a strategy's "
            "mean reward by the best historical run's reward. Historical = the runs of the "
            "dataset.",
        )
    )
    if summary.get("oracle_reward_mean") is not None:
        blocks.append(
            (
                "p",
                "The oracle is model predictive control with the simulator's true model and "
                "true state, maximizing the noise-free reward of its predicted trajectory while "
                "keeping the plant's safety limits; it is the ceiling of this comparison and not "
                "available on a real plant. 'Oracle ignoring the safety limits' is the same "
                "without them (the paper's ceiling, which no plant would allow). 'fraction of "
                "oracle' divides a strategy's mean cumulative reward (for the best historical "
                "run: its reward) by the oracle's mean "
                f"({summary['oracle_reward_mean']:.1f}).",
            )
        )
    section = summary.get("result_robustness")
    if section:  # a summary written before the table existed has none
        blocks.append(("h", 2, "Robustness of the result (cumulative reward per episode)"))
        headers, cells = result_cells(section)
        blocks.append(("table", headers, cells))
        blocks.append(("p", section["caption"]))
    if summary["paper"]["rows"]:
        blocks.append(("h", 2, "The paper's Table 10"))
        headers, cells = paper_cells(spec, summary["paper"]["rows"])
        blocks.append(("table", headers, cells))
        if summary["paper"]["note"]:
            blocks.append(("note", summary["paper"]["note"]))
    blocks += robustness_blocks(summary.get("robustness") or [], STRATEGY_LABELS)
    blocks += scaling_blocks(summary.get("scaling"))
    blocks += grade_blocks(summary.get("grades"))
    if summary["figures"]:
        blocks.append(("h", 2, "Figures"))
        for figure in summary["figures"]:
            blocks.append(("figure", figure["file"], figure["title"], figure["caption"]))
    blocks.append(("h", 2, "Training diagnostics"))
    diag_rows = []
    for entries in summary["diagnostics"].values():
        for entry in entries:
            for key, value in entry.items():
                if key == "id":
                    continue
                label = DIAGNOSTIC_LABELS.get(key, key)
                if isinstance(value, dict):
                    for sub, v in value.items():
                        diag_rows.append([entry["id"], f"{label} {sub}", _num(v)])
                else:
                    diag_rows.append([entry["id"], label, _num(value)])
    if diag_rows:
        blocks.append(("table", ["artifact", "diagnostic", "value"], diag_rows))
    else:
        blocks.append(("p", "No critic, AAE or IQL artifact was used by these rollouts."))
    blocks.append(("h", 2, "Control"))
    control_rows = []
    for entry in summary["control"]:
        solve = entry.get("solve_ms") or {}
        solve_text = (
            " / ".join(_num(solve.get(k), 3) for k in ("mean", "median", "p95", "max"))
            if solve
            else "—"
        )
        control_rows.append(
            [
                entry["id"],
                entry["label"],
                str(entry["n_episodes"]),
                str(entry["n_failed"]),
                _num(entry.get("evaluation_seed")),
                _num(entry.get("solver")),
                solve_text,
            ]
        )
    blocks.append(
        (
            "table",
            [
                "rollout",
                "strategy",
                "episodes",
                "not ok",
                "evaluation seed",
                "solver",
                "solve ms (mean / median / p95 / max)",
            ],
            control_rows,
        )
    )
    if summary["warnings"]:
        blocks.append(("h", 2, "Warnings"))
        blocks.append(("list", list(summary["warnings"])))
    blocks.append(("h", 2, "Provenance"))
    prov = summary["provenance"]
    blocks.append(
        (
            "table",
            ["artifact", "created", "seed", "config hash", "config", "hoflon"],
            [
                [
                    a["id"],
                    a["created_at"],
                    _num(a["seed"]),
                    a["config_hash"],
                    a["config_summary"] or "—",
                    _num(a["hoflon_version"]),
                ]
                for a in prov["artifacts"]
            ],
        )
    )
    libs = ", ".join(f"{k} {'/'.join(v)}" for k, v in prov["libraries"].items())
    env = ", ".join(f"{k} {v}" for k, v in prov["environment"].items())
    blocks.append(("p", f"Libraries recorded in the manifests: {libs or 'none recorded'}."))
    blocks.append(("p", f"Report written with: {env}."))
    return title, blocks


def render_markdown(summary: dict[str, Any], spec: PlantSpec) -> str:
    """The report as Markdown; figures are linked as files beside ``report.md``."""
    title, blocks = report_document(summary, spec)
    parts = [f"# {title}"]
    for block in blocks:
        kind = block[0]
        if kind == "h":
            parts.append(f"{'#' * block[1]} {block[2]}")
        elif kind == "p":
            parts.append(block[1])
        elif kind == "note":
            parts.append(f"> **Note.** {block[1]}")
        elif kind == "table":
            parts.append(markdown_table(block[1], block[2]))
        elif kind == "figure":
            parts.append(f"![{block[2]}]({block[1]})\n\n*{block[2]}.* {block[3]}")
        elif kind == "list":
            parts.append("\n".join(f"- {item}" for item in block[1]))
    return "\n\n".join(parts) + "\n"


_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:2rem auto;
max-width:1200px;padding:0 1rem;color:#222;line-height:1.45}
h1{font-size:1.5rem}h2{font-size:1.2rem;margin-top:2rem;border-bottom:1px solid #ddd}
.table{overflow-x:auto;max-width:100%}
table{border-collapse:collapse;margin:.8rem 0;font-size:.9rem}
th,td{border:1px solid #ccc;padding:.25rem .6rem;text-align:right;white-space:nowrap}
thead th{background:#f3f3f3;white-space:normal}thead th:first-child{text-align:left}tbody th,td.text{text-align:left}
tbody th{font-weight:600;white-space:normal;min-width:9rem}td.text{white-space:normal}
.note{background:#fff8e1;border-left:4px solid #f0b400;padding:.5rem .8rem}
figure{margin:1.2rem 0}figure img{max-width:100%;border:1px solid #eee}
figcaption{font-size:.9rem;color:#555}
""".strip()


def render_html(summary: dict[str, Any], spec: PlantSpec, figure_dir: Path) -> str:
    """The report as one self-contained HTML file: inline CSS, figures as base64 PNG."""
    title, blocks = report_document(summary, spec)
    esc = html.escape
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{esc(title)}</title><style>{_CSS}</style></head><body>",
        f"<h1>{esc(title)}</h1>",
    ]
    for block in blocks:
        kind = block[0]
        if kind == "h":
            parts.append(f"<h{block[1]}>{esc(block[2])}</h{block[1]}>")
        elif kind == "p":
            parts.append(f"<p>{esc(block[1])}</p>")
        elif kind == "note":
            parts.append(f'<p class="note"><strong>Note.</strong> {esc(block[1])}</p>')
        elif kind == "table":
            parts.append(f'<div class="table">{html_table(block[1], block[2])}</div>')
        elif kind == "figure":
            data = base64.b64encode((figure_dir / block[1]).read_bytes()).decode("ascii")
            parts.append(
                f'<figure><img alt="{esc(block[2])}" src="data:image/png;base64,{data}">'
                f"<figcaption><strong>{esc(block[2])}.</strong> {esc(block[3])}</figcaption>"
                "</figure>"
            )
        elif kind == "list":
            parts.append("<ul>" + "".join(f"<li>{esc(i)}</li>" for i in block[1]) + "</ul>")
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"
