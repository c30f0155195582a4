"""A report's files: figures from the rollouts, ``summary.json``, Markdown and HTML.

:func:`write_report` is everything a report job does between gathering its inputs and
committing its artifact: it computes the summary (:mod:`hoflon_cli.report.summary`), draws the
figures (:mod:`hoflon_cli.report.figures`), and renders the document
(:mod:`hoflon_cli.report.document`) into one directory.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from hoflon_cli.evaluate.metrics import REWARD, episode_metrics
from hoflon_cli.report import figures as fig
from hoflon_cli.report.document import render_html, render_markdown
from hoflon_cli.report.grades import GradeRollout, grade_section
from hoflon_cli.report.robustness import robustness_summary, write_robustness_figure
from hoflon_cli.report.scaling import scaling_section
from hoflon_cli.report.summary import (
    MODEL_FIGURES,
    REPORT_HTML,
    REPORT_MARKDOWN,
    SUMMARY_JSON,
    ReportInputs,
    RolloutData,
    build_summary,
)
from hoflon_cli.report.tables import STRATEGY_LABELS, finite_episodes

__all__ = ["make_figures", "write_report", "report_metrics"]


def _episode(frame: pd.DataFrame, run_id: int) -> pd.DataFrame:
    return frame[frame["run_id"] == run_id]


def make_figures(
    inputs: ReportInputs,
    historical: pd.DataFrame,
    rollouts: Sequence[RolloutData],
    summary: dict[str, Any],
    directory: Path,
    model_figures: dict[str, tuple[str, Path]] | None = None,
) -> list[dict[str, str]]:
    """Write the report's PNGs into ``directory``; returns ``[{file, title, caption}]``.

    ``model_figures`` maps a model kind to (model id, path of the figure its artifact carries);
    those figures are copied beside the report's own.
    """
    spec = inputs.spec
    made: list[dict[str, str]] = []
    rows = {row["key"]: row for row in summary["table"]}
    best_id = int(summary["best_historical"]["run_id"])
    n_runs = int(historical["run_id"].nunique())

    def save(figure: Any, name: str, title: str, caption: str) -> None:
        fig.save_figure(figure, directory / name)
        made.append({"file": name, "title": title, "caption": caption})

    title = f"{spec.title}: historical runs ({inputs.dataset.id})"
    save(
        fig.trajectory_figure(
            spec,
            [(f"best run {best_id}", _episode(historical, best_id))],
            title=title,
            background=historical,
            background_label=f"{n_runs} historical runs",
            styles={f"best run {best_id}": {"color": "k", "lw": 1.6}},
        ),
        "historical.png",
        title,
        f"All {n_runs} historical PI runs (thin grey) and the best run (run {best_id}, highest "
        "cumulative reward), in physical units; dashed: set-points.",
    )

    overlay: list[tuple[str, pd.DataFrame]] = []
    styles: dict[str, dict[str, Any]] = {}
    median = rows["historical"].get("median_episode")
    if median:
        label = f"Historical (run {median['run_id']})"
        overlay.append((label, _episode(historical, median["run_id"])))
        styles[label] = {"color": fig.strategy_color("historical"), "lw": 1.2, "ls": ":"}
    for i, rollout in enumerate(rollouts):
        median = rows[rollout.artifact.id].get("median_episode")
        if rollout.steps is None or not median:
            continue
        label = f"{rollout.label} (episode {median['run_id']})"
        overlay.append((label, _episode(rollout.steps, median["run_id"])))
        styles[label] = {"color": fig.strategy_color(rollout.strategy, i), "lw": 1.5}
    title = f"{spec.title}: median-reward episode of each strategy"
    save(
        fig.trajectory_figure(
            spec,
            overlay,
            title=title,
            background=historical,
            background_label="historical runs",
            styles=styles,
        ),
        "median_episodes.png",
        title,
        "The episode with the median cumulative reward of each strategy, over the historical "
        "runs (thin grey), in physical units; dashed: set-points.",
    )

    groups = [
        ("Historical", "historical", finite_episodes(episode_metrics(historical, spec), spec))
    ]
    groups += [(r.label, r.strategy, finite_episodes(r.per_episode, spec)) for r in rollouts]
    groups = [g for g in groups if len(g[2])]
    title = f"{spec.title}: tracking RMSE per episode"
    save(
        fig.rmse_boxplot_figure(spec, groups, title=title),
        "rmse_boxplot.png",
        title,
        "RMSE of each tracking error over an episode, per strategy, in physical units (right "
        "axis: scaled units, as in the table).",
    )
    best_reward = summary["best_historical"]["metrics"][REWARD]
    title = f"{spec.title}: cumulative reward per episode"
    save(
        fig.reward_boxplot_figure(
            groups, title=title, reference=(f"best historical run ({best_reward:.1f})", best_reward)
        ),
        "reward_boxplot.png",
        title,
        "Cumulative (undiscounted) reward per episode and strategy; dashed: the best "
        "historical run.",
    )

    for kind, (model_id, path) in (model_figures or {}).items():
        name = MODEL_FIGURES[kind]
        shutil.copyfile(path, directory / name)
        what = "critic surface" if kind == "critic" else "AAE reconstruction"
        made.append(
            {
                "file": name,
                "title": f"{spec.title}: {what} ({model_id})",
                "caption": (
                    "Q̂ over the action space at a representative state, with the actions "
                    "the data visited (from the critic artifact)."
                    if kind == "critic"
                    else "AAE reconstruction of a held-out historical run (from the AAE artifact)."
                ),
            }
        )
    return made


def write_report(
    directory: Path,
    inputs: ReportInputs,
    historical: pd.DataFrame,
    rollouts: Sequence[RolloutData],
    model_figures: dict[str, tuple[str, Path]] | None = None,
    stress: Sequence[tuple[Any, dict[str, Any], pd.DataFrame]] = (),
    scaling: tuple[Any, dict[str, Any]] | None = None,
    grade_rollouts: Sequence[GradeRollout] = (),
    grade_specialist: GradeRollout | None = None,
) -> dict[str, Any]:
    """Write ``summary.json``, ``report.md``, ``report.html`` and the figures into ``directory``.

    Args:
        directory: Where the report's files go (the artifact writer's directory).
        inputs: The gathered artifacts.
        historical: The dataset frame (validated, dataset columns).
        rollouts: The rollouts' episodes, in display order.
        model_figures: Diagnostic figures of the models to copy (see :func:`make_figures`).
        stress: (artifact, summary, episodes) of each stress level (the robustness section).
        scaling: (artifact, its ``scaling.json``) of the newest scaling artifact (the section
            "How much data is enough"), or None.
        grade_rollouts: One rollout of every grade change per strategy, HOFLON's first (the
            section "Every grade change"); empty: no section, and no ``grades`` key.
        grade_specialist: The HOFLON rollout of the default change alone the section
            compares with, or None.

    Returns:
        The summary (the content of ``summary.json``).
    """
    spec = inputs.spec
    summary = build_summary(inputs, historical, rollouts)
    summary["figures"] = make_figures(
        inputs, historical, rollouts, summary, directory, model_figures
    )
    summary["robustness"] = robustness_summary(stress)
    frames = [(entry["level"], next(e for a, _, e in stress if a.id == entry["artifact"]))
              for entry in summary["robustness"]]  # fmt: skip
    figure = write_robustness_figure(directory, frames, STRATEGY_LABELS, fig.STRATEGY_COLORS)
    if figure is not None:
        summary["figures"].append(figure)
    summary["scaling"] = scaling_section(directory, scaling)
    grades = inputs.plant.grades
    if grade_rollouts and grades is not None:  # no key without the section: bytes as before
        section = grade_section(
            directory, grades.names, grades.default.label, grade_rollouts, grade_specialist
        )
        if section is not None:
            summary["grades"] = section
            summary["warnings"] += section["warnings"]
    (directory / SUMMARY_JSON).write_text(
        json.dumps(summary, indent=2, allow_nan=False) + "\n", encoding="utf-8"
    )
    (directory / REPORT_MARKDOWN).write_text(render_markdown(summary, spec), encoding="utf-8")
    (directory / REPORT_HTML).write_text(render_html(summary, spec, directory), encoding="utf-8")
    return summary


def report_metrics(summary: dict[str, Any]) -> dict[str, Any]:
    """The report artifact's manifest metrics: rewards, ratios, fractions of the oracle, the
    median and lowest episode's reward, and the failed episodes (when the plant has a rule)."""
    table = summary["table"]
    metrics: dict[str, Any] = {
        "best_historical_reward": summary["best_historical"]["metrics"][REWARD],
        "reward_mean": {
            row["key"]: (row["metrics"].get(REWARD) or {}).get("mean") for row in table
        },
        "reward_ratio_to_best_historical": {
            row["key"]: row["reward_ratio_to_best_historical"] for row in table
        },
    }
    if summary["oracle_reward_mean"] is not None:
        metrics["fraction_of_oracle"] = {row["key"]: row.get("fraction_of_oracle") for row in table}
    spread = summary["result_robustness"]
    rows = spread["rows"]
    metrics["reward_median"] = {row["key"]: row["median"] for row in rows}
    metrics["reward_lowest"] = {row["key"]: (row["lowest"] or {}).get(REWARD) for row in rows}
    if (spread["threshold"] or {}).get("value") is not None:
        metrics["failed_episodes"] = {row["key"]: row["n_failed"] for row in rows}
    return metrics
