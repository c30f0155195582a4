"""The report's content: the rollouts' episodes, the comparison rows and ``summary.json``.

The jobs layer gathers the artifacts (selection and lineage, :mod:`hoflon_cli.jobs.report`) and
reads their files; this module turns them into the report's JSON document:

1. :func:`rollout_data` checks a rollout's ``episodes.parquet`` against its ``steps.parquet``
   (recomputing what the first lacks);
2. :func:`build_summary` computes the comparison rows, the robustness of the result (spread and
   failed episodes, :mod:`hoflon_cli.report.result_robustness`), the paper's rows, training
   diagnostics and provenance.

Artifacts arrive as store objects but are only read through their manifest's fields
(:class:`ArtifactLike`): this package neither resolves nor writes artifacts.
"""

from __future__ import annotations

import hashlib
import json
import platform
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import pandas as pd

from hoflon_cli import __version__
from hoflon_cli.errors import ArtifactError
from hoflon_cli.evaluate.metrics import REWARD, episode_metrics, metric_columns, metric_label
from hoflon_cli.jsonable import to_jsonable
from hoflon_cli.report.figures import difference_to_physical
from hoflon_cli.report.result_robustness import StrategyEpisodes, result_robustness
from hoflon_cli.report.tables import (
    STRATEGY_LABELS,
    STRATEGY_ORDER,
    add_oracle_fractions,
    best_run_row,
    paper_rows,
    strategy_row,
)

if TYPE_CHECKING:
    from hoflon_cli.plants.base import PlantSpec
    from hoflon_cli.plants.definition import PlantDefinition

__all__ = [
    "SUMMARY_SCHEMA_VERSION",
    "REPORT_MARKDOWN",
    "REPORT_HTML",
    "SUMMARY_JSON",
    "STEPS_FILE",
    "EPISODES_FILE",
    "MODEL_KINDS",
    "MODEL_FIGURES",
    "DIAGNOSTIC_LABELS",
    "ArtifactLike",
    "ReportInputs",
    "RolloutData",
    "rollout_strategy",
    "strategy_rank",
    "rollout_labels",
    "rollout_data",
    "build_summary",
    "config_hash",
]


class ArtifactLike(Protocol):
    """What the report reads of an artifact (a store ``Artifact`` has all of it)."""

    @property
    def id(self) -> str: ...
    @property
    def kind(self) -> str: ...
    @property
    def version(self) -> int: ...
    @property
    def created_at(self) -> str: ...
    @property
    def seed(self) -> int | None: ...
    @property
    def parents(self) -> list[str]: ...
    @property
    def config(self) -> dict[str, Any]: ...
    @property
    def metrics(self) -> dict[str, Any]: ...
    @property
    def extra(self) -> dict[str, Any]: ...
    @property
    def manifest(self) -> dict[str, Any]: ...


Artifact = ArtifactLike

SUMMARY_SCHEMA_VERSION = 1
REPORT_MARKDOWN = "report.md"
REPORT_HTML = "report.html"
SUMMARY_JSON = "summary.json"
STEPS_FILE = "steps.parquet"
EPISODES_FILE = "episodes.parquet"
MODEL_KINDS = ("critic", "aae", "iql")
"""Kinds of the learned models a rollout may have used."""

MODEL_FIGURES = {"critic": "critic_surface.png", "aae": "aae_reconstruction.png"}
"""The diagnostic figure each model kind's artifact carries (copied into reports)."""
_DIAGNOSTIC_KEYS = {
    "critic": ("r2_holdout_runs", "r2_train", "n_train_runs", "n_test_runs", "train_seconds"),
    "aae": ("test_mse", "test_mse_raw", "epochs_run", "train_seconds"),
    "iql": ("policy_r2_holdout", "q_r2_holdout", "train_seconds"),
}
DIAGNOSTIC_LABELS = {
    "r2_holdout_runs": "hold-out R² (whole runs)",
    "r2_train": "train R²",
    "n_train_runs": "train runs",
    "n_test_runs": "hold-out runs",
    "train_seconds": "train time [s]",
    "test_mse": "test MSE (scaled [-1, 1])",
    "test_mse_raw": "test MSE (dataset units)",
    "epochs_run": "epochs",
    "policy_r2_holdout": "policy hold-out R²",
    "q_r2_holdout": "Q hold-out R²",
}
_METRIC_TOLERANCE = 1e-6
"""Relative tolerance when checking episodes.parquet against metrics recomputed from steps."""


# ----------------------------------------------------------------------------------- inputs


