"""Reading, writing and validating datasets (Parquet, one row per step).

A dataset file carries its own description in the Parquet key-value metadata under the key
``hoflon`` (JSON: plant spec, behaviour policy, per-run gains and seeds, root seed, schema
version, package version). Reading validates the frame against the plant's signal spec, so a
violation becomes one line naming the column or run, never a traceback further down.

A dataset of a plant with grades may carry one text column after the plant's columns,
``transition``, naming each run's grade change (``"C-F"``; constant within a run). A dataset
without it holds the plant's default change (the paper machine's A -> D): every dataset written
before grade changes existed. Reading checks the column against the plant's grade table: a plant
without grades has no such column, and every value is one of the table's FROM-TO changes. A file
whose metadata holds some changes out (``transitions.held_out``, a mixed dataset) and that
still has runs of one of them is refused, not filtered: a held-out change is there to be unseen
by training, and a file contradicting its own record was edited or mislabelled
(docs/method.md §4.1).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from hoflon_cli.errors import DatasetError

if TYPE_CHECKING:
    from collections.abc import Collection

    from hoflon_cli.plants.base import PlantSpec
    from hoflon_cli.plants.grades import GradeTable

__all__ = [
    "DATASET_SCHEMA_VERSION",
    "PLAIN_SCHEMA_VERSION",
    "TRANSITION_COLUMN",
    "schema_version",
    "run_transitions",
    "DATASET_FILE",
    "METADATA_KEY",
    "write_dataset",
    "read_dataset",
    "validate_dataset",
    "check_held_out",
]

DATASET_SCHEMA_VERSION = 2
"""Newest dataset layout this hoflon reads: 1, the plant's columns; 2, also ``transition``."""
PLAIN_SCHEMA_VERSION = 1
"""The layout of a dataset of the plant's columns only (every dataset before grade changes)."""
TRANSITION_COLUMN = "transition"
"""The optional per-run column naming a run's grade change (module docstring)."""
DATASET_FILE = "data.parquet"
METADATA_KEY = b"hoflon"
_INDEX_COLUMNS = ("run_id", "step")


def schema_version(frame: pd.DataFrame) -> int:
    """The layout a frame is written in: 2 with a ``transition`` column, else 1."""
    return DATASET_SCHEMA_VERSION if TRANSITION_COLUMN in frame.columns else PLAIN_SCHEMA_VERSION


def run_transitions(frame: pd.DataFrame, default: str | None) -> pd.Series:
    """Each run's grade change, indexed by ``run_id`` (``default`` where the column is absent)."""
    runs = frame.groupby("run_id", sort=True)
    if TRANSITION_COLUMN in frame.columns:
        return runs[TRANSITION_COLUMN].first()
    return pd.Series(default, index=pd.Index(sorted(runs.groups), name="run_id"), dtype=object)


