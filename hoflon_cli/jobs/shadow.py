"""The shadow job: logged episodes replayed through the frozen critic + AAE, nothing sent.

At every logged step it computes what HOFLON would have done (the controller's own decision
function), compares it with what was done, and commits a ``shadow`` artifact: ``steps.parquet``,
``episodes.parquet``, ``summary.json`` and two figures of one replayed run.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hoflon_cli.errors import HoflonError
from hoflon_cli.jobs.data import load_dataset
from hoflon_cli.jobs.models import ModelChoice, load_critic_and_aae, resolve_models
from hoflon_cli.jobs.store import Commit, ProgressFactory, no_progress
from hoflon_cli.plants.definition import PlantDefinition
from hoflon_cli.store import Artifact, ArtifactStore

__all__ = ["ShadowJobResult", "shadow"]


@dataclass(frozen=True)
class ShadowJobResult:
    """A committed shadow artifact."""

    artifact: Artifact
    models: ModelChoice
    dataset: str
    """The replayed logs (artifact id or file)."""
    summary: dict[str, Any]
    figures: list[str]


def _figures(result: Any, plant: PlantDefinition, directory: Path, run: int | None) -> list[str]:
    from hoflon_cli.report.figures import save_figure, shadow_action_figure, shadow_score_figure

    spec, steps, summary = plant.spec, result.steps, result.summary
    run = int(steps["run_id"].iloc[0]) if run is None else int(run)
    save_figure(shadow_action_figure(steps, spec, run), directory / "shadow_actions.png", dpi=110)
    figure = shadow_score_figure(steps, spec, run, summary["threshold"], summary["phi_space"])
    save_figure(figure, directory / "shadow_scores.png", dpi=110)
    return ["shadow_actions.png", "shadow_scores.png"]


def shadow(
    store: ArtifactStore,
    plant: PlantDefinition,
    *,
    dataset: str = "latest",
    artifact: str = "latest",
    critic: str | None = None,
    aae: str | None = None,
    runs: str | None = None,
    percentile: float = 99.0,
    threshold: float | None = None,
    solver: str | None = None,
    config_path: Path | None = None,
    profile: str | None = None,
    plot_run: int | None = None,
    tag: str | None = None,
    progress: ProgressFactory = no_progress,
) -> ShadowJobResult:
    """Replay logged runs and commit what HOFLON would have done at every logged step.

    Raises:
        HoflonError: Bad options or runs, missing or mismatched models, a store that cannot
            take the artifact (all before the replay).
    """
    import numpy as np

    from hoflon_cli.config import config_to_dict
    from hoflon_cli.evaluate.shadow import ShadowConfig, parse_runs, shadow_replay
    from hoflon_cli.jobs.control import control_settings

    spec = plant.spec
    shadow_config = ShadowConfig(threshold_percentile=percentile, threshold=threshold)
    control = control_settings(
        plant, "hoflon", config_path=config_path, profile=profile, solver=solver
    )
    commit = Commit(store, "shadow", spec.id, tag)
    models = resolve_models(store, spec, "hoflon", artifact=artifact, critic=critic, aae=aae)
    data = load_dataset(store, dataset, spec)
    chosen = parse_runs(runs, [int(r) for r in np.unique(data.frame["run_id"].to_numpy())])
    if plot_run is not None and plot_run not in chosen:
        raise HoflonError(f"--plot-run {plot_run} is not among the replayed runs")
    q_model, manifold = load_critic_and_aae(plant, models, manifold_pass=control.manifold_pass)
    n_rows = int(data.frame["run_id"].isin(chosen).sum())
    with progress(f"{spec.short}: shadow replay", n_rows) as advance:
        result = shadow_replay(
            data.frame, plant, q_model, manifold, control, shadow_config, runs=chosen,
            progress=advance,
        )  # fmt: skip
    summary = result.summary
    parents = list(dict.fromkeys([models.critic.id, models.aae.id, models.dataset.id]))
    if data.artifact is not None and data.artifact.id not in parents:
        parents.insert(2, data.artifact.id)
    run_config = {
        "plant": spec.id,
        "dataset": data.source,
        "runs": chosen,
        "threshold_percentile": percentile,
        "threshold": threshold,
        "control": config_to_dict(control),
    }
    figures: list[str] = []

    def fill(writer: Any) -> None:
        result.steps.to_parquet(writer.path / "steps.parquet", index=False)
        result.episodes.to_parquet(writer.path / "episodes.parquet", index=False)
        (writer.path / "summary.json").write_text(
            json.dumps(summary, indent=2, allow_nan=False) + "\n", encoding="utf-8"
        )
        figures.extend(_figures(result, plant, writer.path, plot_run))
        writer.metrics.update(summary)
        writer.extra.update(
            {
                "artifacts": {**models.ids(), "replayed": data.source},
                "figures": figures,
                "profile": profile,
            }
        )

    art = commit.write(fill, config=run_config, seed=0, parents=parents)
    return ShadowJobResult(art, models, data.source, summary, figures)
