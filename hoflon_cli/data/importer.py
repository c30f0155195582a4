"""Import a plant's historian log (CSV or Parquet) as a validated hoflon dataset.

Two layouts are read:

* **A plant description** (:mod:`hoflon_cli.plants.description`): the log holds the plant's
  tags in physical units. Import checks every declared column is there, that the units the log
  states agree with the description, that every value is a finite number inside its declared
  bounds, that episodes are contiguous blocks of rows, and (with a time column) that samples
  are ``dt_seconds`` apart. It then scales the signals, builds the error and integrator columns
  with the plant's loop features and computes (or reads) the reward.
* **The authors' CSV layout of a built-in plant** (its definition's ``authors_layout``; the poly
  file calls the monomer ``A``): already scaled, checked like any dataset file.

Units in a log. A CSV states a column's unit either in its header, ``TAG [unit]``, or in a
units row right under the header (a row in which no cell is a number). A Parquet file states it
in the column's field metadata (key ``unit``). A log that states no unit for a column is taken
to use the description's. Units are compared as written, ignoring spaces, ``^`` and ``*``, with
superscript digits read as digits (``kg/m^3`` = ``kg/m3`` = ``kg/m³``).

Rows in messages are data rows counted from 1 (the header and units row not counted); for a
CSV the file's line number follows in brackets. Every problem is one
:class:`~hoflon_cli.errors.DatasetError` line naming the column and row.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from hoflon_cli.errors import DatasetError

if TYPE_CHECKING:
    from hoflon_cli.plants.base import PlantSpec
    from hoflon_cli.plants.definition import PlantDefinition
    from hoflon_cli.plants.description import PlantDescription

__all__ = [
    "RawLog",
    "ImportedLog",
    "read_log",
    "normalize_unit",
    "import_log",
    "import_described",
    "import_authors",
]

_HEADER_UNIT = re.compile(r"^(.*?)\s*\[([^\[\]]*)\]\s*$")
_SUPERSCRIPTS = str.maketrans("⁰¹²³⁴⁵⁶⁷⁸⁹⁻", "0123456789-")
_MISSING = {"", "nan", "NaN", "NAN", "NA", "N/A", "n/a", "null", "NULL", "None", "#N/A"}
_TIME_UNITS = {"s": 1.0, "min": 60.0, "h": 3600.0}


@dataclass(frozen=True)
class RawLog:
    """A log as read from disk, before validation."""

    frame: pd.DataFrame
    """Every column as read (CSV: text)."""
    units: dict[str, str]
    """Unit stated by the log per column (only columns that state one)."""
    units_where: str
    """Where the units were stated ("header", "units row (line 2)", "field metadata")."""
    source: str
    """The file name, for messages."""
    line_offset: int | None
    """File line of data row 1 (CSV), or None (Parquet)."""
    sha256: str
    """Hash of the file's bytes."""

    def where(self, index: int) -> str:
        """``row N`` (and the file line) of 0-based data row ``index``."""
        row = f"row {index + 1}"
        return row if self.line_offset is None else f"{row} (line {index + self.line_offset})"


@dataclass(frozen=True)
class ImportedLog:
    """A validated log turned into a dataset."""

    frame: pd.DataFrame
    """The dataset, columns exactly ``spec.columns``."""
    spec: PlantSpec
    """The plant it belongs to."""
    metadata: dict[str, Any]
    """Embedded in ``data.parquet``."""
    description: PlantDescription | None = None
    """The plant description used (None for the authors' layouts)."""
    episodes: list[dict[str, Any]] = field(default_factory=list)
    """Per run: the log's episode name, first data row, number of steps."""
    units: dict[str, str] = field(default_factory=dict)
    """Units the log stated, per checked column."""


