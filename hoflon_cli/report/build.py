"""``hoflon report``: gather artifacts -> summary dict -> Markdown + self-contained HTML.

The flow, one function each:

1. :func:`gather_inputs` picks the rollouts (the newest of every strategy, or those named), the
   dataset they were evaluated against (the rollouts' lineage, else the newest dataset) and the
   critic/AAE/IQL artifacts they used. With nothing to report it raises one line naming the
   commands still to run.
2. :func:`load_rollout` reads a rollout's ``episodes.parquet`` / ``steps.parquet`` (and checks
   that the two agree).
3. :func:`build_summary` computes the comparison rows, the paper's rows, training diagnostics
   and provenance: the JSON document ``summary.json``.
4. :func:`report_document` lays the summary out as blocks, rendered by :func:`render_markdown`
   and :func:`render_html` (every figure embedded as base64 PNG: one file, no external
   resources).
5. :func:`build_report` does all of it inside ``store.create(kind="report", ...)``, so a failure
   at any point leaves the store unchanged.
"""

from __future__ import annotations

import base64
import hashlib
import html
import json
import platform
import shutil
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from hoflon_cli import __version__
from hoflon_cli.errors import ArtifactError, HoflonError, StoreError
from hoflon_cli.evaluate.metrics import REWARD, episode_metrics, metric_columns, metric_label
from hoflon_cli.report import figures as fig
from hoflon_cli.report.tables import (
    PAPER_REWARD_NOTE,
    STRATEGY_LABELS,
    STRATEGY_ORDER,
    add_oracle_fractions,
    best_run_row,
    comparison_cells,
    finite_episodes,
    html_table,
    markdown_table,
    paper_cells,
    paper_rows,
    strategy_row,
)
from hoflon_cli.store.manifest import parse_artifact_id, to_jsonable

if TYPE_CHECKING:
    from hoflon_cli.plants.base import PlantSpec
    from hoflon_cli.store import Artifact, ArtifactStore

__all__ = [
    "SUMMARY_SCHEMA_VERSION",
    "REPORT_MARKDOWN",
    "REPORT_HTML",
    "SUMMARY_JSON",
    "STEPS_FILE",
    "EPISODES_FILE",
    "MODEL_KINDS",
    "ReportInputs",
    "RolloutData",
    "Report",
    "rollout_strategy",
    "missing_message",
    "gather_inputs",
    "load_rollout",
    "build_summary",
    "report_document",
    "render_markdown",
    "render_html",
    "build_report",
    "config_hash",
]

SUMMARY_SCHEMA_VERSION = 1
REPORT_MARKDOWN = "report.md"
REPORT_HTML = "report.html"
SUMMARY_JSON = "summary.json"
STEPS_FILE = "steps.parquet"
EPISODES_FILE = "episodes.parquet"
MODEL_KINDS = ("critic", "aae", "iql")
"""Kinds of the learned models a rollout may have used."""

