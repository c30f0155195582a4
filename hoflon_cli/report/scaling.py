"""The report's section "How much data is enough": reward and critic fit against the logged runs.

From the newest ``scaling`` artifact of the plant (``benchmarks/bench_data_scaling.py``): for
each number N of logged runs, a dataset of N behaviour-PI runs, the critic, AAE and IQL trained
on it, and HOFLON and IQL on the same evaluation episodes. :func:`scaling_figure` draws reward
and the critic's hold-out R² against N (the benchmark saves the same figure into the artifact);
:func:`scaling_section` and :func:`scaling_blocks` put it into a report.

The results (``scaling.json`` of the artifact, one plant) are a JSON object::

    {"plant": id, "short": name, "title": text, "runs": [N, ...], "seed": s, "episodes": E,
     "steps": null | k, "profile": null | name, "nested": bool,
     "points": [{"n_runs": N,
                 "artifacts": {"dataset": id, "critic": id, "aae": id, "iql": id,
                               "rollout_hoflon": id, "rollout_iql": id},
                 "holdout": {kind: {"holdout_runs": k, "holdout_fraction": f, "override": bool}},
                 "critic": {"r2_holdout_runs": R², "n_train_runs": n, "n_test_runs": m},
                 "logged": {"best": r, "median": r, "mean": r},
                 "hoflon": {"mean": r, "median": r, "lowest": r, "n_episodes": E, "n_ok": n,
                            "n_below_logged_median": k},
                 "iql": {... as hoflon},
                 "seconds": {stage: s}}, ...]}

A reward or R² JSON cannot hold (NaN: no finite episode, a constant target) is null.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["SCALING_FILE", "SCALING_FIGURE", "scaling_figure", "scaling_section", "scaling_blocks"]

SCALING_FILE = "scaling.json"
"""The results in a scaling artifact (module docstring)."""
SCALING_FIGURE = "data_scaling.png"
"""The figure in a scaling artifact and in a report that shows one."""

_LABELS = {"hoflon": "HOFLON", "iql": "IQL"}
_MODEL_NAMES = {"critic": "critic", "aae": "AAE", "iql": "IQL"}


def _points(results: dict[str, Any]) -> list[dict[str, Any]]:
    return sorted(results["points"], key=lambda p: int(p["n_runs"]))


def _value(point: dict[str, Any], group: str, key: str) -> float:
    value = (point.get(group) or {}).get(key)
    return float("nan") if value is None else float(value)


def scaling_figure(results: dict[str, Any]) -> Figure:
    """Reward (top) and the critic's hold-out R² (bottom) against the logged runs, log x axis.

    Top: HOFLON's and IQL's median episode (markers) and lowest episode (dotted), the best
    logged run (dashed) and the logged runs' median (dash-dotted). Bottom: the critic's R² on
    its held-out runs; an open marker where the hold-out was shrunk for a small dataset.
    """
    from matplotlib.figure import Figure
    from matplotlib.ticker import NullFormatter

    from hoflon_cli.report.figures import strategy_color

    points = _points(results)
    n = [int(p["n_runs"]) for p in points]
    fig = Figure(figsize=(8.4, 6.0), layout="constrained")
    top, bottom = fig.subplots(2, 1, sharex=True, height_ratios=[2.2, 1.0])
    for strategy, label in _LABELS.items():
        color = strategy_color(strategy)
        top.plot(n, [_value(p, strategy, "median") for p in points], marker="o", color=color,
                 label=f"{label}, median episode")  # fmt: skip
        top.plot(n, [_value(p, strategy, "lowest") for p in points], ls=":", lw=1.2,
                 color=color, label=f"{label}, lowest episode")  # fmt: skip
    top.plot(n, [_value(p, "logged", "best") for p in points], ls="--", color="k",
             label="best logged run")  # fmt: skip
    top.plot(n, [_value(p, "logged", "median") for p in points], ls="-.",
             color=strategy_color("historical"), label="logged runs, median")  # fmt: skip
    top.set_ylabel("cumulative reward")
    episodes = results.get("episodes")
    fig.suptitle(results.get("title") or results["plant"], fontsize=11)
    top.set_title(
        "reward against the logged runs"
        + (f" ({episodes} evaluation episodes per point)" if episodes else ""),
        fontsize=9,
    )
    top.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    r2 = [_value(p, "critic", "r2_holdout_runs") for p in points]
    shrunk = [bool(((p.get("holdout") or {}).get("critic") or {}).get("override")) for p in points]
    bottom.plot(n, r2, color="0.3", lw=1.2)
    bottom.scatter([x for x, s in zip(n, shrunk, strict=True) if not s],
                   [y for y, s in zip(r2, shrunk, strict=True) if not s], color="0.3", zorder=3,
                   label="shipped hold-out")  # fmt: skip
    if any(shrunk):
        bottom.scatter([x for x, s in zip(n, shrunk, strict=True) if s],
                       [y for y, s in zip(r2, shrunk, strict=True) if s], facecolors="white",
                       edgecolors="0.3", zorder=3, label="hold-out shrunk (small dataset)")  # fmt: skip
        bottom.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    finite = [v for v in r2 if v == v]  # NaN: a constant target has no R²
    lowest = min(finite, default=0.0)
    bottom.set_ylim(min(0.8, math.floor((lowest - 0.02) * 20) / 20), 1.01)
    bottom.set_ylabel("critic hold-out R²")
    bottom.set_xlabel("logged runs (log scale)")
    for ax in (top, bottom):
        ax.set_xscale("log")
        ax.grid(alpha=0.3)
    bottom.set_xticks(n, [str(v) for v in n])
    bottom.xaxis.set_minor_formatter(NullFormatter())
    return fig


def _fmt(value: Any, fmt: str = "{:.1f}") -> str:
    return "—" if value is None else fmt.format(value)


def _below(strategy: dict[str, Any]) -> str:
    """ "k / E": the episodes below the logged runs' median, of all."""
    below = strategy.get("n_below_logged_median")
    return "—" if below is None else f"{below} / {strategy.get('n_episodes', '—')}"