@dataclass(frozen=True)
class ReportInputs:
    """Everything a report reads, resolved and hash-verified.

    Attributes:
        plant: The plant's definition.
        rollouts: The rollout artifacts, in display order.
        dataset: The dataset the rollouts were evaluated against (the Historical row).
        models: Learned-model artifacts used by the rollouts, by kind.
        selection: ``"newest per strategy"`` or ``"explicit"``.
        warnings: One line per oddity found while gathering.
    """

    plant: PlantDefinition
    rollouts: tuple[Artifact, ...]
    dataset: Artifact
    models: dict[str, tuple[Artifact, ...]] = field(default_factory=dict)
    selection: str = "newest per strategy"
    warnings: tuple[str, ...] = ()
    stress: tuple[Artifact, ...] = ()
    """The newest stress artifact of each level (the robustness section), if any."""
    scaling: Artifact | None = None
    """The newest scaling artifact (the section "How much data is enough"), if any."""
    grade_rollouts: tuple[Artifact, ...] = ()
    """The rollouts of every grade change, one per strategy, HOFLON's first (the section
    "Every grade change", :mod:`hoflon_cli.report.grades`); empty: no section."""
    grade_specialist: Artifact | None = None
    """The HOFLON rollout of the default change alone that the section compares with."""

    @property
    def spec(self) -> PlantSpec:
        """The plant's spec."""
        return self.plant.spec

    @property
    def artifacts(self) -> list[Artifact]:
        """Every artifact used: the dataset, the models, then the rollouts (no duplicates)."""
        out: dict[str, Artifact] = {self.dataset.id: self.dataset}
        for kind in MODEL_KINDS:
            for artifact in self.models.get(kind, ()):
                out.setdefault(artifact.id, artifact)
        for artifact in (*self.stress, *([self.scaling] if self.scaling else [])):
            out.setdefault(artifact.id, artifact)
        specialist = [self.grade_specialist] if self.grade_specialist else []
        for artifact in (*self.grade_rollouts, *specialist):
            out.setdefault(artifact.id, artifact)
        for artifact in self.rollouts:
            out.setdefault(artifact.id, artifact)
        return list(out.values())


@dataclass(frozen=True)
class RolloutData:
    """The episodes of one rollout.

    Attributes:
        artifact: The rollout artifact.
        strategy: ``hoflon``, ``iql``, ``pi`` (or whatever the rollout names).
        label: Display name (unique within a report).
        per_episode: One row per episode: ``run_id`` and the metric columns (plus ``status``).
        steps: Every step of every episode in dataset columns, or None if not stored.
        warnings: One line per inconsistency found.
    """

    artifact: Artifact
    strategy: str
    label: str
    per_episode: pd.DataFrame
    steps: pd.DataFrame | None
    warnings: tuple[str, ...] = ()


def rollout_strategy(artifact: Artifact) -> str:
    """The strategy a rollout evaluated (``config.strategy``, else ``extra.strategy``).

    An oracle rollout written before the oracle kept the plant's safety limits (its config has
    no ``safety_limits``) is the unconstrained oracle.
    """
    strategy = artifact.config.get("strategy") or artifact.extra.get("strategy")
    if strategy == "oracle" and "safety_limits" not in artifact.config:
        return "oracle-unconstrained"
    return str(strategy) if strategy else "unknown"


def strategy_rank(strategy: str) -> int:
    """Display position of a strategy (unknown strategies last)."""
    return STRATEGY_ORDER.index(strategy) if strategy in STRATEGY_ORDER else len(STRATEGY_ORDER)


# ---------------------------------------------------------------------------------- rollouts


def _require(frame: pd.DataFrame, columns: Sequence[str], artifact: Artifact, name: str) -> None:
    missing = [c for c in columns if c not in frame.columns]
    if missing:
        raise ArtifactError(f"{name} of {artifact.id} lacks column(s) {', '.join(missing)}")


def _compare_metrics(
    stored: pd.DataFrame, recomputed: pd.DataFrame, spec: PlantSpec, artifact: Artifact
) -> list[str]:
    merged = stored.merge(recomputed, on="run_id", suffixes=("", "_steps"))
    problems = []
    if len(merged) != len(stored):
        problems.append(
            f"{artifact.id}: {len(stored) - len(merged)} episode(s) of {EPISODES_FILE} have "
            f"no steps in {STEPS_FILE}"
        )
    for column in metric_columns(spec):
        a = merged[column].to_numpy(dtype=float)
        b = merged[f"{column}_steps"].to_numpy(dtype=float)
        both = np.isfinite(a) & np.isfinite(b)
        scale = np.maximum(1.0, np.abs(b[both]))
        if np.any(np.abs(a[both] - b[both]) > _METRIC_TOLERANCE * scale):
            problems.append(
                f"{artifact.id}: {column} in {EPISODES_FILE} differs from its {STEPS_FILE}; "
                "the table uses episodes.parquet"
            )
    return problems


