"""The report's section "Every grade change": HOFLON on every change of a plant's grades.

From the newest rollout of each strategy that ran every listed grade change (``hoflon control
--transitions all``: one rollout holds N episodes of each change, its ``episodes.parquet`` says
which), for each ordered pair of grades (from-grade rows, to-grade columns, the diagonal
empty):

- HOFLON's mean cumulative reward ÷ the oracle's;
- IQL's mean ÷ the oracle's;
- HOFLON's mean ÷ the best logged run of that change in the models' dataset (the HOFLON
  rollout's ``dataset_summary``; empty where the dataset has no run of it).

A mean is over the rollout's own finished episodes of the change (status ok, finite reward),
the numbers of its manifest's ``by_transition``, so a strategy with fewer episodes per change
(the oracle is slow) is averaged over its own. Then a table: the means over the changes the
models' dataset has runs of (seen) and over those it held out, with how often HOFLON beats
IQL, the best logged run and the PI's median episode; and the plant's default change beside the
HOFLON specialist, a rollout of models trained on that change's own dataset.

The section (``summary.json``'s ``grades``)::

    {"grades": [name, ...], "default": "A-D", "transitions": [label, ...],
     "held_out": [label, ...], "unseen": [label, ...], "seed": s, "n_steps": k,
     "dataset": id, "rollouts": {strategy: {artifact, dataset, seed, n_steps,
                                            episodes_per_change, n_episodes, n_not_ok}},
     "cells": [{transition, from, to, held_out, unseen, best_logged,
                reward: {strategy: {n, n_not_ok, mean, median} | None},
                hoflon_vs_oracle, iql_vs_oracle, hoflon_vs_best_logged}, ...],
     "table": [{group, label, n_changes, mean: {strategy: r}, hoflon_vs_oracle,
                iql_vs_oracle, hoflon_beats_iql: {wins, of} | None,
                hoflon_beats_best_logged: {...} | None, hoflon_beats_pi_median: {...} | None}],
     "default_change": {transition, specialist: id | None, rows: [{key, label, artifact,
                        dataset, n_episodes, mean, vs_specialist, vs_oracle}]} | None,
     "notes": [text, ...], "warnings": [text, ...], "figure": {file, title, caption}}

A value JSON cannot hold (no finished episode, a zero denominator) is null.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from hoflon_cli.evaluate.metrics import REWARD
from hoflon_cli.jsonable import to_jsonable

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from hoflon_cli.report.summary import ArtifactLike

__all__ = [
    "GRADE_FIGURE",
    "GRADE_STRATEGIES",
    "MAPS",
    "GradeRollout",
    "change_rewards",
    "grade_section",
    "grade_figure",
    "grade_cells",
    "default_change_cells",
    "map_cells",
    "grade_blocks",
]

GRADE_FIGURE = "grade_changes.png"
"""The section's figure in a report."""

GRADE_STRATEGIES = ("hoflon", "iql", "pi", "oracle")
"""The strategies the section reads, in display order (HOFLON's rollout is the reference)."""

MAPS = (
    ("hoflon_vs_oracle", "HOFLON ÷ oracle"),
    ("iql_vs_oracle", "IQL ÷ oracle"),
    ("hoflon_vs_best_logged", "HOFLON ÷ best logged run"),
)
"""The heat maps: (cell key, title)."""

_LABELS = {"hoflon": "HOFLON", "iql": "IQL", "pi": "PI", "oracle": "oracle"}
_TOLERANCE = 1e-6
"""Relative tolerance when checking ``by_transition`` against ``episodes.parquet``."""


@dataclass(frozen=True)
class GradeRollout:
    """One rollout the section reads.

    Attributes:
        artifact: The rollout (its manifest).
        strategy: ``hoflon``, ``iql``, ``pi`` or ``oracle``.
        episodes: Its ``episodes.parquet`` (with ``transition`` for a rollout of several
            changes).
        dataset: Id of its models' dataset (None when it names none).
    """

    artifact: ArtifactLike
    strategy: str
    episodes: pd.DataFrame
    dataset: str | None = None