_MODEL_FIGURES = {"critic": "critic_surface.png", "aae": "aae_reconstruction.png"}
_DIAGNOSTIC_KEYS = {
    "critic": ("r2_holdout_runs", "r2_train", "n_train_runs", "n_test_runs", "train_seconds"),
    "aae": ("test_mse", "test_mse_raw", "epochs_run", "train_seconds"),
    "iql": ("policy_r2_holdout", "q_r2_holdout", "train_seconds"),
}
_DIAGNOSTIC_LABELS = {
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
        spec: The plant spec.
        rollouts: The rollout artifacts, in display order.
        dataset: The dataset the rollouts were evaluated against (the Historical row).
        models: Learned-model artifacts used by the rollouts, by kind.
        selection: ``"newest per strategy"`` or ``"explicit"``.
        warnings: One line per oddity found while gathering.
    """

    spec: PlantSpec
    rollouts: tuple[Artifact, ...]
    dataset: Artifact
    models: dict[str, tuple[Artifact, ...]] = field(default_factory=dict)
    selection: str = "newest per strategy"
    warnings: tuple[str, ...] = ()

    @property
    def artifacts(self) -> list[Artifact]:
        """Every artifact used: the dataset, the models, then the rollouts (no duplicates)."""
        out: dict[str, Artifact] = {self.dataset.id: self.dataset}
        for kind in MODEL_KINDS:
            for artifact in self.models.get(kind, ()):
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


@dataclass(frozen=True)
class Report:
    """A committed report artifact and its summary.

    Attributes:
        artifact: The report artifact.
        summary: The content of its ``summary.json``.
    """

    artifact: Artifact
    summary: dict[str, Any]

    @property
    def html_path(self) -> Path:
        """The self-contained HTML report."""
        return self.artifact.file(REPORT_HTML)

    @property
    def markdown_path(self) -> Path:
        """The Markdown report (figures beside it)."""
        return self.artifact.file(REPORT_MARKDOWN)


def rollout_strategy(artifact: Artifact) -> str:
    """The strategy a rollout evaluated (``config.strategy``, else ``extra.strategy``)."""
    strategy = artifact.config.get("strategy") or artifact.extra.get("strategy")
    return str(strategy) if strategy else "unknown"


def _strategy_rank(strategy: str) -> int:
    return STRATEGY_ORDER.index(strategy) if strategy in STRATEGY_ORDER else len(STRATEGY_ORDER)


def missing_message(store: ArtifactStore, spec: PlantSpec) -> str:
    """The one-line "nothing to report" error naming the commands still to run."""
    short = spec.short
    steps = []
    if store.latest("dataset", spec.id, verify=False) is None:
        steps.append(f"hoflon generate-data --plant {short}")
    for kind in ("critic", "aae"):
        if store.latest(kind, spec.id, verify=False) is None:
            steps.append(f"hoflon train-{kind} --plant {short}")
    steps.append(f"hoflon control --plant {short} --policy hoflon")
    return f"nothing to report for {short}: no rollout yet — run: " + ", then ".join(steps)


def _lineage_ids(artifact: Artifact, kind: str) -> list[str]:
    """Ids of ``kind`` artifacts an artifact names: ``extra.artifacts[kind]``, then its parents."""
    ids: list[str] = []
    named = (artifact.extra.get("artifacts") or {}).get(kind)
    for value in named if isinstance(named, list) else [named]:
        if value:
            ids.append(str(value))
    for parent in artifact.parents:
        parsed = parse_artifact_id(parent)
        if parsed is not None and parsed[1] == kind and parent not in ids:
            ids.append(parent)
    return ids


def _resolve_named(
    store: ArtifactStore, ref: str, kind: str, owner: str, warnings: list[str]
) -> Artifact | None:
    """Resolve an id a manifest names; a missing one becomes a warning, a corrupt one an error."""
    try:
        return store.resolve(ref, kind=kind)
    except ArtifactError:
        raise
    except StoreError:
        warnings.append(f"{owner} names {kind} {ref}, which is no longer in the store")
        return None


def _select_rollouts(store: ArtifactStore, spec: PlantSpec, refs: Sequence[str]) -> list[Artifact]:
    if refs:
        chosen: dict[str, Artifact] = {}
        for ref in refs:
            artifact = store.resolve(ref, kind="rollout", plant=spec.id)
            chosen.setdefault(artifact.id, artifact)
        return list(chosen.values())
    newest: dict[str, Artifact] = {}
    for artifact in store.list(kind="rollout", plant=spec.id):
        strategy = rollout_strategy(artifact)
        if strategy not in newest or artifact.version > newest[strategy].version:
            newest[strategy] = artifact
    ordered = sorted(newest.items(), key=lambda item: (_strategy_rank(item[0]), item[0]))
    return [store.resolve(artifact.id, kind="rollout") for _, artifact in ordered]


def _choose_dataset(
    store: ArtifactStore, spec: PlantSpec, rollouts: Sequence[Artifact], warnings: list[str]
) -> Artifact:
    counts: Counter[str] = Counter()
    for rollout in rollouts:
        ids = _lineage_ids(rollout, "dataset")
        if not ids:  # a rollout that names only its models: follow them to their dataset
            for kind in MODEL_KINDS:
                for model_id in _lineage_ids(rollout, kind):
                    model = _resolve_named(store, model_id, kind, rollout.id, [])
                    if model is not None:
                        ids += [i for i in _lineage_ids(model, "dataset") if i not in ids]
        counts.update(set(ids[:1]))

    def preference(item: tuple[str, int]) -> tuple[int, int]:
        parsed = parse_artifact_id(item[0])
        return (-item[1], -(parsed[2] if parsed else 0))  # most used, then newest

    for dataset_id, _ in sorted(counts.items(), key=preference):
        dataset = _resolve_named(store, dataset_id, "dataset", "a rollout", warnings)
        if dataset is None:
            continue
        if len(counts) > 1:
            others = ", ".join(sorted(set(counts) - {dataset.id}))
            warnings.append(
                f"the rollouts were evaluated against different datasets; Historical uses "
                f"{dataset.id} (also named: {others})"
            )
        return dataset
    latest = store.latest("dataset", spec.id)
    if latest is None:
        raise HoflonError(
            f"nothing to report for {spec.short}: no dataset — run: hoflon generate-data "
            f"--plant {spec.short}"
        )
    warnings.append(f"no rollout names its dataset; Historical uses the newest, {latest.id}")
    return latest


def gather_inputs(
    store: ArtifactStore, spec: PlantSpec, rollout_refs: Sequence[str] = ()
) -> ReportInputs:
    """Resolve (and verify) every artifact a report of ``spec`` reads.

    Args:
        store: The artifact store.
        spec: The plant.
        rollout_refs: Rollouts to report (full ids, ``vN``, tags); empty for the newest
            rollout of every strategy.

    Raises:
        HoflonError: nothing to report (one line naming the commands to run).
        StoreError: an unknown ``rollout_refs`` entry; ArtifactError for a corrupt artifact.
    """
    warnings: list[str] = []
    rollouts = _select_rollouts(store, spec, rollout_refs)
    if not rollouts:
        raise HoflonError(missing_message(store, spec))
    dataset = _choose_dataset(store, spec, rollouts, warnings)
    models: dict[str, tuple[Artifact, ...]] = {}
    for kind in MODEL_KINDS:
        found: dict[str, Artifact] = {}
        for rollout in rollouts:
            for ref in _lineage_ids(rollout, kind):
                if ref in found:
                    continue
                model = _resolve_named(store, ref, kind, rollout.id, warnings)
                if model is not None:
                    found[model.id] = model
        if found:
            models[kind] = tuple(found.values())
    return ReportInputs(
        spec=spec,
        rollouts=tuple(rollouts),
        dataset=dataset,
        models=models,
        selection="explicit" if rollout_refs else "newest per strategy",
        warnings=tuple(warnings),
    )


# ---------------------------------------------------------------------------------- rollouts


def _read_parquet(artifact: Artifact, name: str) -> pd.DataFrame:
    try:
        return pd.read_parquet(artifact.file(name))
    except ArtifactError:
        raise
    except (OSError, ValueError) as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise ArtifactError(f"cannot read {name} of {artifact.id} ({first})") from None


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


def load_rollout(artifact: Artifact, spec: PlantSpec, label: str | None = None) -> RolloutData:
    """Read a rollout's episodes (and steps), recomputing what ``episodes.parquet`` lacks.

    Raises:
        ArtifactError: unreadable payload, or neither file holds what the table needs.
    """
    strategy = rollout_strategy(artifact)
    columns = metric_columns(spec)
    warnings: list[str] = []
    steps = None
    if STEPS_FILE in artifact.files:
        steps = _read_parquet(artifact, STEPS_FILE)
        _require(steps, spec.columns, artifact, STEPS_FILE)
        steps = steps.sort_values(["run_id", "step"], kind="mergesort").reset_index(drop=True)
    recomputed = episode_metrics(steps, spec) if steps is not None else None
    per_episode: pd.DataFrame | None = None
    if EPISODES_FILE in artifact.files:
        per_episode = _read_parquet(artifact, EPISODES_FILE)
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


def _labels(rollouts: Sequence[Artifact]) -> list[str]:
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
        "evaluation_seed": extra.get("evaluation_seed", config.get("seed", artifact.seed)),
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
    spec = inputs.spec
    per_run = episode_metrics(historical, spec)
    best = best_run_row(spec, per_run, source=inputs.dataset.id)
    best_reward = best["metrics"][REWARD]
    rows = [
        strategy_row(
            spec,
            per_run,
            key="historical",
            strategy="historical",
            label=STRATEGY_LABELS["historical"],
            source=inputs.dataset.id,
            best_reward=best_reward,
        )
    ]
    for rollout in rollouts:
        rows.append(
            strategy_row(
                spec,
                rollout.per_episode,
                key=rollout.artifact.id,
                strategy=rollout.strategy,
                label=rollout.label,
                source=rollout.artifact.id,
                best_reward=best_reward,
            )
        )
    oracle_mean = add_oracle_fractions(rows, best)
    libraries: dict[str, set[str]] = {}
    for artifact in inputs.artifacts:
        for name, version in (artifact.extra.get("libraries") or {}).items():
            libraries.setdefault(str(name), set()).add(str(version))
        if artifact.manifest.get("hoflon_version"):
            libraries.setdefault("hoflon", set()).add(str(artifact.manifest["hoflon_version"]))
    warnings = list(inputs.warnings)
    for rollout in rollouts:
        warnings += rollout.warnings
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
                "per_scaled_unit": float(fig.difference_to_physical(spec.signal(error), 1.0)),
            }
            for error, tracked in zip(spec.errors, spec.tracked, strict=True)
        },
        "table": rows,
        "best_historical": best,
        "oracle_reward_mean": oracle_mean,
        "paper": {
            "rows": paper_rows(spec),
            "note": PAPER_REWARD_NOTE if spec.id == "paper-machine" else None,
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
    return to_jsonable(summary, "summary")


# ----------------------------------------------------------------------------------- figures


def _episode(frame: pd.DataFrame, run_id: int) -> pd.DataFrame:
    return frame[frame["run_id"] == run_id]


def _make_figures(
    inputs: ReportInputs,
    historical: pd.DataFrame,
    rollouts: Sequence[RolloutData],
    summary: dict[str, Any],
    directory: Path,
) -> list[dict[str, str]]:
    """Write the report's PNGs into ``directory``; returns ``[{file, title, caption}]``."""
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

    for kind, name in _MODEL_FIGURES.items():
        for model in inputs.models.get(kind, ()):
            if name in model.files:
                shutil.copyfile(model.file(name), directory / name)
                what = "critic surface" if kind == "critic" else "AAE reconstruction"
                made.append(
                    {
                        "file": name,
                        "title": f"{spec.title}: {what} ({model.id})",
                        "caption": (
                            "Q̂ over the action space at a representative state, with the "
                            "actions the data visited (from the critic artifact)."
                            if kind == "critic"
                            else "AAE reconstruction of a held-out historical run (from the "
                            "AAE artifact)."
                        ),
                    }
                )
                break
    return made


# ---------------------------------------------------------------------------------- document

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


def report_document(summary: dict[str, Any]) -> tuple[str, list[Block]]:
    """Title and layout blocks of a report, shared by the Markdown and HTML renderers."""
    from hoflon_cli.plants.registry import get_plant_spec

    spec = get_plant_spec(summary["plant"]["id"])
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
                "true state, maximizing the noise-free reward of its predicted trajectory; it is "
                "the ceiling of this comparison and not available on a real plant. 'fraction of "
                "oracle' divides a strategy's mean cumulative reward (for the best historical "
                "run: its reward) by the oracle's mean "
                f"({summary['oracle_reward_mean']:.1f}).",
            )
        )
    if summary["paper"]["rows"]:
        blocks.append(("h", 2, "The paper's table (SPEC 7)"))
        headers, cells = paper_cells(spec, summary["paper"]["rows"])
        blocks.append(("table", headers, cells))
        if summary["paper"]["note"]:
            blocks.append(("note", summary["paper"]["note"]))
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
                label = _DIAGNOSTIC_LABELS.get(key, key)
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


