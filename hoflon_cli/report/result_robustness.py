"""The report's "robustness of the result": how each strategy's episodes spread, how many fail.

Not the robustness section of :mod:`hoflon_cli.report.robustness` (a drifted, faulty plant,
from ``hoflon stress``): this table reads the same nominal episodes as the comparison. For the
logged runs and every rollout it gives the mean, median, lowest and highest cumulative reward
over the finite episodes (the ones the comparison's statistics use), the run of the lowest and
of the highest, and how many episodes failed under the plant's
:class:`~hoflon_cli.plants.definition.FailureRule`.

An episode fails when its cumulative reward is strictly below the threshold, or when one of its
metrics is not finite (it has no reward to compare, so it counts as failed). A plant without a
rule gets no failed column; a rule relative to a strategy whose rollout the report lacks gets a
"—" in it and a caption that says why.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from hoflon_cli.evaluate.metrics import REWARD
from hoflon_cli.report.tables import STRATEGY_LABELS, finite_episodes, format_metric

if TYPE_CHECKING:
    from hoflon_cli.plants.base import PlantSpec
    from hoflon_cli.plants.definition import FailureRule

__all__ = [
    "StrategyEpisodes",
    "FailureThreshold",
    "episode_spread",
    "failure_threshold",
    "count_failed",
    "result_robustness",
    "result_cells",
]


@dataclass(frozen=True)
class StrategyEpisodes:
    """The episodes of one row of the table.

    Attributes:
        key: Unique key of the row (``historical`` or the rollout's artifact id).
        strategy: ``historical``, ``pi``, ``hoflon``, … (what a failure rule may name).
        label: Display name.
        source: Artifact id the episodes come from.
        per_episode: One row per episode: ``run_id`` and the metric columns.
        evaluation_seed: The rollout's evaluation seed (None for the logged runs).
    """

    key: str
    strategy: str
    label: str
    source: str
    per_episode: pd.DataFrame
    evaluation_seed: Any = None


@dataclass(frozen=True)
class FailureThreshold:
    """The threshold a report applies, resolved from the plant's rule and the report's rollouts.

    Attributes:
        value: The cumulative reward below which an episode fails; None when the rule cannot be
            applied (``missing`` says why).
        rule: ``"fixed"`` or ``"median-of"``.
        strategy: The strategy of a ``median-of`` rule (None for a fixed one).
        reference: Artifact id of the rollout the median comes from (None for a fixed rule).
        source: Where the threshold comes from (the rule's ``source``).
        missing: Why there is no value (None when there is one).
    """

    value: float | None
    rule: str
    strategy: str | None = None
    reference: str | None = None
    source: str = ""
    missing: str | None = None


def _run(episode: pd.Series) -> dict[str, Any]:
    return {"run_id": int(episode["run_id"]), REWARD: float(episode[REWARD])}


def episode_spread(per_episode: pd.DataFrame, spec: PlantSpec) -> dict[str, Any]:
    """Mean, median, lowest and highest cumulative reward over the finite episodes.

    The median is the middle value (the mean of the two middle ones for an even count); ties
    for the lowest or highest reward go to the smaller ``run_id``.

    Returns:
        ``{n_episodes, n_non_finite, mean, median, lowest: {run_id, cumulative_reward},
        highest: {…}}``; the statistics are None when no episode is finite.
    """
    finite = finite_episodes(per_episode, spec)
    out: dict[str, Any] = {
        "n_episodes": int(len(per_episode)),
        "n_non_finite": int(len(per_episode) - len(finite)),
    }
    if finite.empty:
        return {**out, "mean": None, "median": None, "lowest": None, "highest": None}
    reward = finite[REWARD].to_numpy(dtype=float)
    lowest = finite.sort_values([REWARD, "run_id"], ascending=[True, True], kind="mergesort")
    highest = finite.sort_values([REWARD, "run_id"], ascending=[False, True], kind="mergesort")
    return {
        **out,
        "mean": float(np.mean(reward)),
        "median": float(np.median(reward)),
        "lowest": _run(lowest.iloc[0]),
        "highest": _run(highest.iloc[0]),
    }


def failure_threshold(
    rule: FailureRule | None, rows: Sequence[dict[str, Any]]
) -> FailureThreshold | None:
    """The threshold of ``rule`` in a report whose rows (:func:`episode_spread` plus ``key``,
    ``strategy`` and ``source``) are ``rows``; None for a plant without a rule.

    A ``median-of`` rule takes the median of the first rollout of its strategy (display order).
    """
    if rule is None:
        return None
    if rule.below is not None:
        return FailureThreshold(value=float(rule.below), rule="fixed", source=rule.source)
    strategy = rule.below_median_of
    label = STRATEGY_LABELS.get(str(strategy), str(strategy))
    reference = next(
        (row for row in rows if row["strategy"] == strategy and row["key"] != "historical"), None
    )
    threshold = FailureThreshold(
        value=None, rule="median-of", strategy=strategy, source=rule.source
    )
    if reference is None:
        return replace(threshold, missing=f"this report has no {label} rollout")
    if reference["median"] is None:
        return replace(
            threshold,
            reference=reference["source"],
            missing=f"the {label} rollout {reference['source']} has no finite episode",
        )
    return replace(threshold, value=float(reference["median"]), reference=reference["source"])


def count_failed(per_episode: pd.DataFrame, spec: PlantSpec, threshold: float) -> int:
    """Episodes whose cumulative reward is below ``threshold`` (equal is not), plus the
    episodes with a non-finite metric."""
    finite = finite_episodes(per_episode, spec)
    below = int((finite[REWARD].to_numpy(dtype=float) < threshold).sum())
    return below + int(len(per_episode) - len(finite))


def _caption(threshold: FailureThreshold | None) -> str:
    """One sentence: the threshold, where it comes from, and what a non-finite episode counts as."""
    if threshold is None:
        return (
            "This plant defines no failure rule, so no episode is counted as failed; the "
            "statistics are over each strategy's finite episodes."
        )
    label = STRATEGY_LABELS.get(str(threshold.strategy), str(threshold.strategy))
    if threshold.value is None:
        return (
            f"No episode is counted as failed: the plant's rule is a cumulative reward below the "
            f"median of the {label} rollout on the same episodes, and {threshold.missing}."
        )
    value = format_metric(REWARD, threshold.value)
    source = f" ({threshold.source})" if threshold.source else ""
    if threshold.rule == "fixed":
        where = f"below {value}{source}"
    else:
        where = (
            f"below {value}, the median reward of the {label} rollout {threshold.reference} on "
            f"the same evaluation episodes{source},"
        )
    return (
        f"An episode failed when its cumulative reward is {where} or when it is not finite "
        "(such episodes are left out of the statistics); a reward equal to the threshold did "
        "not fail."
    )


def _seed_warnings(
    groups: Sequence[StrategyEpisodes], threshold: FailureThreshold | None
) -> list[str]:
    """A line per rollout evaluated on other episodes than the one a relative threshold uses."""
    if threshold is None or threshold.reference is None:
        return []
    seeds = {group.source: group.evaluation_seed for group in groups}
    wanted = seeds.get(threshold.reference)
    return [
        f"{group.source} was evaluated with seed {group.evaluation_seed}, the threshold's "
        f"rollout {threshold.reference} with seed {wanted}: their episodes differ"
        for group in groups
        if group.key != "historical"
        and group.source != threshold.reference
        and group.evaluation_seed != wanted
    ]


def result_robustness(
    rule: FailureRule | None, groups: Sequence[StrategyEpisodes], spec: PlantSpec
) -> dict[str, Any]:
    """The table's section of ``summary.json``.

    Args:
        rule: The plant's failure rule (None: no failed column).
        groups: The logged runs and every rollout, in display order.
        spec: The plant's spec (its metric columns decide which episodes are finite).

    Returns:
        ``{threshold: FailureThreshold as a dict | None, caption, rows: [{key, strategy,
        label, source, n_episodes, n_non_finite, mean, median, lowest, highest, n_failed,
        failed}], warnings}``; ``n_failed`` and ``failed`` (``"k / n"``) are None without a
        threshold.
    """
    rows: list[dict[str, Any]] = [
        {
            "key": group.key,
            "strategy": group.strategy,
            "label": group.label,
            "source": group.source,
            **episode_spread(group.per_episode, spec),
        }
        for group in groups
    ]
    threshold = failure_threshold(rule, rows)
    value = None if threshold is None else threshold.value
    for row, group in zip(rows, groups, strict=True):
        n_failed = None if value is None else count_failed(group.per_episode, spec, value)
        row["n_failed"] = n_failed
        row["failed"] = None if n_failed is None else f"{n_failed} / {row['n_episodes']}"
    return {
        "threshold": None if threshold is None else asdict(threshold),
        "caption": _caption(threshold),
        "rows": rows,
        "warnings": _seed_warnings(groups, threshold),
    }


def _reward_run(entry: dict[str, Any] | None) -> str:
    if not entry:
        return "—"
    return f"{format_metric(REWARD, entry[REWARD])} (run {entry['run_id']})"


def result_cells(section: dict[str, Any]) -> tuple[list[str], list[list[str]]]:
    """Header and cells of the table.

    The failed column appears when the plant has a rule (a "—" where the threshold could not
    be computed); a "not finite" column when some episode is not finite.
    """
    with_failed = section["threshold"] is not None
    with_non_finite = any(row["n_non_finite"] for row in section["rows"])
    headers = ["strategy", "episodes", "mean", "median", "lowest (run)", "highest (run)"]
    headers += ["not finite"] * with_non_finite + ["failed"] * with_failed
    cells = []
    for row in section["rows"]:
        line = [
            row["label"],
            str(row["n_episodes"]),
            format_metric(REWARD, row["mean"]),
            format_metric(REWARD, row["median"]),
            _reward_run(row["lowest"]),
            _reward_run(row["highest"]),
        ]
        line += [str(row["n_non_finite"])] * with_non_finite
        line += [row["failed"] or "—"] * with_failed
        cells.append(line)
    return headers, cells