def rollout_data(
    artifact: Artifact,
    spec: PlantSpec,
    episodes: pd.DataFrame | None,
    steps: pd.DataFrame | None,
    label: str | None = None,
) -> RolloutData:
    """A rollout's episodes (and steps), recomputing what ``episodes.parquet`` lacks.

    Args:
        artifact: The rollout artifact (its manifest).
        spec: The plant's spec.
        episodes: Its ``episodes.parquet``, or None when it has none.
        steps: Its ``steps.parquet``, or None when it has none.
        label: Display name (default: the strategy's).

    Raises:
        ArtifactError: neither file holds what the table needs.
    """
    strategy = rollout_strategy(artifact)
    columns = metric_columns(spec)
    warnings: list[str] = []
    if steps is not None:
        _require(steps, spec.columns, artifact, STEPS_FILE)
        steps = steps.sort_values(["run_id", "step"], kind="mergesort").reset_index(drop=True)
    recomputed = episode_metrics(steps, spec) if steps is not None else None
    per_episode = episodes
    if per_episode is not None:
        _require(per_episode, ["run_id"], artifact, EPISODES_FILE)
        if all(c in per_episode.columns for c in columns):
            if recomputed is not None:
                warnings += _compare_metrics(per_episode, recomputed, spec, artifact)
        elif recomputed is not None:
            warnings.append(f"{artifact.id}: {EPISODES_FILE} lacks metrics; recomputed from steps")
            extra = [c for c in per_episode.columns if c not in columns]
            per_episode = per_episode[extra].merge(recomputed, on="run_id", how="left")
        else:
            _require(per_episode, columns, artifact, EPISODES_FILE)
    elif recomputed is not None:
        per_episode = recomputed
    else:
        raise ArtifactError(f"rollout {artifact.id} has neither {EPISODES_FILE} nor {STEPS_FILE}")
    per_episode = per_episode.sort_values("run_id", kind="mergesort").reset_index(drop=True)
    if "status" in per_episode.columns:
        failed = int((per_episode["status"].astype(str) != "ok").sum())
        if failed:
            warnings.append(f"{artifact.id}: {failed} episode(s) did not finish with status ok")
    return RolloutData(
        artifact=artifact,
        strategy=strategy,
        label=label or STRATEGY_LABELS.get(strategy, strategy),
        per_episode=per_episode,
        steps=steps,
        warnings=tuple(warnings),
    )


def rollout_labels(rollouts: Sequence[Artifact]) -> list[str]:
    """Display names of rollouts, with the version added where two would read the same."""
    base = [STRATEGY_LABELS.get(s, s) for s in map(rollout_strategy, rollouts)]
    counts = Counter(base)
    return [
        f"{label} (v{artifact.version})" if counts[label] > 1 else label
        for label, artifact in zip(base, rollouts, strict=True)
    ]


# ----------------------------------------------------------------------------------- summary


