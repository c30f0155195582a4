"""Reading a plant's log from disk and checking it cell by cell: the importer's raw material.

:func:`read_log` reads a CSV or Parquet log with the units it states (module docstring of
:mod:`hoflon_cli.data.importer`); the checks below turn a bad cell, a missing column, a wrong
unit, an out-of-bounds value, a gap or a broken episode into one
:class:`~hoflon_cli.errors.DatasetError` line naming the column and row (data rows counted from
1; for a CSV the file's line number follows in brackets).
"""

from __future__ import annotations

import csv
import hashlib
import re
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from hoflon_cli.errors import DatasetError

if TYPE_CHECKING:
    from hoflon_cli.plants.description import PlantDescription

__all__ = [
    "RawLog",
    "read_log",
    "normalize_unit",
    "numbers",
    "check_columns",
    "check_unit",
    "check_bounds",
    "episodes_of",
    "integers",
    "run_blocks",
    "check_steps",
    "unnamed",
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


def numbers(raw: RawLog, column: str, what: str) -> np.ndarray:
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


def check_columns(raw: RawLog, needed: list[tuple[str, str]]) -> None:
    for column, what in needed:
        if column not in raw.frame.columns:
            shown = ", ".join(str(c) for c in list(raw.frame.columns)[:8])
            more = " ..." if len(raw.frame.columns) > 8 else ""
            raise DatasetError(
                f"{raw.source} has no column '{column}' ({what}); its columns: {shown}{more}"
            )


def check_unit(raw: RawLog, column: str, expected: str, what: str) -> None:
    found = raw.units.get(column)
    if found is None or not expected:
        return
    if normalize_unit(found) != normalize_unit(expected):
        raise DatasetError(
            f"{raw.source}: column '{column}' ({what}) is in '{found}' ({raw.units_where}), "
            f"but the plant description says '{expected}'"
        )


def check_bounds(raw: RawLog, column: str, values: np.ndarray, signal: Any) -> None:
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
        return numbers(raw, column, "time") * _TIME_UNITS[unit]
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


def episodes_of(raw: RawLog, description: PlantDescription) -> list[tuple[str, int, int]]:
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


def integers(raw: RawLog, column: str) -> np.ndarray:
    values = numbers(raw, column, "index column")
    if not np.array_equal(values, np.round(values)):
        i = int(np.flatnonzero(values != np.round(values))[0])
        raise DatasetError(
            f"{raw.source}: column '{column}', {raw.where(i)}: {values[i]:g} is not an integer"
        )
    return values.astype(np.int64)


def run_blocks(raw: RawLog, run_ids: np.ndarray) -> list[tuple[int, int]]:
    """(start, end) of every run: contiguous blocks of rows, each run once."""
    starts = np.flatnonzero(np.r_[True, run_ids[1:] != run_ids[:-1]])
    ends = np.r_[starts[1:], len(run_ids)]
    seen: dict[int, int] = {}
    for start in starts:
        run = int(run_ids[start])
        if run in seen:
            raise DatasetError(
                f"{raw.source}: column 'run_id', {raw.where(int(start))}: run {run} appears again "
                f"after other runs (it began at {raw.where(seen[run])}; a run's rows must be "
                "contiguous)"
            )
        seen[run] = int(start)
    return [(int(s), int(e)) for s, e in zip(starts, ends, strict=True)]


def check_steps(
    raw: RawLog, steps: np.ndarray, run_ids: np.ndarray, blocks: list[tuple[int, int]]
) -> None:
    for start, end in blocks:
        bad = np.flatnonzero(steps[start:end] != np.arange(end - start))
        if bad.size:
            i = start + int(bad[0])
            raise DatasetError(
                f"{raw.source}: column 'step' at run {run_ids[i]}, {raw.where(i)}: {steps[i]} "
                f"where step {i - start} was expected (each run counts 0, 1, 2, …)"
            )


def unnamed(column: Any) -> bool:
    """An unnamed column (a CSV's leading index column)."""
    return str(column) == "" or str(column).startswith("Unnamed")
