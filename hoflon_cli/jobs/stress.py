"""The stress job: every strategy on the same perturbed episodes, one ``stress`` artifact.

Frozen models in (the lineage rule of :mod:`hoflon_cli.jobs.models`), a perturbation level,
and the strategies to compare. Each strategy runs the same evaluation episodes through the
shared closed-loop runner on a :class:`~hoflon_cli.plants.perturb.PerturbedBatch`; episode i
meets the same perturbed plant whatever the strategy (its perturbation is drawn from its own
stream). ``hoflon-supervised`` is HOFLON behind the safety supervisor of ``hoflon serve`` (the
same :class:`~hoflon_cli.control.supervisor.SafetySupervisor`). The oracle plans with each
episode's perturbed model from its true state: the ceiling of that episode.

The artifact holds ``episodes.parquet`` (one row per strategy and episode: reward, RMSEs,
violations, the supervisor's fallback share and reasons, and the episode's perturbation),
``summary.json`` (the figures ``hoflon stress`` prints) and, with ``keep_steps``, every step.
Wall times are left out, so the same seed gives the same bytes.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hoflon_cli.errors import HoflonError
from hoflon_cli.jobs.control import build_policy, control_settings
from hoflon_cli.jobs.models import ModelChoice, resolve_models
from hoflon_cli.jobs.store import Commit, ProgressFactory, no_progress
from hoflon_cli.plants.definition import PlantDefinition
from hoflon_cli.store import Artifact, ArtifactStore

__all__ = [
    "STRESS_STRATEGIES",
    "StressResult",
    "parse_policies",
    "stress",
    "summarize",
    "loss_causes",
    "describe_losses",
]

STRESS_STRATEGIES = ("hoflon", "iql", "pi", "oracle", "hoflon-supervised")
"""What ``hoflon stress --policies`` accepts (``--supervised`` adds the last)."""

DEFAULT_POLICIES = ("hoflon", "iql", "pi", "oracle")


@dataclass(frozen=True)
class StressResult:
    """A committed stress artifact and its summary."""

    artifact: Artifact
    summary: dict[str, Any]


def parse_policies(text: str | None, supervised: bool) -> list[str]:
    """Strategies from ``"hoflon,pi"`` (None: all four); ``--supervised`` adds HOFLON behind the
    supervisor. A one-line HoflonError names an unknown one."""
    names = list(DEFAULT_POLICIES) if not text else [p.strip() for p in text.split(",")]
    for name in names:
        if name not in STRESS_STRATEGIES:
            raise HoflonError(
                f"unknown strategy '{name}' in --policies (known: {', '.join(STRESS_STRATEGIES)})"
            )
    if supervised and "hoflon-supervised" not in names:
        names.append("hoflon-supervised")
    if not names or len(set(names)) != len(names):
        raise HoflonError("--policies must name each strategy once")
    return names


def _supervised(plant: PlantDefinition, models: ModelChoice, settings: Any, sim: Any) -> Any:
    """HOFLON behind the supervisor: the plant's move limits, the φ_lat gate, no deadline."""
    from hoflon_cli.config import load_config
    from hoflon_cli.control.supervisor import (
        SafetySupervisor,
        SupervisedController,
        SupervisorConfig,
    )
    from hoflon_cli.evaluate.shadow import ShadowConfig, phi_threshold

    config = load_config(SupervisorConfig, plant, "supervisor")
    spec = plant.spec
    limits = sim.safety.move_limits
    if limits and not config.move_limit:
        move = tuple(
            float(limits[a.name] / a.scale) if a.name in limits else float(a.high - a.low)
            for a in spec.actions
        )
        config = dataclasses.replace(config, move_limit=move)
    # a simulated plant waits for the decision: its wall time is no fault here
    config = dataclasses.replace(config, decision_budget_s=float("inf"))
    from hoflon_cli.control.controller import HoflonController
    from hoflon_cli.jobs.models import load_critic_and_aae

    critic, aae = load_critic_and_aae(plant, models, manifold_pass=settings.manifold_pass)
    controller = HoflonController(plant, critic, aae, settings)
    threshold = config.phi_threshold
    if threshold is None:
        gate = ShadowConfig(threshold_percentile=config.phi_percentile)
        threshold, _ = phi_threshold(aae, settings.phi_space, gate)
    supervisor = SafetySupervisor(plant, config, phi_threshold=threshold)
    return SupervisedController(controller, supervisor)


