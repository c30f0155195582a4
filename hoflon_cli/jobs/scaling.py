"""The ``scaling`` artifact: how much logged data HOFLON needs, one plant's measured answer.

``benchmarks/bench_data_scaling.py`` runs the sweep (for every number N of logged runs: a
dataset, its critic, AAE and IQL, then HOFLON and IQL on the same evaluation episodes) with the
other jobs; :func:`record_scaling` commits one plant's results as a ``scaling`` artifact holding
``scaling.json`` (the format is in :mod:`hoflon_cli.report.scaling`) and its figure
``data_scaling.png``. ``hoflon report`` shows the newest one (:func:`newest_scaling`) in its
section "How much data is enough".
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from hoflon_cli.errors import ArtifactError, HoflonError
from hoflon_cli.jobs.store import Commit
from hoflon_cli.jsonable import to_jsonable
from hoflon_cli.plants.definition import PlantDefinition
from hoflon_cli.report.scaling import SCALING_FIGURE, SCALING_FILE, scaling_figure
from hoflon_cli.store import Artifact, ArtifactStore

__all__ = ["ScalingResult", "scaling_commit", "record_scaling", "newest_scaling", "load_scaling"]


@dataclass(frozen=True)
class ScalingResult:
    """A committed scaling artifact and the results it holds."""

    artifact: Artifact
    results: dict[str, Any]
    """The content of its ``scaling.json``."""


def scaling_commit(store: ArtifactStore, plant: PlantDefinition, tag: str | None = None) -> Commit:
    """The scaling artifact a sweep will write, checked before the sweep starts."""
    return Commit(store, "scaling", plant.spec.id, tag)


def record_scaling(
    commit: Commit,
    plant: PlantDefinition,
    results: dict[str, Any],
    *,
    parents: Sequence[str] = (),
    extra: dict[str, Any] | None = None,
) -> ScalingResult:
    """Commit one plant's sweep: ``scaling.json`` and ``data_scaling.png``.

    Args:
        commit: From :func:`scaling_commit` (checked before the sweep).
        plant: The plant the sweep ran on.
        results: The sweep's results (format in :mod:`hoflon_cli.report.scaling`).
        parents: The artifacts the sweep made, when they are in the same store.
        extra: Further manifest fields (e.g. where the sweep's artifacts were).

    Raises:
        HoflonError: results of another plant, or without points.
    """
    from hoflon_cli.report.figures import save_figure

    spec = plant.spec
    if results.get("plant") != spec.id:
        raise HoflonError(f"scaling results of {results.get('plant')!r}, not of {spec.id}")
    if not results.get("points"):
        raise HoflonError("scaling results without points: nothing to record")
    clean = to_jsonable(results, "scaling results")
    config = {key: clean.get(key) for key in ("plant", "runs", "seed", "episodes", "steps",
                                              "profile", "jobs")}  # fmt: skip

    def fill(writer: Any) -> None:
        (writer.path / SCALING_FILE).write_text(
            json.dumps(clean, indent=2, allow_nan=False) + "\n", encoding="utf-8"
        )
        save_figure(scaling_figure(clean), writer.path / SCALING_FIGURE)
        writer.metrics.update(
            {
                str(p["n_runs"]): {
                    "hoflon_median": (p.get("hoflon") or {}).get("median"),
                    "iql_median": (p.get("iql") or {}).get("median"),
                    "critic_r2_holdout_runs": (p.get("critic") or {}).get("r2_holdout_runs"),
                }
                for p in clean["points"]
            }
        )
        writer.extra.update({"figures": [SCALING_FIGURE], **(extra or {})})

    artifact = commit.write(fill, config=config, seed=clean.get("seed"), parents=list(parents))
    return ScalingResult(artifact, clean)


def newest_scaling(store: ArtifactStore, plant: PlantDefinition) -> Artifact | None:
    """The newest scaling artifact of the plant (verified), or None."""
    found = store.list(kind="scaling", plant=plant.spec.id)
    if not found:
        return None
    newest = max(found, key=lambda a: a.version)
    return store.resolve(newest.id, kind="scaling")


def load_scaling(artifact: Artifact) -> dict[str, Any]:
    """The ``scaling.json`` of a scaling artifact.

    Raises:
        ArtifactError: an unreadable file, or one without points.
    """
    try:
        results = json.loads(artifact.file(SCALING_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        raise ArtifactError(f"cannot read {SCALING_FILE} of {artifact.id} ({err})") from None
    if not isinstance(results, dict) or not isinstance(results.get("points"), list):
        raise ArtifactError(f"{SCALING_FILE} of {artifact.id} holds no points")
    return results
