"""The import job: a plant's historian log (or the authors' log of a built-in plant) in, a
validated dataset artifact out.

The dataset's manifest keeps the plant description (``extra["plant_description"]``), so the
imported plant's name works as ``--plant`` for every offline command afterwards.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hoflon_cli.data.importer import ImportedLog, import_log
from hoflon_cli.jobs.data import dataset_metrics
from hoflon_cli.jobs.plants import resolve_description
from hoflon_cli.jobs.store import Commit
from hoflon_cli.plants.description import DESCRIPTION_KEY
from hoflon_cli.plants.registry import get_plant
from hoflon_cli.store import Artifact, ArtifactStore

__all__ = ["ImportResult", "import_data"]


@dataclass(frozen=True)
class ImportResult:
    """A committed dataset artifact made from a log."""

    artifact: Artifact
    imported: ImportedLog
    metrics: dict[str, Any]


def import_data(
    store: ArtifactStore,
    plant: str,
    input_path: Path,
    *,
    tag: str | None = None,
    layout: str | None = None,
    recompute: Sequence[str] = (),
) -> ImportResult:
    """Validate the log at ``input_path`` and commit it as a dataset of ``plant``.

    Args:
        store: The artifact store.
        plant: A plant description ``.toml``, an imported plant's name, or a built-in plant
            (the authors' layout or hoflon's own columns).
        input_path: The log (CSV or Parquet).
        tag: Also tag the new dataset.
        layout: Force a built-in plant's layout (default: recognised from the header).
        recompute: Derived columns to replace by their recomputation instead of checking.

    Raises:
        HoflonError: An unknown plant, a log that contradicts its description (one line naming
            the column and row), a store that cannot take the artifact.
    """
    from hoflon_cli.data.io import DATASET_FILE, write_dataset
    from hoflon_cli.store import check_tag_name

    if tag is not None:
        check_tag_name(tag)
    description = resolve_description(plant, store.root)
    source = get_plant(plant) if description is None else description
    imported = import_log(source, input_path, layout=layout, recompute=recompute)
    spec = imported.spec
    commit = Commit(store, "dataset", spec.id, tag)
    metrics, _ = dataset_metrics(imported.frame, spec)
    origin = imported.metadata["source"]
    config = {
        "plant": spec.id,
        "source": origin["file"],
        "layout": origin["layout"],
        "recompute": list(recompute),
    }

    def fill(writer: Any) -> None:
        write_dataset(imported.frame, imported.metadata, writer.path / DATASET_FILE)
        writer.metrics.update(metrics)
        writer.extra["plant_spec"] = spec.to_dict()
        writer.extra["source"] = origin
        writer.extra["episodes"] = imported.episodes
        writer.extra["recomputed"] = imported.metadata.get("recomputed", {})
        writer.extra["checked"] = imported.metadata.get("checked", [])
        if imported.description is not None:
            writer.extra[DESCRIPTION_KEY] = imported.description.to_dict()

    artifact = commit.write(fill, config=config, seed=0, parents=[])
    return ImportResult(artifact, imported, metrics)
