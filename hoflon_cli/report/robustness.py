"""The report's robustness section: what each strategy keeps on a drifted, faulty plant.

From the newest ``stress`` artifact of each level (``hoflon stress``, docs/method.md §12): per
level and strategy, the median reward, what it retains against the nominal plant, against the
PI and against the oracle on the same perturbed episodes, the lowest episode, safety-limit
violations and how often the supervisor fell back and why; and a figure of reward against the
size of the parameter drift.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

__all__ = ["LEVEL_ORDER", "robustness_summary", "robustness_blocks", "robustness_figure"]

LEVEL_ORDER = ("nominal", "easy", "medium", "hard")
"""Display order of the shipped levels (custom levels follow, by name)."""

_STRATEGY_ORDER = ("hoflon", "hoflon-supervised", "iql", "pi", "oracle")

_SHORT = {"oracle": "Oracle", "pi": "PI", "hoflon-supervised": "HOFLON + supervisor"}
"""Legend names of the figure (the table keeps the long labels)."""


def _level_rank(name: str) -> tuple[int, str]:
    return (LEVEL_ORDER.index(name) if name in LEVEL_ORDER else len(LEVEL_ORDER), name)


def drift_size(episodes: pd.DataFrame) -> np.ndarray:
    """Per episode, the largest parameter drift |multiplier − 1| (0 without parameter groups)."""
    columns = [c for c in episodes.columns if c.startswith("param_")]
    if not columns:
        return np.zeros(len(episodes))
    return np.abs(episodes[columns].to_numpy(dtype=float) - 1.0).max(axis=1)


def robustness_summary(stress: Sequence[tuple[Any, dict[str, Any], pd.DataFrame]]) -> list[dict]:
    """One entry per level: its artifact, episodes and the strategies' figures.

    Args:
        stress: (artifact, its ``summary.json``, its ``episodes.parquet``) per level.
    """
    out = []
    for artifact, summary, episodes in sorted(
        stress, key=lambda item: _level_rank(item[1]["level"]["name"])
    ):
        ok = episodes[episodes["status"] == "ok"]
        reward = ok.pivot(index="run_id", columns="strategy", values="cumulative_reward")
        strategies = {}
        for name, entry in summary["strategies"].items():
            entry = dict(entry)
            if "oracle" in reward.columns and name in reward.columns and name != "oracle":
                pair = reward[[name, "oracle"]].dropna()
                if len(pair) and pair["oracle"].median() > 0:
                    entry["retained_vs_oracle"] = float(
                        pair[name].median() / pair["oracle"].median()
                    )
            if "pi" in reward.columns and name in reward.columns and name != "pi":
                pi_median = float(reward["pi"].median())
                if pi_median > 0:
                    entry["retained_vs_pi"] = float(reward[name].median() / pi_median)
            strategies[name] = entry
        ordered = sorted(
            strategies,
            key=lambda s: (
                _STRATEGY_ORDER.index(s) if s in _STRATEGY_ORDER else len(_STRATEGY_ORDER)
            ),
        )
        out.append(
            {
                "level": summary["level"]["name"],
                "artifact": artifact.id,
                "n_episodes": summary["n_episodes"],
                "oracle_episodes": summary.get("oracle_episodes", 0),
                "perturbation": summary["level"],
                "safety_limits": summary.get("safety_limits", []),
                "strategies": {s: strategies[s] for s in ordered},
                "losses": summary.get("losses") or {},
            }
        )
    return out


def _fmt(value: Any, fmt: str = "{:.1f}") -> str:
    return "—" if value is None else fmt.format(value)


def robustness_blocks(robustness: list[dict], labels: dict[str, str]) -> list[tuple[Any, ...]]:
    """The section's document blocks (heading, explanation, one table per level)."""
    if not robustness:
        return []
    blocks: list[tuple[Any, ...]] = [("h", 2, "Robustness: a drifted plant with faulty sensors")]
    blocks.append(
        (
            "p",
            "Each strategy ran the same perturbed evaluation episodes (`hoflon stress`): "
            "parameter multipliers, sensor bias and drift, stuck sensors, dropped samples, one "
            "actuator's range loss and delays, drawn per episode from its own stream. "
            "'÷ nominal' divides the median reward by the strategy's median on the nominal plant; "
            "'÷ PI' and '÷ oracle' divide it by the PI's and the oracle's median on the same "
            "episodes (the oracle knows each perturbed model and the true state); 'beats PI' is "
            "the share of episodes won against the PI. Violations count episodes that crossed a "
            "safety limit.",
        )
    )
    headers = ["strategy", "median reward", "÷ nominal", "÷ PI", "beats PI", "÷ oracle",
               "lowest", "violations", "fallback"]  # fmt: skip
    for entry in robustness:
        level = entry["perturbation"]
        blocks.append(
            (
                "h",
                3,
                f"Level {entry['level']} ({entry['n_episodes']} episodes, {entry['artifact']})",
            )
        )
        blocks.append(
            (
                "p",
                f"Parameters ±{100 * level['parameters']:.0f} %, sensor bias up to "
                f"{100 * level['sensor_bias']:.0f} % and drift up to "
                f"{100 * level['sensor_drift']:.0f} % of span, stuck / dropped with probability "
                f"{level['stuck_probability']:g} / {level['dropped_probability']:g} for "
                f"{level['stuck_steps']} / {level['dropped_steps']} steps, range loss "
                f"{100 * level['range_loss']:.0f} %, delays {level['measurement_delay']} "
                f"(measurement) and {level['action_delay']} (action) samples. Safety limits: "
                f"{', '.join(entry['safety_limits']) or 'none declared'}."
                + (
                    f" The oracle ran on the first {entry['oracle_episodes']} episodes; "
                    "'÷ oracle' compares those."
                    if 0 < entry["oracle_episodes"] < entry["n_episodes"]
                    else ""
                ),
            )
        )
        rows = []
        for name, s in entry["strategies"].items():
            reward = s.get("reward") or {}
            fallback = s.get("fallback")
            fb = "—"
            if fallback:
                reasons = ", ".join(f"{k} {v}" for k, v in fallback["reasons"].items())
                fb = f"{100 * fallback['share']:.1f} % of steps" + (
                    f" ({reasons})" if reasons else ""
                )
            violations = s.get("violations") or {}
            rows.append(
                [
                    labels.get(name, name),
                    _fmt(reward.get("median")),
                    _fmt(s.get("retained_vs_nominal"), "{:.2f}"),
                    _fmt(s.get("retained_vs_pi"), "{:.2f}"),
                    _fmt(s.get("wins_over_pi"), "{:.0%}"),
                    _fmt(s.get("retained_vs_oracle"), "{:.2f}"),
                    _fmt(reward.get("min")),
                    str(violations.get("episodes", "—")),
                    fb,
                ]
            )
        blocks.append(("table", headers, rows))
        losses = _losses_text(entry.get("losses") or {})
        if losses:
            blocks.append(("p", losses))
    return blocks