def normalize_unit(unit: str) -> str:
    """A unit as compared: no spaces, ``^`` or ``*``; superscript digits as digits."""
    return re.sub(r"[\s^*]", "", str(unit).translate(_SUPERSCRIPTS))


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        for chunk in iter(lambda: handle.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def read_log(path: str | Path) -> RawLog:
    """Read a CSV or Parquet log with the units it states (module docstring).

    Raises:
        DatasetError: A missing, unreadable or empty file.
    """
    path = Path(path)
    source = path.name
    if not path.is_file():
        raise DatasetError(f"log file {path} does not exist")
    if path.suffix.lower() in (".parquet", ".pq"):
        import pyarrow as pa
        import pyarrow.parquet as pq

        try:
            table = pq.read_table(path)
        except (pa.ArrowException, OSError, ValueError) as err:
            first = (str(err).strip().splitlines() or [type(err).__name__])[0]
            raise DatasetError(f"cannot read {source} as Parquet ({first})") from None
        units = {}
        for f in table.schema:
            meta = f.metadata or {}
            unit = meta.get(b"unit", meta.get(b"units"))
            if unit is not None:
                units[f.name] = unit.decode("utf-8", "replace")
        frame = table.to_pandas()
        where = "field metadata"
        line_offset = None
    else:
        try:
            with path.open(newline="", encoding="utf-8-sig") as handle:
                reader = csv.reader(handle)
                header = next(reader, None)
                second = next(reader, None)
        except UnicodeDecodeError:
            raise DatasetError(f"{source} is not UTF-8 text (expected a CSV file)") from None
        if not header:
            raise DatasetError(f"{source} is empty")
        names, units = [], {}
        for cell in header:
            match = _HEADER_UNIT.match(cell)
            name = (match.group(1) if match else cell).strip()
            names.append(name)
            if match:
                units[name] = match.group(2).strip()
        where = "header"
        cells = [c.strip() for c in second or []]
        units_row = any(cells) and not any(_is_number(c) for c in cells if c)
        if units_row and second is not None:
            where = "units row (line 2)"
            for name, cell in zip(names, second, strict=False):
                if cell.strip():
                    units[name] = cell.strip()
        if len(set(names)) != len(names):
            dup = next(n for n in names if names.count(n) > 1)
            raise DatasetError(f"{source}: column '{dup}' appears twice in the header")
        try:
            frame = pd.read_csv(
                path,
                header=None,
                names=names,
                skiprows=2 if units_row else 1,
                dtype=str,
                keep_default_na=False,
                encoding="utf-8-sig",
            )
        except (pd.errors.ParserError, ValueError) as err:
            first = (str(err).strip().splitlines() or [type(err).__name__])[0]
            raise DatasetError(f"cannot read {source} as CSV ({first})") from None
        line_offset = 3 if units_row else 2
    if len(frame) == 0:
        raise DatasetError(f"{source} has no data rows")
    return RawLog(frame, units, where, source, line_offset, _sha256(path))


# ------------------------------------------------------------------------------- checking


def _numbers(raw: RawLog, column: str, what: str) -> np.ndarray:
    """A column as float64; a missing, non-numeric or non-finite cell is a DatasetError."""
    values = raw.frame[column]
    if pd.api.types.is_bool_dtype(values.dtype):
        raise DatasetError(f"{raw.source}: column '{column}' ({what}) holds booleans, not numbers")
    if pd.api.types.is_numeric_dtype(values.dtype):
        numbers = values.to_numpy(dtype=np.float64)
        bad = ~np.isfinite(numbers)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise DatasetError(
                f"{raw.source}: column '{column}' ({what}), {raw.where(i)}: "
                f"missing or non-finite value ({numbers[i]})"
            )
        return numbers
    text = values.astype(str).str.strip()
    numbers = pd.to_numeric(text.where(~text.isin(_MISSING)), errors="coerce").to_numpy(
        dtype=np.float64
    )
    bad = ~np.isfinite(numbers)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        cell = text.iloc[i]
        problem = "missing value" if cell in _MISSING else f"{cell!r} is not a finite number"
        raise DatasetError(f"{raw.source}: column '{column}' ({what}), {raw.where(i)}: {problem}")
    return numbers


def _check_columns(raw: RawLog, needed: list[tuple[str, str]]) -> None:
    for column, what in needed:
        if column not in raw.frame.columns:
            shown = ", ".join(str(c) for c in list(raw.frame.columns)[:8])
            more = " ..." if len(raw.frame.columns) > 8 else ""
            raise DatasetError(
                f"{raw.source} has no column '{column}' ({what}); its columns: {shown}{more}"
            )


def _check_unit(raw: RawLog, column: str, expected: str, what: str) -> None:
    found = raw.units.get(column)
    if found is None or not expected:
        return
    if normalize_unit(found) != normalize_unit(expected):
        raise DatasetError(
            f"{raw.source}: column '{column}' ({what}) is in '{found}' ({raw.units_where}), "
            f"but the plant description says '{expected}'"
        )


def _check_bounds(raw: RawLog, column: str, values: np.ndarray, signal: Any) -> None:
    for bound, bad in (
        ("lower", values < signal.low if signal.low is not None else None),
        ("upper", values > signal.high if signal.high is not None else None),
    ):
        if bad is not None and bad.any():
            i = int(np.flatnonzero(bad)[0])
            limit = signal.low if bound == "lower" else signal.high
            side = "below" if bound == "lower" else "above"
            unit = f" {signal.unit}" if signal.unit else ""
            raise DatasetError(
                f"{raw.source}: column '{column}' (signal {signal.name}), {raw.where(i)}: "
                f"{values[i]:g}{unit} is {side} the {bound} bound {limit:g}{unit} of the plant "
                "description"
            )


def _times(raw: RawLog, column: str, unit: str) -> np.ndarray:
    """Sample times in seconds (float64)."""
    if unit != "datetime":
        return _numbers(raw, column, "time") * _TIME_UNITS[unit]
    values = raw.frame[column]
    if pd.api.types.is_datetime64_any_dtype(values.dtype):
        stamps = pd.to_datetime(values)
    else:
        text = values.astype(str).str.strip()
        stamps = pd.to_datetime(text.where(~text.isin(_MISSING)), errors="coerce", utc=True)
    bad = stamps.isna().to_numpy()
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise DatasetError(
            f"{raw.source}: column '{column}' (time), {raw.where(i)}: "
            f"{str(values.iloc[i])!r} is not a date/time"
        )
    seconds = (stamps - stamps.iloc[0]).dt.total_seconds()
    return seconds.to_numpy(dtype=np.float64)


def _episodes(raw: RawLog, description: PlantDescription) -> list[tuple[str, int, int]]:
    """(name, first row, end row) of every episode, in log order."""
    log = description.log
    n = len(raw.frame)
    if log.episode:
        labels = raw.frame[log.episode].astype(str).str.strip()
        missing = labels.isin(_MISSING).to_numpy()
        if missing.any():
            i = int(np.flatnonzero(missing)[0])
            raise DatasetError(
                f"{raw.source}: column '{log.episode}' (episode), {raw.where(i)}: missing value"
            )
        values = labels.to_numpy()
        starts = np.flatnonzero(np.r_[True, values[1:] != values[:-1]])
    else:
        values = np.array(["0"] * n, dtype=object)
        starts = np.array([0])
    ends = np.r_[starts[1:], n]
    blocks: list[tuple[str, int, int]] = []
    seen: dict[str, int] = {}
    for start, end in zip(starts, ends, strict=True):
        name = str(values[start])
        if name in seen:
            raise DatasetError(
                f"{raw.source}: column '{log.episode}' (episode), {raw.where(int(start))}: "
                f"episode '{name}' appears again after other episodes (it began at "
                f"{raw.where(seen[name])}; the rows of an episode must be contiguous)"
            )
        seen[name] = int(start)
        blocks.append((name, int(start), int(end)))
    if not log.time:
        return blocks
    seconds = _times(raw, log.time, log.time_unit)
    dt, tol = description.dt_seconds, description.log.gap_tolerance
    out: list[tuple[str, int, int]] = []
    for name, first, last in blocks:
        piece, part = first, 0
        for i in range(first + 1, last):
            interval = seconds[i] - seconds[i - 1]
            if interval <= 0:
                raise DatasetError(
                    f"{raw.source}: column '{log.time}' (time), {raw.where(i)}: time does not "
                    f"advance ({interval:g} s after the previous row of episode '{name}')"
                )
            if abs(interval - dt) <= tol * dt:
                continue
            if log.on_gap == "split" and interval > dt:
                out.append((f"{name}#{part}", piece, i))
                piece, part = i, part + 1
                continue
            kind = "gap" if interval > dt else "short interval"
            raise DatasetError(
                f"{raw.source}: column '{log.time}' (time), {raw.where(i)}: {kind} of {interval:g} s "
                f"in episode '{name}' (the sampling period is {dt:g} s)"
            )
        out.append((f"{name}#{part}" if part else name, piece, last))
    return out


# ------------------------------------------------------------------------------- building


def import_described(raw: RawLog, description: PlantDescription) -> ImportedLog:
    """Validate ``raw`` against a plant description and build the dataset.

    Raises:
        DatasetError: The first contradiction found (module docstring), in one line.
    """
    from hoflon_cli import __version__
    from hoflon_cli.data.io import DATASET_SCHEMA_VERSION, validate_dataset

    definition = description.definition()
    spec = definition.spec
    log, reward_rule = description.log, description.reward
    needed = [(s.tag, f"signal {s.name}") for s in description.signals]
    if log.episode:
        needed.append((log.episode, "episode"))
    if log.time:
        needed.append((log.time, "time"))
    if reward_rule.form == "column":
        needed.append((reward_rule.column, "reward"))
    _check_columns(raw, needed)
    units: dict[str, str] = {}
    for s in description.signals:
        _check_unit(raw, s.tag, s.unit, f"signal {s.name}")
        if s.tag in raw.units:
            units[s.tag] = raw.units[s.tag]
    physical: dict[str, np.ndarray] = {}
    for s in description.signals:
        values = _numbers(raw, s.tag, f"signal {s.name}")
        _check_bounds(raw, s.tag, values, s)
        physical[s.name] = values
    logged_reward = (
        _numbers(raw, reward_rule.column, "reward") if reward_rule.form == "column" else None
    )
    episodes = _episodes(raw, description)
    for name, start, end in episodes:
        if end - start < log.min_steps:
            raise DatasetError(
                f"{raw.source}: episode '{name}' ({raw.where(start)}) has {end - start} row(s); "
                f"the plant description needs at least {log.min_steps}"
            )

    scaled = {s.name: s.signal().to_scaled(physical[s.name]) for s in description.signals}
    obs = np.column_stack([scaled[n] for n in spec.observation_names])
    actions = np.column_stack([scaled[n] for n in spec.action_names])
    features = definition.loop_features(1)
    pieces = []
    meta_episodes = []
    for run, (name, start, end) in enumerate(episodes):
        n_steps = end - start
        errors = np.empty((n_steps, len(spec.errors)))
        integrators = np.empty((n_steps, len(spec.integrators)))
        features.reset(1)
        for k in range(n_steps):
            row = start + k
            e = features.errors(obs[row : row + 1])
            features.advance(e, features.hold_mask(actions[row : row + 1]))
            errors[k], integrators[k] = e[0], features.integrators[0]
        if logged_reward is None:
            assert definition.reward is not None  # a computed reward unless the log carries one
            reward = definition.reward.episode(errors, actions[start:end])
        else:
            reward = logged_reward[start:end]
        steps = np.arange(n_steps)
        block: dict[str, np.ndarray] = {
            "run_id": np.full(n_steps, run, dtype=np.int64),
            "step": steps.astype(np.int64),
        }
        block["time_min"] = np.asarray(spec.time_min(steps), dtype=np.float64)
        for j, n in enumerate(spec.observation_names):
            block[n] = obs[start:end, j]
        for j, n in enumerate(spec.errors):
            block[n] = errors[:, j]
        for j, n in enumerate(spec.integrators):
            block[n] = integrators[:, j]
        for j, n in enumerate(spec.action_names):
            block[n] = actions[start:end, j]
        block["reward"] = np.asarray(reward, dtype=np.float64)
        pieces.append(pd.DataFrame(block, columns=list(spec.columns)))
        meta_episodes.append(
            {"run_id": run, "episode": name, "first_row": start + 1, "n_steps": n_steps}
        )
    frame = validate_dataset(pd.concat(pieces, ignore_index=True), spec, source=raw.source)
    metadata = {
        "schema_version": DATASET_SCHEMA_VERSION,
        "hoflon_version": __version__,
        "plant_id": spec.id,
        "plant_version": spec.version,
        "plant": spec.to_dict(),
        "plant_description": description.to_dict(),
        "n_runs": len(episodes),
        "policy": "historian",
        "source": {"file": raw.source, "sha256": raw.sha256, "layout": "description"},
        "episodes": meta_episodes,
        "units": units,
    }
    return ImportedLog(frame, spec, metadata, description, meta_episodes, units)


def import_authors(raw: RawLog, plant: PlantDefinition) -> ImportedLog:
    """Read the authors' CSV layout of a built-in plant (its ``authors_layout``).

    The layout's renames apply (the poly file's monomer column ``A`` becomes ``M``); an unnamed
    leading index column is dropped; integral-valued float ``run_id``/``step`` become integers.
    Then the frame is checked like any dataset file.

    Raises:
        DatasetError: Missing/unexpected columns, non-numbers, NaN, non-contiguous runs.
    """
    from hoflon_cli import __version__
    from hoflon_cli.data.io import DATASET_SCHEMA_VERSION, validate_dataset

    spec, layout = plant.spec, plant.authors_layout
    if layout is None:
        raise DatasetError(f"plant {plant.id} has no authors' log layout")
    frame = raw.frame.rename(columns=dict(layout.renames))
    unnamed = [c for c in frame.columns if str(c) == "" or str(c).startswith("Unnamed")]
    frame = frame.drop(columns=unnamed)
    raw = dataclasses.replace(raw, frame=frame)
    missing = [c for c in spec.columns if c not in frame.columns]
    if missing:
        raise DatasetError(
            f"{raw.source} has no column '{missing[0]}' (the authors' {plant.short} layout: "
            f"{', '.join(spec.columns)})"
        )
    out = {}
    for name in frame.columns:
        if name not in spec.columns:
            out[name] = frame[name]
            continue
        values = _numbers(raw, name, "column of the authors' layout")
        if name in ("run_id", "step"):
            if not np.array_equal(values, np.round(values)):
                i = int(np.flatnonzero(values != np.round(values))[0])
                raise DatasetError(
                    f"{raw.source}: column '{name}', {raw.where(i)}: {values[i]:g} is not an integer"
                )
            out[name] = values.astype(np.int64)
        else:
            out[name] = values
    checked = validate_dataset(pd.DataFrame(out), spec, source=raw.source)
    runs = checked["run_id"].to_numpy()
    episodes = [
        {"run_id": int(r), "episode": str(int(r)), "n_steps": int((runs == r).sum())}
        for r in np.unique(runs)
    ]
    metadata = {
        "schema_version": DATASET_SCHEMA_VERSION,
        "hoflon_version": __version__,
        "plant_id": spec.id,
        "plant_version": spec.version,
        "plant": spec.to_dict(),
        "n_runs": len(episodes),
        "policy": "imported",
        "source": {"file": raw.source, "sha256": raw.sha256, "layout": layout.name},
        "episodes": episodes,
    }
    return ImportedLog(checked, spec, metadata, None, episodes, {})


def import_log(plant: PlantDescription | PlantDefinition, path: str | Path) -> ImportedLog:
    """Read and validate a log: against a description, or in a built-in plant's authors' layout."""
    from hoflon_cli.plants.definition import PlantDefinition

    raw = read_log(path)
    if isinstance(plant, PlantDefinition):
        return import_authors(raw, plant)
    return import_described(raw, plant)