def _finished(episodes: pd.DataFrame) -> pd.DataFrame:
    """The episodes that finished with status ok and a finite reward."""
    done = episodes
    if "status" in done.columns:
        done = done[done["status"].astype(str) == "ok"]
    return done[np.isfinite(done[REWARD].to_numpy(dtype=float))]


def change_rewards(episodes: pd.DataFrame) -> dict[str, np.ndarray]:
    """The finished episodes' cumulative rewards of each change, in the rollout's order."""
    done = _finished(episodes)
    labels = dict.fromkeys(episodes["transition"].astype(str))
    column = done["transition"].astype(str)
    return {label: done.loc[column == label, REWARD].to_numpy(dtype=float) for label in labels}


def _stats(rewards: np.ndarray, n_total: int) -> dict[str, Any]:
    finite = len(rewards) > 0
    return {
        "n": int(len(rewards)),
        "n_not_ok": int(n_total - len(rewards)),
        "mean": float(np.mean(rewards)) if finite else None,
        "median": float(np.median(rewards)) if finite else None,
    }


def _ratio(numerator: float | None, denominator: float | None) -> float | None:
    if numerator is None or denominator is None or denominator == 0:
        return None
    value = numerator / denominator
    return float(value) if np.isfinite(value) else None


def _per_change(rollout: GradeRollout, warnings: list[str]) -> dict[str, dict[str, Any]]:
    """Each change's statistics, checked against the manifest's ``by_transition``."""
    totals = rollout.episodes["transition"].astype(str).value_counts()
    stored = rollout.artifact.metrics.get("by_transition") or {}
    out = {}
    for label, rewards in change_rewards(rollout.episodes).items():
        out[label] = _stats(rewards, int(totals[label]))
        mean, theirs = out[label]["mean"], (stored.get(label) or {}).get("mean")
        if theirs is not None and (
            mean is None or abs(mean - theirs) > _TOLERANCE * max(1.0, abs(theirs))
        ):
            warnings.append(
                f"{rollout.artifact.id}: by_transition of {label} differs from its "
                "episodes.parquet; the grade-change section uses episodes.parquet"
            )
    return out


def _wins(cells: Sequence[dict[str, Any]], other: Any) -> dict[str, int] | None:
    """How many changes HOFLON's mean wins (strictly) against ``other(cell)``, of those
    where both are known; None when there is none."""
    pairs = [(_mean(c, "hoflon"), other(c)) for c in cells]
    both = [(a, b) for a, b in pairs if a is not None and b is not None]
    if not both:
        return None
    return {"wins": sum(a > b for a, b in both), "of": len(both)}


def _mean_of(values: Sequence[float | None]) -> float | None:
    present = [v for v in values if v is not None]
    return float(np.mean(present)) if present else None


def _paired_ratio(cells: Sequence[dict[str, Any]], top: str, bottom: str) -> float | None:
    """mean over changes of ``top`` ÷ mean of ``bottom``, over the changes both have."""
    pairs = [(_mean(c, top), _mean(c, bottom)) for c in cells]
    both = [(a, b) for a, b in pairs if a is not None and b is not None]
    if not both:
        return None
    return _ratio(sum(a for a, _ in both) / len(both), sum(b for _, b in both) / len(both))


def _mean(cell: dict[str, Any], strategy: str) -> float | None:
    return (cell["reward"].get(strategy) or {}).get("mean")


def _table_row(
    group: str, label: str, cells: Sequence[dict[str, Any]], strategies: Sequence[str]
) -> dict[str, Any]:
    return {
        "group": group,
        "label": label,
        "n_changes": len(cells),
        "mean": {s: _mean_of([_mean(c, s) for c in cells]) for s in strategies},
        "hoflon_vs_oracle": _paired_ratio(cells, "hoflon", "oracle"),
        "iql_vs_oracle": _paired_ratio(cells, "iql", "oracle"),
        "hoflon_beats_iql": _wins(cells, lambda c: _mean(c, "iql")),
        "hoflon_beats_best_logged": _wins(cells, lambda c: c["best_logged"]),
        "hoflon_beats_pi_median": _wins(
            cells, lambda c: (c["reward"].get("pi") or {}).get("median")
        ),
    }