def _losses_text(losses: dict[str, Any]) -> str:
    """Where HOFLON lost to the PI (the perturbations those episodes share, the gate)."""
    if not losses or not losses.get("losing_episodes"):
        return ""
    top = ", ".join(
        f"{p['column']} ({p['shift_in_std']:+.1f} standard deviations from all episodes' mean)"
        for p in losses["perturbations"][:3]
    )
    text = (
        f"HOFLON lost to the PI on {len(losses['losing_episodes'])} of {losses['n_episodes']} "
        f"episodes (median loss {losses['loss_median']:.1f}). Those episodes stand out by {top}."
    )
    sup = losses.get("supervised_on_losing")
    if sup:
        text += (
            f" Behind the supervisor, its φ_lat gate fired in {100 * sup['far_off_fired']:.0f} % "
            f"of them and {100 * sup['fallback_share']:.0f} % of their steps ran on the PI "
            f"(median reward {sup['reward_median']:.1f})."
        )
    return text


def robustness_figure(
    frames: Sequence[tuple[str, pd.DataFrame]], labels: dict[str, str], colors: dict[str, str]
) -> Any:
    """Reward against the largest parameter drift of the episode, one panel per level."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(4.2 * max(len(frames), 2), 3.8), layout="constrained")
    axes = fig.subplots(1, len(frames), squeeze=False)[0]
    for ax, (level, episodes) in zip(axes, frames, strict=True):
        ok = episodes[episodes["status"] == "ok"]
        size = 100.0 * drift_size(ok)
        for name in ok["strategy"].unique():
            mask = (ok["strategy"] == name).to_numpy()
            ax.scatter(
                size[mask], ok.loc[mask, "cumulative_reward"], s=9, alpha=0.6,
                color=colors.get(name), label=_SHORT.get(name, labels.get(name, name)),
            )  # fmt: skip
        ax.set_title(f"level {level}")
        ax.set_xlabel("largest parameter drift (%)")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("cumulative reward")
    handles, names = axes[-1].get_legend_handles_labels()
    fig.legend(handles, names, loc="outside lower center", ncols=min(len(names), 5), fontsize=8)
    return fig


def write_robustness_figure(
    directory: Path,
    frames: Sequence[tuple[str, pd.DataFrame]],
    labels: dict[str, str],
    colors: dict[str, str],
) -> dict[str, str] | None:
    """Save ``robustness.png``; the report's figure entry (None without stress artifacts)."""
    if not frames:
        return None
    from hoflon_cli.report.figures import save_figure

    name = "robustness.png"
    save_figure(robustness_figure(frames, labels, colors), directory / name)
    return {
        "file": name,
        "title": "Reward against parameter drift, per stress level",
        "caption": "Each dot is one perturbed episode of one strategy; the x axis is the "
        "episode's largest parameter drift |multiplier − 1| (its sensor and actuator faults "
        "are not shown).",
    }
