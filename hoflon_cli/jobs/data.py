"""Jobs of the historical data: one simulated episode, a generated dataset, reading a dataset.

``simulate`` runs one episode and writes nothing to the store; ``generate`` simulates the
behaviour PI over many runs — of one grade change, or of several in one mixed dataset — and
commits a dataset artifact; ``load_dataset`` resolves a ``--dataset`` value (a store reference
or a Parquet file) for the other jobs.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hoflon_cli.data.io import DATASET_FILE, check_held_out, read_dataset, write_dataset
from hoflon_cli.errors import HoflonError, PlantError, StoreError
from hoflon_cli.jobs.store import Commit, ProgressFactory, no_progress
from hoflon_cli.plants.base import PlantSpec
from hoflon_cli.plants.definition import PlantDefinition
from hoflon_cli.plants.registry import REGISTRY
from hoflon_cli.store import Artifact, ArtifactStore

if TYPE_CHECKING:  # pragma: no cover
    from hoflon_cli.data.generate import MixedRuns
    from hoflon_cli.plants.grades import GradeTable

__all__ = [
    "LoadedDataset",
    "SimulationResult",
    "GenerationResult",
    "mixed_runs",
    "simulate",
    "generate",
    "load_dataset",
    "dataset_metrics",
    "dataset_transitions",
    "transition_runs",
    "historical_metrics",
    "with_targets",
    "relative_to_targets",
    "runs_by_target",
    "PLOT_SUFFIXES",
]

PLOT_SUFFIXES = (".png", ".pdf")
"""File types ``simulate --plot`` writes."""


@dataclass(frozen=True)
class LoadedDataset:
    """A validated dataset and where it came from.

    Attributes:
        frame: One row per step, columns exactly the plant's ``spec.columns``.
        metadata: The file's ``hoflon`` metadata (empty for foreign files without it).
        artifact: The store artifact it was read from, or None for a plain file.
        source: A human-readable description of the source (artifact id or file path).
    """

    frame: Any
    metadata: dict[str, Any]
    artifact: Artifact | None
    source: str


@dataclass(frozen=True)
class SimulationResult:
    """One simulated episode: its summary (JSON-able) and the frame."""

    summary: dict[str, Any]
    """plant, policy, seed, steps, cumulative_reward, rmse, final (physical units), out, plot."""
    frame: Any = field(repr=False)
    """The episode in dataset columns."""


@dataclass(frozen=True)
class GenerationResult:
    """A committed dataset artifact and its metrics."""

    artifact: Artifact
    metrics: dict[str, Any]
    summary: dict[str, Any]
    """``summarize`` of the runs (metric summaries and the best run)."""


def parse_action(text: str, spec: PlantSpec) -> list[float]:
    """A comma-separated scaled action, checked against the action bounds."""
    try:
        values = [float(v) for v in text.split(",") if v.strip() != ""]
    except ValueError:
        raise PlantError(f"--action must be comma-separated numbers, got {text!r}") from None
    names = [s.name for s in spec.actions]
    if len(values) != len(names):
        raise PlantError(
            f"--action needs {len(names)} values ({', '.join(names)}) for {spec.id}, "
            f"got {len(values)}"
        )
    for value, signal in zip(values, spec.actions, strict=True):
        assert signal.low is not None and signal.high is not None  # every action is bounded
        if not (signal.low <= value <= signal.high):
            raise PlantError(
                f"--action {signal.name}={value:g} is outside its bounds "
                f"[{signal.low:g}, {signal.high:g}] (scaled units)"
            )
    return values


def check_output(path: Path, option: str, suffixes: tuple[str, ...] | None = None) -> None:
    """Refuse an output path that cannot be written, before any work is done."""
    if path.is_dir():
        raise HoflonError(f"{option} {path} is a directory; give a file name")
    if not path.parent.is_dir():
        raise HoflonError(f"{option} {path}: the directory {path.parent} does not exist")
    if suffixes is not None and path.suffix.lower() not in suffixes:
        raise HoflonError(
            f"{option} {path}: unsupported file type '{path.suffix or '(none)'}' "
            f"(use {' or '.join(suffixes)})"
        )


def simulate(
    plant: PlantDefinition,
    *,
    policy: str = "pi",
    seed: int = 0,
    steps: int | None = None,
    action: str | None = None,
    out: Path | None = None,
    plot: Path | None = None,
    transition: str | None = None,
) -> SimulationResult:
    """One episode of ``plant`` (on the grade change ``transition``, e.g. ``"C-F"``) under the
    behaviour PI or a constant action.

    Raises:
        HoflonError: Bad options (checked before simulating), outputs that cannot be written.
    """
    from hoflon_cli.data.generate import simulate_episode
    from hoflon_cli.evaluate.metrics import episode_metrics

    plant = plant.for_transition(transition)
    spec = plant.spec
    if policy not in ("pi", "constant"):
        raise HoflonError(f"unknown --policy {policy!r} (choose pi or constant)")
    if steps is not None and steps < 1:
        raise HoflonError(f"--steps must be at least 1, got {steps}")
    if action is not None and policy != "constant":
        raise HoflonError("--action goes with --policy constant")
    constant = parse_action(action, spec) if action is not None else None
    if policy == "constant" and constant is None:
        names = ",".join(s.name for s in spec.actions)
        raise HoflonError(f"--policy constant needs --action ({names}, scaled units)")
    if out is not None:
        check_output(out, "--out")
    if plot is not None:
        check_output(plot, "--plot", PLOT_SUFFIXES)
    frame = simulate_episode(plant, policy=policy, seed=seed, n_steps=steps, action=constant)
    metrics = episode_metrics(frame, spec).iloc[0]
    last = frame.iloc[-1]
    summary: dict[str, Any] = {
        "plant": spec.id,
        "policy": policy,
        "seed": seed,
        **plant.transition_record(),
        "steps": int(len(frame)),
        "cumulative_reward": float(metrics["cumulative_reward"]),
        "rmse": {name: float(metrics[f"rmse_{name}"]) for name in spec.errors},
        "final": {
            s.name: {"value": float(s.to_physical(last[s.name])), "unit": s.unit}
            for s in spec.observations
        },
    }
    if out is not None:
        metadata = {"plant": spec.id, "policy": policy, "seed": seed, **plant.transition_record()}
        write_dataset(frame, metadata, out)
        summary["out"] = str(out)
    if plot is not None:
        from hoflon_cli.report.figures import save_figure, trajectory_figure

        title = f"{spec.title}: {policy}, seed {seed}"
        save_figure(trajectory_figure(spec, [(policy, frame)], title=title), plot)
        summary["plot"] = str(plot)
    return SimulationResult(summary, frame)


def dataset_metrics(frame: Any, spec: PlantSpec) -> tuple[dict[str, Any], dict[str, Any]]:
    """(metrics for a dataset manifest, the runs' ``summarize``) of a dataset frame."""
    from hoflon_cli.evaluate.metrics import episode_metrics, summarize

    summary = summarize(episode_metrics(frame, spec), spec)
    metrics = {
        "rows": int(len(frame)),
        "n_runs": int(frame["run_id"].nunique()),
        **{k: v.to_dict() for k, v in summary["metrics"].items()},
        "best": summary["best"],
    }
    return metrics, summary


def mixed_runs(
    plant: PlantDefinition,
    transitions: str,
    runs_per_transition: int | None,
    hold_out: int | None,
    seed: int,
) -> MixedRuns:
    """Parse the options of a mixed dataset; :func:`~hoflon_cli.data.generate.plan_mixed`
    checks the counts and draws the held-out transitions (once).

    Raises:
        HoflonError: A plant without grades, a bad list, a missing or bad count, a hold-out
            that leaves nothing to generate.
    """
    from hoflon_cli.data.generate import plan_mixed

    if plant.grades is None:
        raise PlantError(
            f"plant {plant.short} has no grades: --transitions is for a plant with grade "
            "changes (paper)"
        )
    listed = plant.grades.parse_list(transitions)
    if runs_per_transition is None:
        raise HoflonError("--transitions needs --runs-per-transition N (the runs of each)")
    return plan_mixed(plant, listed, runs_per_transition, seed, n_held_out=hold_out or 0)


def _generation_plan(
    plant: PlantDefinition,
    runs: int | None,
    transition: str | None,
    transitions: str | None,
    runs_per_transition: int | None,
    hold_out: int | None,
    seed: int,
) -> tuple[PlantDefinition, int, MixedRuns | None]:
    """(the task, the number of runs, the mixed runs or None), every option checked."""
    if transitions is None:
        for name, value in (
            ("--runs-per-transition", runs_per_transition),
            ("--hold-out", hold_out),
        ):
            if value is not None:
                raise HoflonError(f"{name} goes with --transitions")
        runs = 100 if runs is None else runs
        if runs < 1:
            raise HoflonError(f"--runs must be at least 1, got {runs}")
        return plant.for_transition(transition), runs, None
    if transition is not None:
        raise HoflonError("give --transition (one change) or --transitions (several), not both")
    if runs is not None:
        raise HoflonError("with --transitions, give --runs-per-transition N instead of --runs")
    mixed = mixed_runs(plant, transitions, runs_per_transition, hold_out, seed)
    return plant, mixed.n_runs, mixed


def dataset_transitions(artifact: Artifact, plant: PlantDefinition) -> tuple[str, ...]:
    """The grade changes a dataset artifact has runs of, from its manifest.

    A dataset generated without transitions (or imported) holds the plant's default change;
    a plant without grades has none.
    """
    config = artifact.config
    if "transitions" in config:
        held_out = set(config.get("held_out") or ())
        return tuple(t for t in config["transitions"] if t not in held_out)
    if "transition" in config:
        return (str(config["transition"]),)
    return () if plant.grades is None else (plant.grades.default.label,)


def transition_runs(frame: Any, plant: PlantDefinition) -> Any:
    """The rows of ``frame`` whose run is on the plant's grade change (all rows without grades)."""
    from hoflon_cli.data.io import run_transitions

    if plant.grades is None:
        return frame
    labels = run_transitions(frame, plant.grades.default.label)
    runs = labels.index[labels == plant.transition_label]
    return frame[frame["run_id"].isin(runs)].reset_index(drop=True)


def with_targets(frame: Any, plant: PlantDefinition) -> Any:
    """``frame`` with the set-point columns of a model conditioned on the target (method.md §5.5).

    Each row gets the scaled set-point of its run's grade change (``spec.setpoint_features``);
    a dataset without a ``transition`` column is the plant's default change throughout.

    Raises:
        HoflonError: The plant has no grade changes.
    """
    import numpy as np

    target = _row_targets(frame, plant, "target")
    assert plant.grades is not None  # _row_targets refused a plant without grades
    setpoints = plant.grades.setpoints
    rows = np.array([setpoints[grade] for grade in target], dtype=np.float64)
    out = frame.copy()
    for i, name in enumerate(plant.spec.setpoint_features):
        out[name] = rows[:, i]
    return out


def relative_to_targets(frame: Any, plant: PlantDefinition) -> Any:
    """``frame`` in coordinates relative to each run's target (``condition = "deviation"``,
    method.md §5.5): every action column minus the target grade's steady-state input.

    The errors are relative to the target already; the tracked outputs are left as they are
    (a model in these coordinates does not read them, ``PlantSpec.relative``).

    Raises:
        HoflonError: The plant has no grade changes.
    """
    import numpy as np

    target = _row_targets(frame, plant, "deviation")
    assert plant.grades is not None
    inputs = plant.grades.inputs
    offsets = np.array([inputs[grade] for grade in target], dtype=np.float64)
    out = frame.copy()
    for i, name in enumerate(plant.spec.action_names):
        out[name] = out[name].to_numpy(dtype=np.float64) - offsets[:, i]
    return out


def runs_by_target(frame: Any, plant: PlantDefinition) -> dict[str, Any]:
    """The rows of ``frame`` by the target grade of their run's change, in grade order.

    Raises:
        HoflonError: The plant has no grade changes.
    """
    target = _row_targets(frame, plant, "per-target")
    assert plant.grades is not None
    return {
        grade: frame[target == grade].reset_index(drop=True)
        for grade in plant.grades.names
        if (target == grade).any()
    }


def _row_targets(frame: Any, plant: PlantDefinition, condition: str) -> Any:
    """The target grade of every row's run (a Series aligned with ``frame``).

    Raises:
        HoflonError: The plant has no grade changes (``condition`` names what asked).
    """
    from hoflon_cli.data.io import run_transitions

    if plant.grades is None:
        raise HoflonError(
            f"condition = '{condition}' is for a plant with grade changes (paper); plant "
            f"{plant.short} has one set-point"
        )
    grades = plant.grades
    labels = run_transitions(frame, grades.default.label)
    target = {run: grades.parse(label).target for run, label in labels.items()}
    return frame["run_id"].map(target)


def historical_metrics(dataset: Artifact, plant: PlantDefinition) -> dict[str, Any]:
    """The metrics of a dataset's runs of the plant's grade change; {} when it has none.

    A dataset of one change (or a plant without grades): its manifest's metrics, as before
    grades existed.
    """
    held = dataset_transitions(dataset, plant)
    if plant.grades is None:
        return dict(dataset.metrics)
    if plant.transition_label not in held:
        return {}
    if len(held) == 1:
        return dict(dataset.metrics)
    frame, _ = read_dataset(dataset.file(DATASET_FILE), plant.spec, grades=plant.grades)
    return dataset_metrics(transition_runs(frame, plant), plant.spec)[0]


def generate(
    store: ArtifactStore,
    plant: PlantDefinition,
    *,
    runs: int | None = None,
    seed: int = 0,
    jobs: int = 1,
    backend: str = "local",
    scheduler: str | None = None,
    tag: str | None = None,
    progress: ProgressFactory = no_progress,
    transition: str | None = None,
    transitions: str | None = None,
    runs_per_transition: int | None = None,
    hold_out: int | None = None,
) -> GenerationResult:
    """Simulate behaviour-PI runs and commit them as a dataset artifact.

    ``runs`` runs (default 100) of the plant's task or of the grade change ``transition``; or,
    with ``transitions`` (``"all"`` or ``"A-D,C-F"``), ``runs_per_transition`` runs of each
    listed change but ``hold_out`` of them drawn by the seed (docs/method.md §4.1).

    Raises:
        HoflonError: Bad counts, transitions or backend, a plant without a simulator, a store
            that cannot take the artifact (all before the simulation).
    """
    from hoflon_cli.data.generate import generate_dataset, generate_mixed
    from hoflon_cli.parallel import check_backend

    task, n_runs, mixed = _generation_plan(
        plant, runs, transition, transitions, runs_per_transition, hold_out, seed
    )
    spec = task.spec
    if jobs < 1:
        raise HoflonError(f"--jobs must be at least 1, got {jobs}")
    check_backend(backend, scheduler)
    if not plant.has_simulator:
        plant.make_simulator()  # the one-line "known through its logs only" error
    commit = Commit(store, "dataset", spec.id, tag)
    with progress(f"{spec.short}: generating", n_runs) as advance:
        if mixed is None:
            generated = generate_dataset(
                task, n_runs, seed, jobs=jobs, progress=advance, backend=backend,
                scheduler=scheduler,
            )  # fmt: skip
        else:
            generated = generate_mixed(
                task, mixed, jobs=jobs, progress=advance, backend=backend, scheduler=scheduler
            )
    metrics, summary = dataset_metrics(generated.frame, spec)
    config: dict[str, Any] = {
        "plant": spec.id,
        "n_runs": n_runs,
        "seed": seed,
        "policy": generated.metadata.get("policy"),
    }
    if mixed is not None:
        config.update(
            transitions=[t.label for t in mixed.listed],
            held_out=[t.label for t in mixed.held_out],
            runs_per_transition=mixed.runs_per_transition,
        )
        metrics["transitions"] = [t.label for t in mixed.generated]
    else:  # a grade change other than the plant's default is named; the default is not
        config.update(task.transition_record())

    def fill(writer: Any) -> None:
        write_dataset(generated.frame, generated.metadata, writer.path / DATASET_FILE)
        writer.metrics.update(metrics)
        writer.extra["plant_spec"] = spec.to_dict()

    artifact = commit.write(fill, config=config, seed=seed, parents=[])
    return GenerationResult(artifact, metrics, summary)


def load_dataset(
    store: ArtifactStore, ref: str, plant: PlantSpec | PlantDefinition
) -> LoadedDataset:
    """Resolve ``--dataset``: a store reference (latest, vN, tag, id) or a ``.parquet`` path.

    ``plant``: the plant's definition, or its spec (a registered plant's grade table is then
    found by its id). A ``transition`` column is checked against the plant's grades, and a
    dataset with runs of a change it holds out (in its file's metadata or its manifest) is
    refused (docs/method.md §4.1).

    Raises:
        DatasetError: for a bad file; StoreError/ArtifactError for a bad reference.
    """
    spec = plant.spec if isinstance(plant, PlantDefinition) else plant
    grades = _grades_of(plant)
    candidate = Path(ref)
    if ref.endswith(".parquet") or (candidate.exists() and candidate.is_file()):
        frame, metadata = read_dataset(candidate, spec, grades=grades)
        return LoadedDataset(frame, metadata, None, str(candidate))
    if ref == "latest" and store.latest("dataset", spec.id, verify=False) is None:
        raise StoreError(
            f"no dataset for {spec.id} in {store.root} yet; run: hoflon generate-data "
            f"--plant {spec.short} --runs 100"
        )
    artifact = store.resolve(ref, kind="dataset", plant=spec.id)
    frame, metadata = read_dataset(artifact.file(DATASET_FILE), spec, grades=grades)
    check_held_out(frame, artifact.config.get("held_out") or (), artifact.id)
    return LoadedDataset(frame, metadata, artifact, artifact.id)


def _grades_of(plant: PlantSpec | PlantDefinition) -> GradeTable | None:
    """The plant's grade table: the definition's, or that of the plant registered by the id."""
    if isinstance(plant, PlantDefinition):
        return plant.grades
    found = REGISTRY.find(plant.id)
    return None if found is None or found.id != plant.id else found.grades
