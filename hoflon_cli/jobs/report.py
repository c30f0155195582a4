"""The report job: which artifacts a report reads (selection and lineage), then the report.

A report shows the newest rollout of every strategy (or the rollouts named), the dataset they
were evaluated against (the rollouts' lineage, else the newest dataset) and the models they
used. :func:`report` gathers and verifies them, reads their files and commits a report
artifact written by :func:`hoflon_cli.report.build.write_report` — so a failure at any point
leaves the store unchanged.

On a plant with grades a report is about one grade change (the plant's default unless
``transition`` names another): only rollouts of that change are selected (a rollout that
records none ran the default), and the Historical rows are the dataset's runs of that change —
from the rollouts' dataset if it has any, else from the newest dataset that does.

A report on the default change also shows every grade change (:mod:`hoflon_cli.report.grades`)
when the store holds a HOFLON rollout of several changes (``hoflon control --transitions``):
the newest one, the newest rollout of several changes of each other strategy (those that ran
the same changes, seed and steps first) and the HOFLON specialist, the newest rollout of the
default change alone whose models come from another dataset (rollouts of the validation
streams, ``control --validation``, are left out).
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from hoflon_cli.errors import ArtifactError, HoflonError, StoreError
from hoflon_cli.jobs.data import dataset_transitions, transition_runs
from hoflon_cli.jobs.scaling import load_scaling, newest_scaling
from hoflon_cli.jobs.store import Commit
from hoflon_cli.plants.base import PlantSpec
from hoflon_cli.plants.definition import PlantDefinition
from hoflon_cli.report.grades import GRADE_STRATEGIES, GradeRollout
from hoflon_cli.report.summary import (
    EPISODES_FILE,
    MODEL_FIGURES,
    MODEL_KINDS,
    REPORT_HTML,
    REPORT_MARKDOWN,
    STEPS_FILE,
    ReportInputs,
    RolloutData,
    rollout_data,
    rollout_labels,
    rollout_strategy,
    strategy_rank,
)
from hoflon_cli.store import Artifact, ArtifactStore, parse_artifact_id

__all__ = [
    "Report",
    "missing_message",
    "rollout_transition",
    "gather_inputs",
    "load_rollout",
    "load_grade_rollouts",
    "report",
]


@dataclass(frozen=True)
class Report:
    """A committed report artifact and its summary."""

    artifact: Artifact
    summary: dict[str, Any]
    """The content of its ``summary.json``."""

    @property
    def html_path(self) -> Path:
        """The self-contained HTML report."""
        return self.artifact.file(REPORT_HTML)

    @property
    def markdown_path(self) -> Path:
        """The Markdown report (figures beside it)."""
        return self.artifact.file(REPORT_MARKDOWN)


def missing_message(store: ArtifactStore, plant: PlantDefinition | PlantSpec) -> str:
    """The one-line "nothing to report" error naming the commands still to run."""
    spec = plant.spec if isinstance(plant, PlantDefinition) else plant
    change = _other_change(plant) if isinstance(plant, PlantDefinition) else None
    on = f" --transition {change}" if change else ""
    short = spec.short
    steps = []
    if store.latest("dataset", spec.id, verify=False) is None:
        steps.append(f"hoflon generate-data --plant {short}")
    for kind in ("critic", "aae"):
        if store.latest(kind, spec.id, verify=False) is None:
            steps.append(f"hoflon train-{kind} --plant {short}")
    steps.append(f"hoflon control --plant {short}{on} --policy hoflon")
    what = f"{short} on {change}" if change else short
    return f"nothing to report for {what}: no rollout yet — run: " + ", then ".join(steps)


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


def rollout_transition(artifact: Artifact, plant: PlantDefinition) -> str | None:
    """The grade change a rollout ran (its config's; none recorded: the plant's default)."""
    if plant.grades is None:
        return None
    if "transitions" in artifact.config:  # several changes: the report's grade-change section
        return None
    return str(artifact.config.get("transition") or plant.grades.default.label)


def _select_rollouts(
    store: ArtifactStore, plant: PlantDefinition, refs: Sequence[str]
) -> list[Artifact]:
    spec, wanted = plant.spec, plant.transition_label
    if refs:
        chosen: dict[str, Artifact] = {}
        for ref in refs:
            artifact = store.resolve(ref, kind="rollout", plant=spec.id)
            ran = rollout_transition(artifact, plant)
            if "transitions" in artifact.config:
                raise HoflonError(
                    f"rollout {artifact.id} ran {len(artifact.config['transitions'])} grade "
                    "changes; hoflon report shows it in its grade-change section, without --rollout"
                )
            if ran != wanted:
                raise HoflonError(
                    f"rollout {artifact.id} ran {ran}, the report is on {wanted} "
                    f"(give --transition {ran})"
                )
            chosen.setdefault(artifact.id, artifact)
        return list(chosen.values())
    newest: dict[str, Artifact] = {}
    for artifact in store.list(kind="rollout", plant=spec.id):
        if rollout_transition(artifact, plant) != wanted:
            continue
        if artifact.config.get("purpose", "evaluation") != "evaluation":
            continue  # validation episodes (control --validation) choose settings, not results
        strategy = rollout_strategy(artifact)
        if strategy not in newest or artifact.version > newest[strategy].version:
            newest[strategy] = artifact
    ordered = sorted(newest.items(), key=lambda item: (strategy_rank(item[0]), item[0]))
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
    store: ArtifactStore, plant: PlantDefinition, rollout_refs: Sequence[str] = ()
) -> ReportInputs:
    """Resolve (and verify) every artifact a report of ``plant`` reads.

    Args:
        store: The artifact store.
        plant: The plant's definition.
        rollout_refs: Rollouts to report (full ids, ``vN``, tags); empty for the newest
            rollout of every strategy.

    Raises:
        HoflonError: nothing to report (one line naming the commands to run).
        StoreError: an unknown ``rollout_refs`` entry; ArtifactError for a corrupt artifact.
    """
    spec = plant.spec
    warnings: list[str] = []
    rollouts = _select_rollouts(store, plant, rollout_refs)
    if not rollouts:
        raise HoflonError(missing_message(store, plant))
    dataset = _historical_dataset(
        store, plant, _choose_dataset(store, spec, rollouts, warnings), warnings
    )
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
    grade_rollouts: tuple[Artifact, ...] = ()
    specialist = None
    if plant.is_default_transition and plant.grades is not None:
        grade_rollouts, specialist = _select_grade_rollouts(store, plant, warnings)
    return ReportInputs(
        plant=plant,
        rollouts=tuple(rollouts),
        dataset=dataset,
        models=models,
        selection="explicit" if rollout_refs else "newest per strategy",
        warnings=tuple(warnings),
        stress=_select_stress(store, spec) if plant.is_default_transition else (),
        scaling=newest_scaling(store, plant) if plant.is_default_transition else None,
        grade_rollouts=grade_rollouts,
        grade_specialist=specialist,
    )


def _models_dataset(artifact: Artifact) -> str | None:
    """The id of the dataset a rollout's models (or, for the PI and the oracle, its
    comparison) come from; None when it names none."""
    ids = _lineage_ids(artifact, "dataset")
    return ids[0] if ids else None


def _episodes_key(artifact: Artifact) -> tuple[Any, ...]:
    """What makes two rollouts of several changes run the same episodes."""
    config = artifact.config
    return (tuple(config.get("transitions") or ()), config.get("seed"), config.get("n_steps"))


def _select_grade_rollouts(
    store: ArtifactStore, plant: PlantDefinition, warnings: list[str]
) -> tuple[tuple[Artifact, ...], Artifact | None]:
    """The rollouts of several grade changes the report shows (module docstring), HOFLON's
    first, and the specialist; ((), None) without a HOFLON one. Verified."""
    # episodes of the validation streams (control --validation) are for choosing settings
    evaluated = [
        artifact
        for artifact in store.list(kind="rollout", plant=plant.id)
        if artifact.config.get("purpose", "evaluation") == "evaluation"
    ]
    mixed: dict[str, list[Artifact]] = {}
    for artifact in evaluated:
        if "transitions" in artifact.config:
            mixed.setdefault(rollout_strategy(artifact), []).append(artifact)
    if not mixed:
        return (), None
    if "hoflon" not in mixed:
        warnings.append(
            f"the store has rollouts of every grade change ({', '.join(sorted(mixed))}) but "
            "none of HOFLON, so the report has no grade-change section — run: hoflon control "
            f"--plant {plant.short} --transitions all --policy hoflon"
        )
        return (), None
    reference = max(mixed["hoflon"], key=lambda a: a.version)
    chosen = [reference]
    for strategy in GRADE_STRATEGIES[1:]:
        candidates = mixed.get(strategy, [])
        same = [a for a in candidates if _episodes_key(a) == _episodes_key(reference)]
        if candidates:
            chosen.append(max(same or candidates, key=lambda a: a.version))
    dataset = _models_dataset(reference)
    for artifact in chosen[1:]:
        config, ours = artifact.config, reference.config
        differences = []
        if config.get("transitions") != ours.get("transitions"):
            differences.append("other grade changes")
        for key, what in (("seed", "seed"), ("n_steps", "steps")):
            if config.get(key) != ours.get(key):
                differences.append(f"{what} {config.get(key)} (HOFLON {ours.get(key)})")
        if _models_dataset(artifact) != dataset:
            differences.append(f"dataset {_models_dataset(artifact)} (HOFLON {dataset})")
        if differences:
            warnings.append(
                f"every grade change: {artifact.id} ({rollout_strategy(artifact)}) is not on "
                f"HOFLON's episodes ({reference.id}): {', '.join(differences)}"
            )
    specialist = None
    default = plant.grades.default.label if plant.grades is not None else None
    for artifact in sorted(evaluated, key=lambda a: -a.version):
        if (
            rollout_strategy(artifact) == "hoflon"
            and rollout_transition(artifact, plant) == default
            and _models_dataset(artifact) not in (None, dataset)
        ):
            specialist = store.resolve(artifact.id, kind="rollout")
            break
    resolved = tuple(store.resolve(a.id, kind="rollout") for a in chosen)
    return resolved, specialist


def _other_change(plant: PlantDefinition) -> str | None:
    """The label of the plant's grade change if it is not the default one, else None."""
    return plant.transition_record().get("transition")