def _notes(results: dict[str, Any]) -> list[str]:
    notes = []
    for point in _points(results):
        shrunk = {
            kind: entry
            for kind, entry in (point.get("holdout") or {}).items()
            if entry.get("override")
        }
        if shrunk:
            first = next(iter(shrunk.values()))
            names = [_MODEL_NAMES.get(kind, kind) for kind in shrunk]
            which = names[0] if len(names) == 1 else f"{', '.join(names[:-1])} and {names[-1]}"
            critic = point.get("critic") or {}
            notes.append(
                f"N = {point['n_runs']}: the configured hold-out ({first['holdout_runs']} runs) "
                f"is more than a fraction {first['holdout_fraction']:g} of the runs; the {which} "
                "held out that fraction instead, rounded up (the critic trained on "
                f"{critic.get('n_train_runs', '—')} runs and was scored on "
                f"{critic.get('n_test_runs', '—')}, so its R² is a rough figure)."
            )
    return notes


def scaling_section(
    directory: Path, scaling: tuple[Any, dict[str, Any]] | None
) -> dict[str, Any] | None:
    """The section's JSON (for ``summary.json``), its figure saved into ``directory``.

    Args:
        directory: The report's directory.
        scaling: (the newest scaling artifact, its ``scaling.json``), or None (no section).
    """
    if scaling is None:
        return None
    from hoflon_cli.report.figures import save_figure

    artifact, results = scaling
    save_figure(scaling_figure(results), directory / SCALING_FIGURE)
    rows = []
    for point in _points(results):
        rows.append(
            {
                "n_runs": int(point["n_runs"]),
                "hoflon": point.get("hoflon") or {},
                "iql": point.get("iql") or {},
                "logged": point.get("logged") or {},
                "critic": point.get("critic") or {},
            }
        )
    return {
        "artifact": artifact.id,
        "created_at": artifact.created_at,
        "seed": results.get("seed"),
        "episodes": results.get("episodes"),
        "profile": results.get("profile"),
        "nested": bool(results.get("nested")),
        "rows": rows,
        "notes": _notes(results),
        "figure": {
            "file": SCALING_FIGURE,
            "title": "Reward and critic fit against the number of logged runs",
            "caption": "Top: the median and lowest of HOFLON's and IQL's evaluation episodes "
            "with models trained on N logged runs, beside the best logged run and the logged "
            "runs' median. Bottom: the critic's R² on its held-out runs. Log x axis.",
        },
    }


def scaling_blocks(section: dict[str, Any] | None) -> list[tuple[Any, ...]]:
    """The section's document blocks (heading, explanation, table, notes, figure); none
    without a scaling artifact."""
    if not section:
        return []
    settings = "the shipped settings" if section["profile"] is None else (
        f"the '{section['profile']}' profile"
    )  # fmt: skip
    nested = (
        " Each dataset is the first N runs of the largest, so the points differ only by the "
        "amount of data."
        if section["nested"]
        else ""
    )
    blocks: list[tuple[Any, ...]] = [("h", 2, "How much data is enough")]
    blocks.append(
        (
            "p",
            f"From {section['artifact']} ({section['created_at']}, "
            "`benchmarks/bench_data_scaling.py`): for each number N of logged runs, a dataset "
            f"of N behaviour-PI runs (seed {section['seed']}), a critic, AAE and IQL trained on "
            f"it with {settings}, then HOFLON and IQL on the same {section['episodes']} "
            f"evaluation episodes.{nested} 'HOFLON < logged median' counts the episodes that "
            "scored below the logged runs' median: a median can hide a share of failed "
            "episodes. The sweep trained its own models (the artifact names them); the "
            "comparison above is of the rollouts it lists. Where HOFLON's median and lowest "
            "episode stop rising, more runs of the same kind of operation buy little; where the "
            "critic's R² is low, HOFLON's reward is not to be trusted.",
        )
    )
    headers = ["logged runs", "HOFLON median", "HOFLON lowest", "HOFLON < logged median",
               "IQL median", "IQL lowest", "best logged", "logged median",
               "critic R² (held out)"]  # fmt: skip
    cells = []
    for row in section["rows"]:
        hoflon, iql, logged, critic = row["hoflon"], row["iql"], row["logged"], row["critic"]
        r2 = _fmt(critic.get("r2_holdout_runs"), "{:.3f}")
        if critic.get("n_test_runs") is not None:
            r2 += f" ({critic['n_test_runs']} runs)"
        cells.append(
            [
                str(row["n_runs"]),
                _fmt(hoflon.get("median")),
                _fmt(hoflon.get("lowest")),
                _below(hoflon),
                _fmt(iql.get("median")),
                _fmt(iql.get("lowest")),
                _fmt(logged.get("best")),
                _fmt(logged.get("median")),
                r2,
            ]
        )
    blocks.append(("table", headers, cells))
    for note in section["notes"]:
        blocks.append(("note", note))
    figure = section["figure"]
    blocks.append(("figure", figure["file"], figure["title"], figure["caption"]))
    return blocks