def config_hash(config: dict[str, Any]) -> str:
    """First 12 hex digits of the SHA-256 of the canonical JSON of ``config``."""
    text = json.dumps(to_jsonable(config), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def _config_summary(config: dict[str, Any], limit: int = 110) -> str:
    parts = []
    for key, value in config.items():
        if isinstance(value, dict | list) or value is None:
            continue
        parts.append(f"{key}={value}")
    text = ", ".join(parts)
    return text if len(text) <= limit else text[: limit - 1] + "…"


def _provenance(artifact: Artifact) -> dict[str, Any]:
    return {
        "id": artifact.id,
        "kind": artifact.kind,
        "created_at": artifact.created_at,
        "seed": artifact.seed,
        "parents": artifact.parents,
        "config_hash": config_hash(artifact.config),
        "config_summary": _config_summary(artifact.config),
        "hoflon_version": artifact.manifest.get("hoflon_version"),
        "git_commit": artifact.manifest.get("git_commit"),
        "libraries": dict(artifact.extra.get("libraries") or {}),
    }


def _environment() -> dict[str, str]:
    import matplotlib
    import pyarrow

    return {
        "hoflon": __version__,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "pandas": pd.__version__,
        "pyarrow": pyarrow.__version__,
        "matplotlib": matplotlib.__version__,
    }


def _diagnostics(models: dict[str, tuple[Artifact, ...]]) -> dict[str, list[dict[str, Any]]]:
    out: dict[str, list[dict[str, Any]]] = {}
    for kind in MODEL_KINDS:
        entries = []
        for artifact in models.get(kind, ()):
            metrics = artifact.metrics
            entry = {"id": artifact.id}
            entry.update({k: metrics[k] for k in _DIAGNOSTIC_KEYS[kind] if k in metrics})
            entries.append(entry)
        if entries:
            out[kind] = entries
    return out


def _evaluation_seed(artifact: Artifact) -> Any:
    """The seed a rollout's evaluation episodes were drawn with."""
    return artifact.extra.get("evaluation_seed", artifact.config.get("seed", artifact.seed))


def _control(rollout: RolloutData) -> dict[str, Any]:
    artifact = rollout.artifact
    config, extra = artifact.config, artifact.extra
    status = rollout.per_episode.get("status")
    return {
        "id": artifact.id,
        "label": rollout.label,
        "strategy": rollout.strategy,
        "n_episodes": int(len(rollout.per_episode)),
        "n_failed": int((status.astype(str) != "ok").sum()) if status is not None else 0,
        "evaluation_seed": _evaluation_seed(artifact),
        "solver": extra.get("solver", config.get("solver")),
        "solve_ms": artifact.metrics.get("solve_ms"),
    }


def build_summary(
    inputs: ReportInputs, historical: pd.DataFrame, rollouts: Sequence[RolloutData]
) -> dict[str, Any]:
    """The report's JSON document (``summary.json``), without the figure list.

    Args:
        inputs: The gathered artifacts.
        historical: The dataset frame (validated, dataset columns).
        rollouts: The loaded rollouts, in display order.
    """
    spec, reference = inputs.spec, inputs.plant.reference
    per_run = episode_metrics(historical, spec)
    best = best_run_row(spec, per_run, source=inputs.dataset.id)
    best_reward = best["metrics"][REWARD]
    # the logged runs and every rollout: one group of episodes each, for both tables
    groups = [
        StrategyEpisodes(
            key="historical",
            strategy="historical",
            label=STRATEGY_LABELS["historical"],
            source=inputs.dataset.id,
            per_episode=per_run,
        )
    ]
    for rollout in rollouts:
        groups.append(
            StrategyEpisodes(
                key=rollout.artifact.id,
                strategy=rollout.strategy,
                label=rollout.label,
                source=rollout.artifact.id,
                per_episode=rollout.per_episode,
                evaluation_seed=_evaluation_seed(rollout.artifact),
            )
        )
    rows = [
        strategy_row(
            spec,
            group.per_episode,
            key=group.key,
            strategy=group.strategy,
            label=group.label,
            source=group.source,
            best_reward=best_reward,
        )
        for group in groups
    ]
    oracle_mean = add_oracle_fractions(rows, best)
    spread = result_robustness(inputs.plant.failure, groups, spec)
    libraries: dict[str, set[str]] = {}
    for artifact in inputs.artifacts:
        for name, version in (artifact.extra.get("libraries") or {}).items():
            libraries.setdefault(str(name), set()).add(str(version))
        if artifact.manifest.get("hoflon_version"):
            libraries.setdefault("hoflon", set()).add(str(artifact.manifest["hoflon_version"]))
    warnings = list(inputs.warnings)
    for rollout in rollouts:
        warnings += rollout.warnings
    warnings += spread["warnings"]
    summary = {
        "schema_version": SUMMARY_SCHEMA_VERSION,
        "plant": {"id": spec.id, "short": spec.short, "title": spec.title, "version": spec.version},
        "selection": inputs.selection,
        "dataset": inputs.dataset.id,
        "rollouts": [r.artifact.id for r in rollouts],
        "columns": metric_columns(spec),
        "column_labels": {c: metric_label(spec, c) for c in metric_columns(spec)},
        "rmse_units": {
            error: {
                "tracked": tracked,
                "unit": spec.signal(error).unit,
                "per_scaled_unit": float(difference_to_physical(spec.signal(error), 1.0)),
            }
            for error, tracked in zip(spec.errors, spec.tracked, strict=True)
        },
        "table": rows,
        "best_historical": best,
        "oracle_reward_mean": oracle_mean,
        "result_robustness": spread,
        "paper": {
            "rows": paper_rows(reference),
            "note": reference.note if reference is not None else None,
        },
        "diagnostics": _diagnostics(inputs.models),
        "control": [_control(r) for r in rollouts],
        "provenance": {
            "artifacts": [_provenance(a) for a in inputs.artifacts],
            "libraries": {k: sorted(v) for k, v in sorted(libraries.items())},
            "environment": _environment(),
        },
        "figures": [],
        "warnings": warnings,
    }
    return dict(to_jsonable(summary, "summary"))