def _historical_dataset(
    store: ArtifactStore, plant: PlantDefinition, chosen: Artifact, warnings: list[str]
) -> Artifact:
    """The rollouts' dataset if it has runs of the plant's grade change, else the newest that
    does (with a warning); HoflonError if none does."""
    wanted = plant.transition_label
    if plant.grades is None or wanted in dataset_transitions(chosen, plant):
        return chosen
    for artifact in sorted(store.list(kind="dataset", plant=plant.id), key=lambda a: -a.version):
        if wanted in dataset_transitions(artifact, plant):
            warnings.append(
                f"{chosen.id} has no runs of {wanted}; Historical uses those of {artifact.id}"
            )
            return store.resolve(artifact.id, kind="dataset")
    raise HoflonError(
        f"no dataset of {plant.short} has runs of {wanted} to compare with — run: hoflon "
        f"generate-data --plant {plant.short} --transition {wanted}"
    )


def _select_stress(store: ArtifactStore, spec: PlantSpec) -> tuple[Artifact, ...]:
    """The newest stress artifact of each level (verified)."""
    newest: dict[str, Artifact] = {}
    for artifact in store.list(kind="stress", plant=spec.id):
        level = str(artifact.extra.get("level", ""))
        if level not in newest or artifact.version > newest[level].version:
            newest[level] = artifact
    return tuple(store.resolve(a.id, kind="stress") for a in newest.values())