def _table(cells: Sequence[dict[str, Any]], strategies: Sequence[str]) -> list[dict[str, Any]]:
    """The rows: seen changes, held-out ones, other unseen ones (if any), all of them."""
    groups = [
        ("seen", "seen (the dataset has runs)", [c for c in cells if not c["unseen"]]),
        ("held_out", "held out", [c for c in cells if c["held_out"]]),
        (
            "unseen",
            "unseen, not held out",
            [c for c in cells if c["unseen"] and not c["held_out"]],
        ),
        ("all", "every change", list(cells)),
    ]
    return [
        _table_row(key, label, members, strategies)
        for key, label, members in groups
        if members or key in ("seen", "held_out")
    ]


def _default_change(
    default: str,
    cells: Sequence[dict[str, Any]],
    rollouts: Sequence[GradeRollout],
    specialist: GradeRollout | None,
) -> dict[str, Any] | None:
    """The default change: every strategy's mean beside the HOFLON specialist's."""
    cell = next((c for c in cells if c["transition"] == default), None)
    if cell is None:
        return None
    rows = []
    for rollout in rollouts:
        stats = cell["reward"].get(rollout.strategy) or {}
        rows.append(
            {
                "key": rollout.strategy,
                "label": f"{_LABELS.get(rollout.strategy, rollout.strategy)}, every change",
                "artifact": rollout.artifact.id,
                "dataset": rollout.dataset,
                "n_episodes": stats.get("n", 0),
                "mean": stats.get("mean"),
            }
        )
    if specialist is not None:
        rewards = _finished(specialist.episodes)[REWARD].to_numpy(dtype=float)
        stats = _stats(rewards, len(specialist.episodes))
        rows.append(
            {
                "key": "specialist",
                "label": f"HOFLON {default.replace('-', ' → ')} specialist",
                "artifact": specialist.artifact.id,
                "dataset": specialist.dataset,
                "n_episodes": stats["n"],
                "mean": stats["mean"],
            }
        )
    reference = rows[-1]["mean"] if specialist is not None else None
    oracle = _mean(cell, "oracle")
    for row in rows:
        row["vs_specialist"] = _ratio(row["mean"], reference)
        row["vs_oracle"] = _ratio(row["mean"], oracle)
    return {
        "transition": default,
        "specialist": specialist.artifact.id if specialist is not None else None,
        "rows": rows,
    }


def _notes(
    section: dict[str, Any], specialist: GradeRollout | None, reference: GradeRollout
) -> list[str]:
    def denominator(cell: dict[str, Any], key: str) -> float:
        value = cell["best_logged"] if key == "hoflon_vs_best_logged" else _mean(cell, "oracle")
        return 0.0 if value is None else float(value)

    notes = []
    for key, title in MAPS:
        low = [
            c["transition"]
            for c in section["cells"]
            if c[key] is not None and denominator(c, key) <= 0
        ]
        if low:
            notes.append(
                f"{title}: the denominator is not positive on {len(low)} change(s) "
                f"({', '.join(low[:6])}{', …' if len(low) > 6 else ''}); there the ratio does "
                "not read as a fraction (compare the means)."
            )
    default = section["default"]
    if section["default_change"] is not None and specialist is None:
        notes.append(
            f"No HOFLON rollout of {default} alone with models from another dataset than "
            f"{section['dataset']} is in the store, so there is no specialist to compare with "
            f"(one is `hoflon control --policy hoflon` with models trained on a dataset of "
            f"{default} runs)."
        )
    if specialist is not None:
        config, ours = specialist.artifact.config, reference.artifact.config
        if (config.get("seed"), config.get("n_steps")) != (ours.get("seed"), ours.get("n_steps")):
            notes.append(
                f"The specialist {specialist.artifact.id} ran seed {config.get('seed')} and "
                f"{config.get('n_steps')} steps, the HOFLON rollout of every change seed "
                f"{ours.get('seed')} and {ours.get('n_steps')} steps: their {default} episodes "
                "differ."
            )
    return notes