_TIMINGS = ("solve_ms", "mean_solve_ms")
"""Wall-time columns, left out of the artifact so that the same seed gives the same bytes."""


def _episode_rows(strategy: str, rollout: Any) -> Any:
    table = rollout.episodes.drop(columns=list(_TIMINGS), errors="ignore")
    frame = rollout.frame
    if "mode" in frame.columns:
        by_run = frame.groupby("run_id", sort=True)
        table["fallback_share"] = (1.0 - by_run["mode"].mean()).values
        faults = frame[frame["fault"] != ""]
        counts = faults.groupby("run_id")["fault"].agg(lambda s: s.value_counts().to_dict())
        table["fallback_reasons"] = [
            json.dumps(counts.get(int(r), {}), sort_keys=True) for r in table["run_id"]
        ]
    table.insert(0, "strategy", strategy)
    return table


def _figures(values: np.ndarray) -> dict[str, float]:
    return {
        "median": float(np.median(values)),
        "mean": float(np.mean(values)),
        "std": float(np.std(values)),
        "p10": float(np.percentile(values, 10)),
        "min": float(np.min(values)),
    }


def summarize(episodes: Any, nominal: dict[str, float] | None = None) -> dict[str, Any]:
    """Per strategy: reward figures, retained shares against the PI and the oracle on the same
    episodes (median of per-episode ratios) and against the nominal plant, violations, and the
    supervisor's fallback share and reasons."""
    ok = episodes[episodes["status"] == "ok"]
    reward = ok.pivot(index="run_id", columns="strategy", values="cumulative_reward")
    out: dict[str, Any] = {}
    for strategy in episodes["strategy"].unique():
        rows = ok[ok["strategy"] == strategy]
        if rows.empty:
            out[strategy] = {"n_ok": 0}
            continue
        entry: dict[str, Any] = {
            "n_ok": len(rows),
            "reward": _figures(rows["cumulative_reward"].to_numpy()),
            "violations": {
                "episodes": int((rows["violations"] > 0).sum()),
                "steps": int(rows["violations"].sum()),
            },
        }
        for other in ("pi", "oracle"):
            if other in reward.columns and other != strategy:
                pair = reward[[strategy, other]].dropna()
                entry[f"wins_over_{other}"] = float((pair[strategy] > pair[other]).mean())
                entry[f"median_minus_{other}"] = float(
                    pair[strategy].median() - pair[other].median()
                )
        if "pi" in reward.columns:
            entry["below_pi_p10"] = int(
                (rows["cumulative_reward"] < np.percentile(reward["pi"].dropna(), 10)).sum()
            )
        if nominal and strategy in nominal:
            entry["retained_vs_nominal"] = float(
                np.median(rows["cumulative_reward"]) / nominal[strategy]
            )
        if "fallback_share" in rows.columns and rows["fallback_share"].notna().all():
            reasons: dict[str, int] = {}
            for text in rows["fallback_reasons"]:
                for k, v in json.loads(text).items():
                    reasons[k] = reasons.get(k, 0) + int(v)
            entry["fallback"] = {
                "share": float(rows["fallback_share"].mean()),
                "episodes": int((rows["fallback_share"] > 0).sum()),
                "reasons": dict(sorted(reasons.items(), key=lambda kv: -kv[1])),
            }
        out[strategy] = entry
    return out


_DRAWS = ("param_", "bias_", "drift_", "stuck_", "dropped")