def load_stress(
    artifacts: Sequence[Artifact],
) -> list[tuple[Artifact, dict[str, Any], pd.DataFrame]]:
    """Each stress artifact with its ``summary.json`` and ``episodes.parquet``.

    Raises:
        ArtifactError: an unreadable payload.
    """
    out = []
    for artifact in artifacts:
        try:
            summary = json.loads(artifact.file("summary.json").read_text(encoding="utf-8"))
        except (OSError, ValueError) as err:
            raise ArtifactError(f"cannot read summary.json of {artifact.id} ({err})") from None
        out.append((artifact, summary, _read_parquet(artifact, "episodes.parquet")))
    return out


def _read_parquet(artifact: Artifact, name: str) -> pd.DataFrame:
    try:
        return pd.read_parquet(artifact.file(name))
    except ArtifactError:
        raise
    except (OSError, ValueError) as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise ArtifactError(f"cannot read {name} of {artifact.id} ({first})") from None


def load_rollout(artifact: Artifact, spec: PlantSpec, label: str | None = None) -> RolloutData:
    """Read a rollout's ``episodes.parquet`` and ``steps.parquet`` (whichever it has).

    Raises:
        ArtifactError: unreadable payload, or neither file holds what the table needs.
    """
    files = artifact.files
    episodes = _read_parquet(artifact, EPISODES_FILE) if EPISODES_FILE in files else None
    steps = _read_parquet(artifact, STEPS_FILE) if STEPS_FILE in files else None
    return rollout_data(artifact, spec, episodes, steps, label)