def write_dataset(frame: pd.DataFrame, metadata: dict[str, Any], path: Path) -> None:
    """Write ``frame`` to ``path`` as Parquet with ``metadata`` embedded (deterministic bytes).

    The file is written next to ``path`` under a temporary name and renamed into place, so a
    write that fails half-way (a full disk) or is killed never leaves a truncated file at
    ``path`` nor destroys the file that was there.

    Args:
        frame: The dataset, in final column order.
        metadata: JSON-able description stored under the ``hoflon`` key.
        path: Destination file.

    Raises:
        OSError: the file system refused the write (naming ``path``).
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = Path(path)
    table = pa.Table.from_pandas(frame, preserve_index=False)
    merged = dict(table.schema.metadata or {})
    merged[METADATA_KEY] = json.dumps(metadata, sort_keys=True).encode()
    table = table.replace_schema_metadata(merged)
    temp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        pq.write_table(table, temp, compression="zstd")
        os.replace(temp, path)
    except OSError as err:
        text = err.strerror or str(err).strip() or type(err).__name__
        raise OSError(err.errno, f"cannot write {path} ({text.splitlines()[0]})") from None
    finally:
        temp.unlink(missing_ok=True)


def read_dataset(
    path: Path | str, spec: PlantSpec | None = None, *, grades: GradeTable | None = None
) -> tuple[pd.DataFrame, dict]:
    """Read and (when ``spec`` is given) validate a dataset file.

    ``grades``: the plant's grade table, which a ``transition`` column is checked against (None:
    the plant has no grades, and a ``transition`` column is refused).

    Raises:
        DatasetError: unreadable/truncated file, another plant's data, a validation failure, or
            runs of a change its metadata holds out.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = Path(path)
    if not path.exists():
        raise DatasetError(f"dataset file {path} does not exist")
    if path.is_dir():
        raise DatasetError(f"dataset path {path} is a directory, not a Parquet file")
    try:
        table = pq.read_table(path)
    except (pa.ArrowException, OSError, ValueError) as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise DatasetError(f"cannot read {path} as Parquet ({first})") from None
    raw_meta = (table.schema.metadata or {}).get(METADATA_KEY)
    metadata: dict[str, Any] = {}
    if raw_meta is not None:
        try:
            metadata = json.loads(raw_meta)
        except ValueError:
            raise DatasetError(f"{path}: the embedded hoflon metadata is not valid JSON") from None
        if not isinstance(metadata, dict):
            raise DatasetError(f"{path}: the embedded hoflon metadata is not a JSON object")
    frame = table.to_pandas()
    if spec is not None:
        _check_metadata(metadata, spec, str(path))
        frame = validate_dataset(frame, spec, source=str(path), grades=grades)
        record = metadata.get("transitions")
        if isinstance(record, dict):
            check_held_out(frame, record.get("held_out") or (), str(path))
    return frame, metadata


def check_held_out(frame: pd.DataFrame, held_out: Collection[str], source: str) -> None:
    """Refuse a frame with a run of a held-out change (module docstring).

    Raises:
        DatasetError: naming the first such run and its change.
    """
    if not held_out or TRANSITION_COLUMN not in frame.columns:
        return
    labels = run_transitions(frame, None)
    bad = labels[labels.isin(list(held_out))]
    if len(bad):
        raise DatasetError(
            f"{source}: run {int(bad.index[0])} is of {bad.iloc[0]}, which the dataset holds "
            f"out ({', '.join(held_out)}): a held-out change must not reach training"
        )


def _check_metadata(metadata: dict[str, Any], spec: PlantSpec, source: str) -> None:
    plant = metadata.get("plant")
    if isinstance(plant, dict):
        plant = plant.get("id")
    if plant is not None and plant != spec.id:
        raise DatasetError(f"{source} holds data of plant {plant!r}, not {spec.id!r}")
    version = metadata.get("schema_version")
    if isinstance(version, int) and version > DATASET_SCHEMA_VERSION:
        raise DatasetError(
            f"{source} has dataset schema version {version}; this hoflon reads up to "
            f"{DATASET_SCHEMA_VERSION} (upgrade hoflon)"
        )


def _names(names: list[str] | tuple[str, ...], limit: int = 6) -> str:
    shown = ", ".join(repr(n) for n in list(names)[:limit])
    return shown + (f" and {len(names) - limit} more" if len(names) > limit else "")