def loss_causes(episodes: Any, strategy: str = "hoflon", against: str = "pi") -> dict[str, Any]:
    """Where ``strategy`` loses to ``against`` on the same episodes, and what those episodes share.

    For every perturbation column (and the range-loss actuator), the losing episodes' mean is
    compared with all episodes' in units of the column's spread; the largest come first. With
    the supervised run, it says how often the supervisor's φ_lat gate ("far-off") fired in the
    losing episodes, and what share of their steps ran on the fallback.
    """
    ok = episodes[episodes["status"] == "ok"]
    reward = ok.pivot(index="run_id", columns="strategy", values="cumulative_reward")
    if strategy not in reward.columns or against not in reward.columns:
        return {}
    pair = reward[[strategy, against]].dropna()
    losing = pair.index[pair[strategy] < pair[against]]
    draws = ok[ok["strategy"] == against].set_index("run_id").loc[pair.index]
    shifts = []
    for column in draws.columns:
        if not column.startswith(_DRAWS):
            continue
        values = draws[column].astype(float)
        spread = float(values.std())
        if spread > 0 and len(losing):
            shift = (float(values.loc[losing].mean()) - float(values.mean())) / spread
            shifts.append({"column": column, "shift_in_std": round(shift, 3)})
    shifts.sort(key=lambda item: -abs(item["shift_in_std"]))
    out: dict[str, Any] = {
        "strategy": strategy,
        "against": against,
        "n_episodes": len(pair),
        "losing_episodes": [int(r) for r in losing],
        "loss_median": float((pair[against] - pair[strategy]).loc[losing].median())
        if len(losing)
        else 0.0,
        "perturbations": shifts[:6],
    }
    if "range_loss_actuator" in draws.columns and len(losing):
        lost = draws["range_loss_actuator"]
        out["range_loss_actuator"] = {
            "losing": lost.loc[losing].value_counts().to_dict(),
            "all": lost.value_counts().to_dict(),
        }
    supervised = ok[ok["strategy"] == "hoflon-supervised"].set_index("run_id")
    if len(supervised) and len(losing):
        rows = supervised.loc[supervised.index.intersection(losing)]
        gate = [json.loads(t).get("far-off", 0) > 0 for t in rows["fallback_reasons"]]
        out["supervised_on_losing"] = {
            "far_off_fired": float(np.mean(gate)) if gate else 0.0,
            "fallback_share": float(rows["fallback_share"].mean()),
            "reward_median": float(rows["cumulative_reward"].median()),
        }
    return out


def describe_losses(losses: dict[str, Any]) -> str:
    """One sentence on where HOFLON loses to the PI and why (empty without a comparison)."""
    if not losses:
        return ""
    n, lost = losses["n_episodes"], len(losses["losing_episodes"])
    text = f"{losses['strategy']} loses to {losses['against']} on {lost} of {n} episodes"
    if not lost:
        return text + "."
    top = ", ".join(
        f"{p['column']} {p['shift_in_std']:+.1f} sd" for p in losses["perturbations"][:3]
    )
    text += f" (median loss {losses['loss_median']:.1f}); what they share: {top or 'nothing'}"
    sup = losses.get("supervised_on_losing")
    if sup:
        text += (
            f"; behind the supervisor the φ_lat gate fired in {100 * sup['far_off_fired']:.0f} % "
            f"of them, {100 * sup['fallback_share']:.0f} % of their steps ran on the PI"
        )
    return text + "."


def _nominal_medians(store: ArtifactStore, plant: PlantDefinition) -> dict[str, float]:
    """The median reward of each strategy's newest nominal rollout in the store (``hoflon
    control``), if any; the supervised run is compared with HOFLON's."""
    import pandas as pd

    from hoflon_cli.report.summary import rollout_strategy

    newest: dict[str, Artifact] = {}
    for art in store.list(kind="rollout", plant=plant.spec.id):
        strategy = rollout_strategy(art)
        if strategy not in newest or art.version > newest[strategy].version:
            newest[strategy] = art
    out: dict[str, float] = {}
    for strategy, art in newest.items():
        if "episodes.parquet" not in art.files:
            continue
        table = pd.read_parquet(art.path / "episodes.parquet")
        rewards = table.loc[table["status"] == "ok", "cumulative_reward"]
        if len(rewards):
            out[strategy] = float(rewards.median())
    if "hoflon" in out:  # the supervised run's nominal plant is HOFLON's
        out.setdefault("hoflon-supervised", out["hoflon"])
    return out