def load_grade_rollouts(
    inputs: ReportInputs,
) -> tuple[list[GradeRollout], GradeRollout | None]:
    """The grade-change section's rollouts and specialist with their ``episodes.parquet``.

    Raises:
        ArtifactError: an unreadable payload.
    """

    def load(artifact: Any) -> GradeRollout:  # a store Artifact (ReportInputs types less)
        return GradeRollout(
            artifact=artifact,
            strategy=rollout_strategy(artifact),
            episodes=_read_parquet(artifact, EPISODES_FILE),
            dataset=_models_dataset(artifact),
        )

    specialist = inputs.grade_specialist
    return (
        [load(artifact) for artifact in inputs.grade_rollouts],
        load(specialist) if specialist is not None else None,
    )


def _model_figures(inputs: ReportInputs) -> dict[str, tuple[str, Path]]:
    """The first diagnostic figure each model kind's artifacts carry."""
    found: dict[str, tuple[str, Path]] = {}
    for kind, name in MODEL_FIGURES.items():
        for model in inputs.models.get(kind, ()):
            if name in model.files:
                found[kind] = (model.id, model.file(name))
                break
    return found


def report(
    store: ArtifactStore,
    plant: PlantDefinition,
    rollout_refs: Sequence[str] = (),
    transition: str | None = None,
) -> Report:
    """Gather, summarize, draw and commit a report artifact of ``plant``.

    The artifact holds ``report.md``, ``report.html`` (self-contained), the PNG figures and
    ``summary.json``; its parents are every artifact the report read. ``transition``: the grade
    change the report is on (module docstring).

    Raises:
        HoflonError: nothing to report; StoreError/ArtifactError/DatasetError for bad inputs.
    """
    from hoflon_cli.data.io import DATASET_FILE, read_dataset
    from hoflon_cli.report.build import report_metrics, write_report

    plant = plant.for_transition(transition)
    spec = plant.spec
    inputs = gather_inputs(store, plant, rollout_refs)
    commit = Commit(store, "report", spec.id)
    historical, _ = read_dataset(inputs.dataset.file(DATASET_FILE), spec, grades=plant.grades)
    historical = transition_runs(historical, plant)
    labels = rollout_labels(list(inputs.rollouts))
    rollouts = [
        load_rollout(artifact, spec, label)
        for artifact, label in zip(inputs.rollouts, labels, strict=True)
    ]
    config = {
        "plant": spec.id,
        "selection": inputs.selection,
        "rollouts": [r.artifact.id for r in rollouts],
        "dataset": inputs.dataset.id,
        **plant.transition_record(),
    }
    written: dict[str, Any] = {}

    stress = load_stress(inputs.stress)
    scaling = (inputs.scaling, load_scaling(inputs.scaling)) if inputs.scaling else None
    grade_rollouts, specialist = load_grade_rollouts(inputs)

    def fill(writer: Any) -> None:
        summary = write_report(
            writer.path, inputs, historical, rollouts, _model_figures(inputs), stress, scaling,
            grade_rollouts, specialist,
        )  # fmt: skip
        writer.metrics.update(report_metrics(summary))
        figures = [f["file"] for f in summary["figures"]]
        for section in ("scaling", "grades"):  # drawn in their own sections, not at the end
            if summary.get(section):
                figures.append(summary[section]["figure"]["file"])
        writer.extra.update({"figures": figures})
        written["summary"] = summary

    parents = [artifact.id for artifact in inputs.artifacts]
    artifact = commit.write(fill, config=config, seed=None, parents=parents)
    return Report(artifact=artifact, summary=written["summary"])
