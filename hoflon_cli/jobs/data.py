"""Jobs of the historical data: one simulated episode, a generated dataset, reading a dataset.

``simulate`` runs one episode and writes nothing to the store; ``generate`` simulates the
behaviour PI over many runs and commits a dataset artifact; ``load_dataset`` resolves a
``--dataset`` value (a store reference or a Parquet file) for the other jobs.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hoflon_cli.data.io import DATASET_FILE, read_dataset, write_dataset
from hoflon_cli.errors import HoflonError, PlantError, StoreError
from hoflon_cli.jobs.store import Commit, ProgressFactory, no_progress
from hoflon_cli.plants.base import PlantSpec
from hoflon_cli.plants.definition import PlantDefinition
from hoflon_cli.store import Artifact, ArtifactStore

__all__ = [
    "LoadedDataset",
    "SimulationResult",
    "GenerationResult",
    "simulate",
    "generate",
    "load_dataset",
    "dataset_metrics",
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
) -> SimulationResult:
    """One episode of ``plant`` under the behaviour PI or a constant action.

    Raises:
        HoflonError: Bad options (checked before simulating), outputs that cannot be written.
    """
    from hoflon_cli.data.generate import simulate_episode
    from hoflon_cli.evaluate.metrics import episode_metrics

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
        "steps": int(len(frame)),
        "cumulative_reward": float(metrics["cumulative_reward"]),
        "rmse": {name: float(metrics[f"rmse_{name}"]) for name in spec.errors},
        "final": {
            s.name: {"value": float(s.to_physical(last[s.name])), "unit": s.unit}
            for s in spec.observations
        },
    }
    if out is not None:
        write_dataset(frame, {"plant": spec.id, "policy": policy, "seed": seed}, out)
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


def generate(
    store: ArtifactStore,
    plant: PlantDefinition,
    *,
    runs: int = 100,
    seed: int = 0,
    jobs: int = 1,
    backend: str = "local",
    scheduler: str | None = None,
    tag: str | None = None,
    progress: ProgressFactory = no_progress,
) -> GenerationResult:
    """Simulate ``runs`` behaviour-PI runs and commit them as a dataset artifact.

    Raises:
        HoflonError: Bad counts or backend, a plant without a simulator, a store that cannot
            take the artifact (all before the simulation).
    """
    from hoflon_cli.data.generate import generate_dataset
    from hoflon_cli.parallel import check_backend

    spec = plant.spec
    if runs < 1:
        raise HoflonError(f"--runs must be at least 1, got {runs}")
    if jobs < 1:
        raise HoflonError(f"--jobs must be at least 1, got {jobs}")
    check_backend(backend, scheduler)
    if not plant.has_simulator:
        plant.make_simulator()  # the one-line "known through its logs only" error
    commit = Commit(store, "dataset", spec.id, tag)
    with progress(f"{spec.short}: generating", runs) as advance:
        generated = generate_dataset(
            plant, runs, seed, jobs=jobs, progress=advance, backend=backend, scheduler=scheduler
        )
    metrics, summary = dataset_metrics(generated.frame, spec)
    config = {
        "plant": spec.id,
        "n_runs": runs,
        "seed": seed,
        "policy": generated.metadata.get("policy"),
    }

    def fill(writer: Any) -> None:
        write_dataset(generated.frame, generated.metadata, writer.path / DATASET_FILE)
        writer.metrics.update(metrics)
        writer.extra["plant_spec"] = spec.to_dict()

    artifact = commit.write(fill, config=config, seed=seed, parents=[])
    return GenerationResult(artifact, metrics, summary)


def load_dataset(store: ArtifactStore, ref: str, spec: PlantSpec) -> LoadedDataset:
    """Resolve ``--dataset``: a store reference (latest, vN, tag, id) or a ``.parquet`` path.

    Raises:
        DatasetError: for a bad file; StoreError/ArtifactError for a bad reference.
    """
    candidate = Path(ref)
    if ref.endswith(".parquet") or (candidate.exists() and candidate.is_file()):
        frame, metadata = read_dataset(candidate, spec)
        return LoadedDataset(frame, metadata, None, str(candidate))
    if ref == "latest" and store.latest("dataset", spec.id, verify=False) is None:
        raise StoreError(
            f"no dataset for {spec.id} in {store.root} yet; run: hoflon generate-data "
            f"--plant {spec.short} --runs 100"
        )
    artifact = store.resolve(ref, kind="dataset", plant=spec.id)
    frame, metadata = read_dataset(artifact.file(DATASET_FILE), spec)
    return LoadedDataset(frame, metadata, artifact, artifact.id)