def render_markdown(summary: dict[str, Any]) -> str:
    """The report as Markdown; figures are linked as files beside ``report.md``."""
    title, blocks = report_document(summary)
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
table{border-collapse:collapse;margin:.8rem 0;font-size:.9rem}
th,td{border:1px solid #ccc;padding:.25rem .6rem;text-align:right;white-space:nowrap}
thead th{background:#f3f3f3}tbody th,td.text{text-align:left}tbody th{font-weight:600}
.note{background:#fff8e1;border-left:4px solid #f0b400;padding:.5rem .8rem}
figure{margin:1.2rem 0}figure img{max-width:100%;border:1px solid #eee}
figcaption{font-size:.9rem;color:#555}
""".strip()


def render_html(summary: dict[str, Any], figure_dir: Path) -> str:
    """The report as one self-contained HTML file: inline CSS, figures as base64 PNG."""
    title, blocks = report_document(summary)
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
            parts.append(html_table(block[1], block[2]))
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


# ------------------------------------------------------------------------------------ report


def build_report(store: ArtifactStore, spec: PlantSpec, rollout_refs: Sequence[str] = ()) -> Report:
    """Gather, summarize, draw and commit a report artifact of ``spec``.

    The artifact holds ``report.md``, ``report.html`` (self-contained), the PNG figures and
    ``summary.json``; its parents are every artifact the report read.

    Raises:
        HoflonError: nothing to report; StoreError/ArtifactError/DatasetError for bad inputs.
    """
    from hoflon_cli.data.io import DATASET_FILE, read_dataset

    inputs = gather_inputs(store, spec, rollout_refs)
    historical, _ = read_dataset(inputs.dataset.file(DATASET_FILE), spec)
    labels = _labels(inputs.rollouts)
    rollouts = [
        load_rollout(artifact, spec, label)
        for artifact, label in zip(inputs.rollouts, labels, strict=True)
    ]
    summary = build_summary(inputs, historical, rollouts)
    parents = [artifact.id for artifact in inputs.artifacts]
    config = {
        "plant": spec.id,
        "selection": inputs.selection,
        "rollouts": summary["rollouts"],
        "dataset": inputs.dataset.id,
    }
    with store.create(kind="report", plant=spec.id, config=config, parents=parents) as writer:
        directory = writer.path
        summary["figures"] = _make_figures(inputs, historical, rollouts, summary, directory)
        (directory / SUMMARY_JSON).write_text(
            json.dumps(summary, indent=2, allow_nan=False) + "\n", encoding="utf-8"
        )
        (directory / REPORT_MARKDOWN).write_text(render_markdown(summary), encoding="utf-8")
        (directory / REPORT_HTML).write_text(render_html(summary, directory), encoding="utf-8")
        writer.metrics.update(
            {
                "best_historical_reward": summary["best_historical"]["metrics"][REWARD],
                "reward_mean": {
                    row["key"]: (row["metrics"].get(REWARD) or {}).get("mean")
                    for row in summary["table"]
                },
                "reward_ratio_to_best_historical": {
                    row["key"]: row["reward_ratio_to_best_historical"] for row in summary["table"]
                },
            }
        )
        if summary["oracle_reward_mean"] is not None:
            writer.metrics["fraction_of_oracle"] = {
                row["key"]: row.get("fraction_of_oracle") for row in summary["table"]
            }
        writer.extra.update({"figures": [f["file"] for f in summary["figures"]]})
    return Report(artifact=writer.artifact, summary=summary)