def stress(
    store: ArtifactStore,
    plant: PlantDefinition,
    level: str | Path = "medium",
    *,
    policies: list[str] | None = None,
    episodes: int = 100,
    seed: int = 0,
    jobs: int = 1,
    artifact: str = "latest",
    config_path: Path | None = None,
    profile: str | None = None,
    steps: int | None = None,
    keep_steps: bool = False,
    oracle_episodes: int | None = None,
    tag: str | None = None,
    progress: ProgressFactory = no_progress,
) -> StressResult:
    """Run each strategy on the same ``episodes`` perturbed evaluation episodes; commit them.

    Raises:
        HoflonError: A bad level or option, missing or mismatched models, a store that cannot
            take the artifact (all before the episodes).
    """
    from hoflon_cli.data.rollout import simulator_for
    from hoflon_cli.evaluate.closed_loop import DEFAULT_CHUNK_SIZE, evaluate
    from hoflon_cli.plants.perturb import load_level

    spec = plant.spec
    chosen = policies or list(DEFAULT_POLICIES)
    counts = (("episodes", episodes), ("jobs", jobs), ("steps", steps),
              ("oracle-episodes", oracle_episodes))  # fmt: skip
    for name, value in counts:
        if value is not None and value < 1:
            raise HoflonError(f"--{name} must be at least 1, got {value}")
    drawn = load_level(level)
    sim = simulator_for(plant, n_steps=steps)
    commit = Commit(store, "stress", spec.id, tag)
    agents: dict[str, Any] = {}
    parents: list[str] = []
    for strategy in chosen:  # every model resolved and built before the first episode
        base = "hoflon" if strategy == "hoflon-supervised" else strategy
        models = resolve_models(store, spec, base, artifact=artifact)
        settings = control_settings(plant, base, config_path=config_path, profile=profile)
        if strategy == "hoflon-supervised":
            agents[strategy] = _supervised(plant, models, settings, sim)
        else:
            agents[strategy] = build_policy(plant, strategy, models, settings)
        parents += [a.id for a in (models.critic, models.aae, models.iql, models.dataset) if a]
    import pandas as pd

    tables, frames = [], []
    for strategy, agent in agents.items():
        count = episodes
        if strategy == "oracle" and oracle_episodes is not None:
            count = min(episodes, oracle_episodes)  # the first ones: the same perturbed plants
        # every perturbed episode needs its own plans: the oracle's episodes go to the workers one
        # by one (an episode's numbers do not depend on its chunk)
        chunk = 1 if strategy == "oracle" else DEFAULT_CHUNK_SIZE
        with progress(f"{spec.short} {drawn.name}: {strategy}", count) as advance:
            rollout = evaluate(
                plant, agent, count, seed, jobs=jobs, n_steps=steps, progress=advance,
                perturbation=drawn, safety=True, chunk_size=chunk,
            )  # fmt: skip
        tables.append(_episode_rows(strategy, rollout))
        if keep_steps:
            steps_frame = rollout.frame.drop(columns=list(_TIMINGS), errors="ignore")
            frames.append(steps_frame.assign(strategy=strategy))
    table = pd.concat(tables, ignore_index=True)
    summary = {
        "level": drawn.to_dict(),
        "plant": spec.id,
        "n_episodes": episodes,
        "oracle_episodes": min(episodes, oracle_episodes or episodes) if "oracle" in chosen else 0,
        "seed": seed,
        "safety_limits": sim.safety.describe(),
        "strategies": summarize(table, _nominal_medians(store, plant)),
        "losses": loss_causes(table),
    }
    run_config = {
        "plant": spec.id,
        "level": drawn.to_dict(),
        "policies": chosen,
        "n_episodes": episodes,
        "n_steps": steps or spec.n_steps,
        "seed": seed,
        "oracle_episodes": oracle_episodes,
    }

    def fill(writer: Any) -> None:
        table.to_parquet(writer.path / "episodes.parquet", index=False)
        if frames:
            steps_frame = pd.concat(frames, ignore_index=True)
            steps_frame.to_parquet(writer.path / "steps.parquet", index=False)
        (writer.path / "summary.json").write_text(
            json.dumps(summary, indent=2, allow_nan=False) + "\n", encoding="utf-8"
        )
        writer.metrics.update({k: v for k, v in summary["strategies"].items()})
        writer.extra.update({"level": drawn.name, "policies": chosen})

    art = commit.write(fill, config=run_config, seed=seed, parents=sorted(set(parents)))
    return StressResult(art, summary)