def grade_section(
    directory: Path,
    grade_names: Sequence[str],
    default: str,
    rollouts: Sequence[GradeRollout],
    specialist: GradeRollout | None = None,
) -> dict[str, Any] | None:
    """The section's JSON (module docstring), its figure saved into ``directory``.

    Args:
        directory: The report's directory.
        grade_names: The plant's grades, in table order (the maps' rows and columns).
        default: The label of the plant's default change (the specialist's).
        rollouts: One rollout of every listed change per strategy, HOFLON's first (its
            changes, held-out list and dataset summary are the section's); empty: no section.
        specialist: The newest HOFLON rollout of ``default`` alone with models from another
            dataset, or None.
    """
    if not rollouts:
        return None
    from hoflon_cli.report.figures import save_figure

    reference = rollouts[0]
    config = reference.artifact.config
    warnings: list[str] = []
    per_change = {r.strategy: _per_change(r, warnings) for r in rollouts}
    logged = reference.artifact.extra.get("dataset_summary") or {}
    held_out, unseen = set(config.get("held_out") or ()), set(config.get("unseen") or ())
    cells = []
    for label in config["transitions"]:
        start, target = label.split("-")
        best = ((logged.get(label) or {}).get("best") or {}).get(REWARD)
        cell: dict[str, Any] = {
            "transition": label,
            "from": start,
            "to": target,
            "held_out": label in held_out,
            "unseen": label in unseen,
            "best_logged": None if best is None else float(best),
            "reward": {s: changes.get(label) for s, changes in per_change.items()},
        }
        cell["hoflon_vs_oracle"] = _ratio(_mean(cell, "hoflon"), _mean(cell, "oracle"))
        cell["iql_vs_oracle"] = _ratio(_mean(cell, "iql"), _mean(cell, "oracle"))
        cell["hoflon_vs_best_logged"] = _ratio(_mean(cell, "hoflon"), cell["best_logged"])
        cells.append(cell)
    strategies = [r.strategy for r in rollouts]
    section: dict[str, Any] = {
        "grades": list(grade_names),
        "default": default,
        "transitions": list(config["transitions"]),
        "held_out": [t for t in config["transitions"] if t in held_out],
        "unseen": [t for t in config["transitions"] if t in unseen],
        "seed": config.get("seed"),
        "n_steps": config.get("n_steps"),
        "dataset": reference.dataset,
        "rollouts": {
            r.strategy: {
                "artifact": r.artifact.id,
                "dataset": r.dataset,
                "seed": r.artifact.config.get("seed"),
                "n_steps": r.artifact.config.get("n_steps"),
                "episodes_per_change": r.artifact.config.get("n_episodes"),
                "n_episodes": int(len(r.episodes)),
                "n_not_ok": sum(s["n_not_ok"] for s in per_change[r.strategy].values()),
            }
            for r in rollouts
        },
        "cells": cells,
        "table": _table(cells, strategies),
        "default_change": _default_change(default, cells, rollouts, specialist),
    }
    section["notes"] = _notes(section, specialist, reference)
    section["warnings"] = warnings
    section["figure"] = {
        "file": GRADE_FIGURE,
        "title": "Every grade change: HOFLON and IQL against the oracle and the logged runs",
        "caption": "Rows: the grade a change starts from; columns: the grade it goes to. Each "
        "cell divides two mean cumulative rewards of that change (1: equal; colours clipped "
        "to 0–2). † with a bold outline: held out of the models' dataset; * with a dashed "
        "outline: no runs of it in the dataset, not held out; blank: no value (the right map: "
        "no logged run of the change).",
    }
    section = dict(to_jsonable(section, "grades"))
    save_figure(grade_figure(section), directory / GRADE_FIGURE)
    return section


def _marker(cell: dict[str, Any]) -> str:
    if cell["held_out"]:
        return "†"
    return "*" if cell["unseen"] else ""


