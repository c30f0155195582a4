"""Per-episode metrics and summaries shared by generate-data, control and report (docs/method.md §7).

Per episode: the RMSE of each scaled tracking error over all steps, the cumulative
(undiscounted) reward, and the total move Σ|Δu| (summed over steps and action dimensions,
starting from the first applied action).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

if TYPE_CHECKING:
    from hoflon_cli.plants.base import PlantSpec

__all__ = ["episode_metrics", "summarize", "MetricSummary", "metric_columns", "metric_label"]

REWARD = "cumulative_reward"
MOVES = "sum_abs_du"


def metric_columns(spec: PlantSpec) -> list[str]:
    """Names of the per-episode metric columns, in display order."""
    return [f"rmse_{name}" for name in spec.errors] + [REWARD, MOVES]


def metric_label(spec: PlantSpec, column: str) -> str:
    """A display label: ``rmse_err_P`` -> ``RMSE e(P)``, reward -> ``cumulative reward``."""
    if column.startswith("rmse_"):
        error = column[len("rmse_") :]
        tracked = dict(zip(spec.errors, spec.tracked, strict=True)).get(error, error)
        return f"RMSE e({tracked})"
    return {REWARD: "cumulative reward", MOVES: "Σ|Δu|"}.get(column, column)


def episode_metrics(frame: pd.DataFrame, spec: PlantSpec) -> pd.DataFrame:
    """One row per run: ``run_id``, ``rmse_<error>`` for each tracking error, reward, Σ|Δu|.

    Args:
        frame: A validated dataset or rollout frame (rows sorted by run then step).
        spec: The plant's spec (names of errors and actions).
    """
    groups = frame.groupby("run_id", sort=True)
    out = pd.DataFrame(index=pd.Index(sorted(frame["run_id"].unique()), name="run_id"))
    for name in spec.errors:
        out[f"rmse_{name}"] = groups[name].apply(lambda e: float(np.sqrt(np.mean(np.square(e)))))
    out[REWARD] = groups["reward"].sum()
    action_names = [signal.name for signal in spec.actions]

    def moves(block: pd.DataFrame) -> float:
        actions = block[action_names].to_numpy()
        return float(np.abs(np.diff(actions, axis=0)).sum())

    out[MOVES] = groups[action_names].apply(moves)
    return out.reset_index()


@dataclass(frozen=True)
class MetricSummary:
    """mean ± std (population), min and max of one metric over episodes."""

    mean: float
    std: float
    min: float
    max: float

    def to_dict(self) -> dict[str, float]:
        """JSON-able form."""
        return {"mean": self.mean, "std": self.std, "min": self.min, "max": self.max}


def summarize(per_episode: pd.DataFrame, spec: PlantSpec) -> dict[str, Any]:
    """Summary over episodes: each metric's MetricSummary plus the best run (highest reward).

    Returns:
        ``{"n_episodes": n, "metrics": {column: MetricSummary}, "best": {run_id, metrics...}}``.
    """
    metrics = {}
    for column in metric_columns(spec):
        values = per_episode[column].to_numpy(dtype=float)
        metrics[column] = MetricSummary(
            float(values.mean()), float(values.std()), float(values.min()), float(values.max())
        )
    best_row = per_episode.loc[per_episode[REWARD].idxmax()]
    best = {"run_id": int(best_row["run_id"])}
    best.update({column: float(best_row[column]) for column in metric_columns(spec)})
    return {"n_episodes": int(len(per_episode)), "metrics": metrics, "best": best}