def validate_dataset(
    frame: pd.DataFrame,
    spec: PlantSpec,
    *,
    source: str = "dataset",
    grades: GradeTable | None = None,
) -> pd.DataFrame:
    """Check a frame against the plant's column spec and return it in canonical form.

    Canonical form: exactly ``spec.columns`` in order, int64 ``run_id``/``step``, float64
    signals, rows sorted by run then step (the check refuses unsorted input rather than
    silently reordering it, since that usually means two logs were concatenated wrongly); then
    the ``transition`` column if the frame has one, each value a FROM-TO change of ``grades``
    (None: the plant has no grades, and the column is refused).

    Raises:
        DatasetError: naming the first problem found (column, run, step).
    """
    expected = list(spec.columns)
    if len(frame) == 0:
        raise DatasetError(f"{source} has no rows")
    missing = [c for c in expected if c not in frame.columns]
    if missing:
        raise DatasetError(
            f"{source} is missing column(s) {_names(missing)} required for {spec.id}"
        )
    labelled = TRANSITION_COLUMN in frame.columns and TRANSITION_COLUMN not in expected
    extra = [str(c) for c in frame.columns if c not in expected and c != TRANSITION_COLUMN]
    if extra:
        raise DatasetError(
            f"{source} has unexpected column(s) {_names(extra)} (columns for {spec.id}: "
            f"{', '.join(expected)})"
        )
    out: dict[str, np.ndarray] = {}
    for name in expected:
        column = frame[name]
        if name in _INDEX_COLUMNS:
            if not pd.api.types.is_integer_dtype(column.dtype) or pd.api.types.is_bool_dtype(
                column.dtype
            ):
                raise DatasetError(f"{source}: column {name!r} must be integer, not {column.dtype}")
            out[name] = column.to_numpy(dtype=np.int64)
            continue
        if pd.api.types.is_bool_dtype(column.dtype) or not pd.api.types.is_numeric_dtype(
            column.dtype
        ):
            raise DatasetError(f"{source}: column {name!r} must be numeric, not {column.dtype}")
        values = column.to_numpy(dtype=np.float64)
        bad = ~np.isfinite(values)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise DatasetError(
                f"{source}: column {name!r} has {int(bad.sum())} non-finite value(s) "
                f"(first at run {frame['run_id'].iloc[i]}, step {frame['step'].iloc[i]})"
            )
        out[name] = values
    _check_contiguity(out["run_id"], out["step"], source)
    if labelled:
        column = frame[TRANSITION_COLUMN]
        out[TRANSITION_COLUMN] = _check_transitions(column, out["run_id"], spec, grades, source)
        expected.append(TRANSITION_COLUMN)
    return pd.DataFrame(out, columns=expected)


def _check_transitions(
    column: pd.Series,
    run_id: np.ndarray,
    spec: PlantSpec,
    grades: GradeTable | None,
    source: str,
) -> np.ndarray:
    """The ``transition`` column as text: a change of the plant's grades, one value per run."""
    values = column.to_numpy(dtype=object)
    if grades is None:
        raise DatasetError(
            f"{source}: column 'transition' ({values[0]!r} at run {int(run_id[0])}) is for a "
            f"plant with grade changes; {spec.id} has none"
        )
    known = [t.label for t in grades.transitions()]
    unknown = np.flatnonzero(~pd.Series(values).isin(known).to_numpy())
    if len(unknown):
        i = int(unknown[0])
        raise DatasetError(
            f"{source}: column 'transition' must name a grade change FROM-TO of {spec.id}'s "
            f"grades ({', '.join(grades.names)}), got {values[i]!r} at run {int(run_id[i])}"
        )
    changes = np.flatnonzero((values[1:] != values[:-1]) & (run_id[1:] == run_id[:-1]))
    if len(changes):
        raise DatasetError(
            f"{source}: run {int(run_id[changes[0] + 1])} changes its 'transition' mid-run"
        )
    return values


def _check_contiguity(run_id: np.ndarray, step: np.ndarray, source: str) -> None:
    """Each run is one block of rows with steps 0, 1, 2, ... in order; runs never repeat."""
    starts = np.flatnonzero(np.r_[True, run_id[1:] != run_id[:-1]])
    block_runs = run_id[starts]
    if len(np.unique(block_runs)) != len(block_runs):
        seen: set[int] = set()
        for run in block_runs:
            if int(run) in seen:
                raise DatasetError(
                    f"{source}: run {int(run)} appears in more than one block of rows "
                    "(duplicated or interleaved runs)"
                )
            seen.add(int(run))
    ends = np.r_[starts[1:], len(run_id)]
    for start, end in zip(starts, ends, strict=True):
        steps = step[start:end]
        expected = np.arange(end - start)
        if not np.array_equal(steps, expected):
            bad = int(np.flatnonzero(steps != expected)[0])
            run = int(run_id[start])
            if bad > 0 and steps[bad] == steps[bad - 1]:
                raise DatasetError(f"{source}: run {run} has step {int(steps[bad])} twice")
            if bad == 0:
                raise DatasetError(
                    f"{source}: run {run} starts at step {int(steps[0])}, expected 0"
                )
            raise DatasetError(
                f"{source}: run {run} is not contiguous (step {int(steps[bad])} follows "
                f"{int(steps[bad - 1])})"
            )