def grade_figure(section: dict[str, Any]) -> Figure:
    """The three heat maps of :data:`MAPS`, side by side, values annotated to 2 decimals."""
    import matplotlib
    from matplotlib.colors import TwoSlopeNorm
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    names = section["grades"]
    n = len(names)
    where = {grade: i for i, grade in enumerate(names)}
    norm = TwoSlopeNorm(vmin=0.0, vcenter=1.0, vmax=2.0)
    cmap = matplotlib.colormaps["RdBu"].with_extremes(bad="0.94")
    fig = Figure(figsize=(4.2 * len(MAPS) + 1.2, 4.9), layout="constrained")
    axes = fig.subplots(1, len(MAPS))
    image = None
    for ax, (key, title) in zip(axes, MAPS, strict=True):
        values = np.full((n, n), np.nan)
        for cell in section["cells"]:
            value = cell[key]
            values[where[cell["from"]], where[cell["to"]]] = np.nan if value is None else value
        image = ax.imshow(np.ma.masked_invalid(values), cmap=cmap, norm=norm)
        for i in range(n):  # no change from a grade to itself
            ax.add_patch(Rectangle((i - 0.5, i - 0.5), 1, 1, facecolor="0.85", hatch="///",
                                   edgecolor="0.6", lw=0))  # fmt: skip
        for cell in section["cells"]:
            row, column, value = where[cell["from"]], where[cell["to"]], cell[key]
            marker = _marker(cell)
            if value is not None:
                shade = float(norm(np.clip(value, 0.0, 2.0)))
                color = "white" if shade < 0.15 or shade > 0.85 else "black"
                ax.text(column, row, f"{value:.2f}{marker}", ha="center", va="center",
                        fontsize=7, color=color,
                        fontweight="bold" if cell["held_out"] else "normal")  # fmt: skip
            elif marker:
                ax.text(column, row, marker, ha="center", va="center", fontsize=8)
            if marker:
                ax.add_patch(Rectangle((column - 0.47, row - 0.47), 0.94, 0.94, fill=False,
                                       edgecolor="black", lw=2.0 if cell["held_out"] else 1.2,
                                       ls="-" if cell["held_out"] else "--"))  # fmt: skip
            if cell["held_out"]:  # a white line inside the black one: visible on dark cells too
                ax.add_patch(Rectangle((column - 0.41, row - 0.41), 0.82, 0.82, fill=False,
                                       edgecolor="white", lw=0.8))  # fmt: skip
        ax.set_xticks(range(n), names)
        ax.set_yticks(range(n), names)
        ax.set_xlabel("to grade")
        ax.set_ylabel("from grade")
        ax.set_title(title, fontsize=10)
    if image is not None:
        fig.colorbar(image, ax=list(axes), shrink=0.85, extend="both",
                     label="ratio of mean cumulative rewards")  # fmt: skip
    counts = ", ".join(
        f"{_LABELS.get(s, s)} {entry['episodes_per_change']}"
        for s, entry in section["rollouts"].items()
    )
    fig.suptitle(
        f"Every grade change ({len(section['cells'])}; episodes per change: {counts}); "
        "† held out, * unseen",
        fontsize=10,
    )
    return fig


def _fmt(value: Any, fmt: str = "{:.1f}") -> str:
    return "—" if value is None else fmt.format(value)


def _count(entry: dict[str, int] | None) -> str:
    return "—" if not entry else f"{entry['wins']} / {entry['of']}"


def grade_cells(section: dict[str, Any]) -> tuple[list[str], list[list[str]]]:
    """Header and cells of the table of means over seen and held-out changes."""
    strategies = list(section["rollouts"])
    headers = ["changes", "n", *[f"{_LABELS.get(s, s)} mean" for s in strategies]]
    headers += ["HOFLON ÷ oracle", "IQL ÷ oracle", "HOFLON > IQL", "HOFLON > best logged",
                "HOFLON > PI median"]  # fmt: skip
    cells = []
    for row in section["table"]:
        cells.append(
            [
                row["label"],
                str(row["n_changes"]),
                *[_fmt(row["mean"].get(s)) for s in strategies],
                _fmt(row["hoflon_vs_oracle"], "{:.2f}"),
                _fmt(row["iql_vs_oracle"], "{:.2f}"),
                _count(row["hoflon_beats_iql"]),
                _count(row["hoflon_beats_best_logged"]),
                _count(row["hoflon_beats_pi_median"]),
            ]
        )
    return headers, cells


