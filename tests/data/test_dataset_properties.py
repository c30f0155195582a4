"""Property-based tests (hypothesis) of dataset validation.

Every well-formed dataset is accepted, canonicalised and round-trips through Parquet with the
same bytes each time; every single corruption of one (a column dropped, added or mistyped, a
NaN/inf, a row dropped, repeated or swapped, a run repeated or shifted) is a one-line
DatasetError; and no frame whatsoever makes validation raise anything but a DatasetError.

(The artifact store's properties are in store/test_store_properties.py.)
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hoflon_cli.data.io import read_dataset, validate_dataset, write_dataset
from hoflon_cli.errors import DatasetError
from hoflon_cli.plants import POLY

SPEC = POLY.spec
SIGNALS = [c for c in SPEC.columns if c not in ("run_id", "step")]
FAST = settings(
    max_examples=40,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)

finite = st.floats(-1e9, 1e9, allow_nan=False, allow_infinity=False)


@st.composite
def datasets(draw) -> pd.DataFrame:
    """A well-formed poly dataset: runs with ascending distinct ids, steps 0..n-1 in order."""
    lengths = draw(st.lists(st.integers(1, 5), min_size=1, max_size=4))
    ids = sorted(
        draw(st.sets(st.integers(0, 60_000), min_size=len(lengths), max_size=len(lengths)))
    )
    n = sum(lengths)
    index_dtype = draw(st.sampled_from([np.int64, np.int32, np.uint16]))
    signal_dtype = draw(st.sampled_from([np.float64, np.float32, np.int64]))
    data: dict[str, np.ndarray] = {
        "run_id": np.repeat(ids, lengths).astype(index_dtype),
        "step": np.concatenate([np.arange(k) for k in lengths]).astype(index_dtype),
    }
    values = draw(st.lists(finite, min_size=n * len(SIGNALS), max_size=n * len(SIGNALS)))
    matrix = np.asarray(values).reshape(n, len(SIGNALS))
    if signal_dtype is np.float32:
        matrix = np.clip(matrix, -1e30, 1e30)
    if signal_dtype is np.int64:
        matrix = np.round(matrix)
    for j, name in enumerate(SIGNALS):
        data[name] = matrix[:, j].astype(signal_dtype)
    return pd.DataFrame(data, columns=list(SPEC.columns))


@FAST
@given(frame=datasets())
def test_well_formed_datasets_are_accepted_in_canonical_form(frame: pd.DataFrame) -> None:
    out = validate_dataset(frame, SPEC)
    assert list(out.columns) == list(SPEC.columns)
    assert out["run_id"].dtype == np.int64 and out["step"].dtype == np.int64
    assert all(out[c].dtype == np.float64 for c in SIGNALS)
    np.testing.assert_array_equal(out[SIGNALS].to_numpy(), frame[SIGNALS].to_numpy(np.float64))
    np.testing.assert_array_equal(out["run_id"], frame["run_id"].astype(np.int64))


@settings(FAST, max_examples=20)
@given(frame=datasets(), meta_seed=st.integers(0, 2**31))
def test_datasets_round_trip_with_the_same_bytes(frame: pd.DataFrame, meta_seed: int) -> None:
    canonical = validate_dataset(frame, SPEC)
    with tempfile.TemporaryDirectory() as tmp:
        a, b = Path(tmp) / "a.parquet", Path(tmp) / "b.parquet"
        meta = {"plant": SPEC.id, "seed": meta_seed}
        write_dataset(canonical, meta, a)
        write_dataset(canonical, meta, b)
        assert a.read_bytes() == b.read_bytes()
        back, back_meta = read_dataset(a, SPEC)
        pd.testing.assert_frame_equal(back, canonical, check_exact=True)
        assert back_meta == meta
        assert sorted(os.listdir(tmp)) == ["a.parquet", "b.parquet"]  # no temporary left


def _corrupt(frame: pd.DataFrame, how: str, data: st.DataObject) -> tuple[pd.DataFrame, str]:
    """One corruption of a well-formed frame and a phrase its error must contain."""
    frame = frame.copy()
    n = len(frame)
    column = data.draw(st.sampled_from(SIGNALS), label="column")
    if how == "drop-column":
        return frame.drop(columns=[column]), f"'{column}'"
    if how == "add-column":
        return frame.assign(operator_note=0.0), "'operator_note'"
    if how == "text-column":
        return frame.assign(**{column: frame[column].astype(str)}), f"'{column}'"
    if how == "non-finite":
        row = data.draw(st.integers(0, n - 1), label="row")
        value = data.draw(st.sampled_from([np.nan, np.inf, -np.inf]), label="value")
        frame[column] = frame[column].astype(np.float64)
        frame.loc[row, column] = value
        return frame, f"'{column}'"
    if how == "fractional-step":
        return frame.assign(step=frame["step"].astype(np.float64) + 0.25), "'step'"
    if how == "shift-run":
        run = data.draw(st.sampled_from(sorted(frame["run_id"].unique())), label="run")
        frame["step"] = frame["step"].astype(np.int64)
        frame.loc[frame["run_id"] == run, "step"] += data.draw(st.integers(1, 3), label="by")
        return frame, f"run {run}"
    if how == "repeat-run":
        run = data.draw(st.sampled_from(sorted(frame["run_id"].unique())), label="run")
        return pd.concat([frame, frame[frame["run_id"] == run]], ignore_index=True), "run"
    if how == "no-rows":
        return frame.iloc[:0], "no rows"
    # row-level corruptions: a row that is not the last of its run (it has a successor)
    last_of_run = frame["step"] == frame.groupby("run_id")["step"].transform("max")
    rows = list(np.flatnonzero(~last_of_run.to_numpy()))
    row = data.draw(st.sampled_from(rows), label="row") if rows else None
    if row is None:  # every run has a single step: repeat the first row instead
        row, how = 0, "repeat-row"
    run = int(frame["run_id"].iloc[row])
    if how == "drop-row":
        return frame.drop(index=row).reset_index(drop=True), f"run {run}"
    if how == "repeat-row":
        top = frame.iloc[: row + 1]
        return pd.concat(
            [top, frame.iloc[row : row + 1], frame.iloc[row + 1 :]], ignore_index=True
        ), f"run {run}"
    order = list(range(n))
    order[row], order[row + 1] = order[row + 1], order[row]
    return frame.iloc[order].reset_index(drop=True), f"run {run}"


CORRUPTIONS = [
    "drop-column",
    "add-column",
    "text-column",
    "non-finite",
    "fractional-step",
    "shift-run",
    "repeat-run",
    "no-rows",
    "drop-row",
    "repeat-row",
    "swap-rows",
]


@FAST
@given(frame=datasets(), how=st.sampled_from(CORRUPTIONS), data=st.data())
def test_every_single_corruption_is_a_one_line_dataset_error(
    frame: pd.DataFrame, how: str, data: st.DataObject
) -> None:
    bad, phrase = _corrupt(frame, how, data)
    with pytest.raises(DatasetError) as info:
        validate_dataset(bad, SPEC, source="upload.parquet")
    message = str(info.value)
    assert "\n" not in message and message.startswith("upload.parquet")
    assert phrase in message, (how, message)


column_values = st.one_of(
    st.lists(st.integers(-3, 3), min_size=0, max_size=6),
    st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=0, max_size=6),
    st.lists(st.text(max_size=3), min_size=0, max_size=6),
    st.lists(st.booleans(), min_size=0, max_size=6),
    st.lists(st.one_of(st.none(), st.integers(), st.text(max_size=2)), min_size=0, max_size=6),
)


@FAST
@given(
    names=st.lists(
        st.one_of(st.sampled_from(list(SPEC.columns)), st.text(max_size=6)), max_size=18
    ),
    data=st.data(),
)
def test_no_frame_makes_validation_raise_anything_but_a_dataset_error(
    names: list[str], data: st.DataObject
) -> None:
    n = data.draw(st.integers(0, 6), label="rows")
    columns = {}
    for name in dict.fromkeys(names):
        values = data.draw(column_values, label=name)
        columns[name] = (values * (n // max(len(values), 1) + 1))[:n] if values else [0] * n
    frame = pd.DataFrame(columns)
    try:
        out = validate_dataset(frame, SPEC)
    except DatasetError as err:
        assert "\n" not in str(err)
    else:
        assert list(out.columns) == list(SPEC.columns)