def default_change_cells(section: dict[str, Any]) -> tuple[list[str], list[list[str]]]:
    """Header and cells of the default change's table (empty without that change)."""
    entry = section.get("default_change")
    if not entry:
        return [], []
    headers = [entry["transition"].replace("-", " → "), "rollout", "models' dataset",
               "episodes", "mean reward", "÷ specialist", "÷ oracle"]  # fmt: skip
    cells = [
        [
            row["label"],
            row["artifact"],
            row["dataset"] or "—",
            str(row["n_episodes"]),
            _fmt(row["mean"]),
            _fmt(row["vs_specialist"], "{:.2f}"),
            _fmt(row["vs_oracle"], "{:.2f}"),
        ]
        for row in entry["rows"]
    ]
    return headers, cells


def map_cells(section: dict[str, Any], key: str) -> tuple[list[str], list[list[str]]]:
    """One heat map of :data:`MAPS` as a table: from-grade rows, to-grade columns, values to
    2 decimals with † (held out) or * (unseen); blank on the diagonal and where none."""
    names = section["grades"]
    found = {(c["from"], c["to"]): c for c in section["cells"]}
    cells = []
    for start in names:
        row = [start]
        for target in names:
            cell = found.get((start, target))
            if cell is None:
                row.append("")
                continue
            value = "—" if cell[key] is None else f"{cell[key]:.2f}"
            row.append(value + _marker(cell))
        cells.append(row)
    return ["from \\ to", *names], cells


def _episodes_text(section: dict[str, Any]) -> str:
    parts = []
    for strategy, entry in section["rollouts"].items():
        not_ok = f", {entry['n_not_ok']} not ok" if entry["n_not_ok"] else ""
        parts.append(
            f"{_LABELS.get(strategy, strategy)} {entry['artifact']} "
            f"({entry['episodes_per_change']} per change{not_ok})"
        )
    return "; ".join(parts)


def grade_blocks(section: dict[str, Any] | None) -> list[tuple[Any, ...]]:
    """The section's document blocks (heading, explanation, tables, notes, figure); none
    without a rollout of every grade change."""
    if not section:
        return []
    held = ", ".join(section["held_out"]) or "none"
    default = section["default"].replace("-", " → ")
    blocks: list[tuple[Any, ...]] = [("h", 2, "Every grade change")]
    blocks.append(
        (
            "p",
            f"The newest rollout of each strategy on {len(section['cells'])} grade changes "
            f"(`hoflon control --transitions`, seed {section['seed']}, {section['n_steps']} "
            f"steps), with models of {section['dataset'] or 'no dataset'}; episodes: "
            f"{_episodes_text(section)}. Each strategy's mean is over its own finished "
            "episodes of a change. The maps divide HOFLON's and IQL's mean cumulative reward by "
            "the oracle's and HOFLON's by the best logged run of the change in the models' "
            f"dataset. Held out of that dataset by its seed: {held}. In the table the means "
            "are over the changes of each group (each change counts once), '÷ oracle' divides "
            "the group's means over the changes both strategies ran, and 'HOFLON > …' counts "
            "the changes where HOFLON's mean is higher than IQL's, than the best logged run "
            "(seen changes only: the others have no logged run) and than the PI's median "
            "episode.",
        )
    )
    headers, cells = grade_cells(section)
    blocks.append(("table", headers, cells))
    headers, cells = default_change_cells(section)
    if cells:
        blocks.append(
            (
                "p",
                f"{default}, the plant's benchmark change: each strategy's rollout of every "
                f"change beside the HOFLON specialist, with models trained on another dataset "
                f"(its rollout of {default} alone); '÷ specialist' divides by its mean.",
            )
        )
        blocks.append(("table", headers, cells))
    for note in section["notes"]:
        blocks.append(("note", note))
    figure = section["figure"]
    blocks.append(("figure", figure["file"], figure["title"], figure["caption"]))
    return blocks
