"""Dataset files: round trip with metadata, and one-line errors for every kind of bad input."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from hoflon_cli.data.io import DATASET_SCHEMA_VERSION, read_dataset, validate_dataset, write_dataset
from hoflon_cli.errors import DatasetError
from hoflon_cli.evaluate.metrics import episode_metrics, summarize
from hoflon_cli.plants import PAPER, POLY


def fake_frame(spec, n_runs: int = 3, n_steps: int = 4, seed: int = 0) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    data: dict[str, np.ndarray] = {}
    for column in spec.columns:
        if column == "run_id":
            data[column] = np.repeat(np.arange(n_runs), n_steps).astype(np.int64)
        elif column == "step":
            data[column] = np.tile(np.arange(n_steps), n_runs).astype(np.int64)
        else:
            data[column] = rng.normal(size=n_runs * n_steps)
    return pd.DataFrame(data)


@pytest.fixture(params=[POLY, PAPER], ids=lambda d: d.short)
def spec(request):
    return request.param.spec


def one_line(err: pytest.ExceptionInfo) -> str:
    text = str(err.value)
    assert "\n" not in text
    return text


def test_round_trip_keeps_values_and_metadata(tmp_path, spec) -> None:
    frame = fake_frame(spec)
    path = tmp_path / "d.parquet"
    write_dataset(frame, {"plant": spec.id, "seed": 7}, path)
    back, meta = read_dataset(path, spec)
    pd.testing.assert_frame_equal(back, frame)
    assert meta == {"plant": spec.id, "seed": 7}


def test_same_input_same_bytes(tmp_path, spec) -> None:
    frame = fake_frame(spec)
    write_dataset(frame, {"plant": spec.id}, tmp_path / "a.parquet")
    write_dataset(frame, {"plant": spec.id}, tmp_path / "b.parquet")
    assert (tmp_path / "a.parquet").read_bytes() == (tmp_path / "b.parquet").read_bytes()


def test_other_plant_is_refused(tmp_path) -> None:
    poly, paper = POLY.spec, PAPER.spec
    path = tmp_path / "d.parquet"
    write_dataset(fake_frame(poly), {"plant": poly.id}, path)
    with pytest.raises(DatasetError) as err:
        read_dataset(path, paper)
    assert "polymerization-cstr" in one_line(err)


def test_missing_extra_and_renamed_columns(spec) -> None:
    frame = fake_frame(spec)
    victim = spec.errors[0]
    with pytest.raises(DatasetError, match=f"missing column.*'{victim}'"):
        validate_dataset(frame.drop(columns=[victim]), spec)
    with pytest.raises(DatasetError, match="unexpected column.*'extra'"):
        validate_dataset(frame.assign(extra=1.0), spec)
    with pytest.raises(DatasetError, match="missing column"):
        validate_dataset(frame.rename(columns={victim: victim + "_x"}), spec)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_values_name_column_and_run(spec, bad) -> None:
    frame = fake_frame(spec)
    frame.loc[5, "reward"] = bad
    with pytest.raises(DatasetError) as err:
        validate_dataset(frame, spec)
    text = one_line(err)
    assert "'reward'" in text and "run 1" in text and "step 1" in text


def test_wrong_dtypes(spec) -> None:
    frame = fake_frame(spec)
    with pytest.raises(DatasetError, match="'reward' must be numeric"):
        validate_dataset(frame.assign(reward="x"), spec)
    with pytest.raises(DatasetError, match="'step' must be integer"):
        validate_dataset(frame.assign(step=frame["step"] + 0.5), spec)


def test_contiguity_problems(spec) -> None:
    frame = fake_frame(spec)
    with pytest.raises(DatasetError, match="run 0 is not contiguous"):
        validate_dataset(frame.drop(index=2).reset_index(drop=True), spec)
    dup = frame.copy()
    dup.loc[2, "step"] = 1
    with pytest.raises(DatasetError, match="run 0 has step 1 twice"):
        validate_dataset(dup, spec)
    twice = pd.concat([frame, frame[frame.run_id == 0]], ignore_index=True)
    with pytest.raises(DatasetError, match="run 0 appears in more than one block"):
        validate_dataset(twice, spec)
    late = frame[frame.step > 0].reset_index(drop=True)
    with pytest.raises(DatasetError, match="starts at step 1"):
        validate_dataset(late, spec)
    with pytest.raises(DatasetError, match="no rows"):
        validate_dataset(frame.iloc[:0], spec)


def test_unreadable_files(tmp_path, spec) -> None:
    with pytest.raises(DatasetError, match="does not exist"):
        read_dataset(tmp_path / "nope.parquet", spec)
    empty = tmp_path / "empty.parquet"
    empty.write_bytes(b"")
    with pytest.raises(DatasetError, match="cannot read"):
        read_dataset(empty, spec)
    good = tmp_path / "good.parquet"
    write_dataset(fake_frame(spec), {"plant": spec.id}, good)
    truncated = tmp_path / "truncated.parquet"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(DatasetError, match="cannot read"):
        read_dataset(truncated, spec)


def test_newer_schema_is_refused(tmp_path, spec) -> None:
    path = tmp_path / "d.parquet"
    write_dataset(fake_frame(spec), {"plant": spec.id, "schema_version": 99}, path)
    with pytest.raises(DatasetError, match="schema version 99"):
        read_dataset(path, spec)
    current = tmp_path / "current.parquet"
    write_dataset(
        fake_frame(spec), {"plant": spec.id, "schema_version": DATASET_SCHEMA_VERSION}, current
    )
    assert read_dataset(current, spec)[1]["schema_version"] == DATASET_SCHEMA_VERSION


def test_episode_metrics_by_hand(spec) -> None:
    frame = fake_frame(spec, n_runs=2, n_steps=3)
    err = spec.errors[0]
    frame[err] = [1.0, -1.0, 1.0, 0.0, 0.0, 3.0]
    frame["reward"] = [1.0, 2.0, 3.0, -1.0, 0.0, 0.5]
    first = spec.actions[0].name
    for signal in spec.actions:
        frame[signal.name] = 0.0
    frame[first] = [0.0, 0.5, 0.25, 0.0, 0.0, 0.0]
    per = episode_metrics(frame, spec)
    assert per[f"rmse_{err}"].tolist() == pytest.approx([1.0, np.sqrt(3.0)])
    assert per["cumulative_reward"].tolist() == pytest.approx([6.0, -0.5])
    assert per["sum_abs_du"].tolist() == pytest.approx([0.75, 0.0])
    summary = summarize(per, spec)
    assert summary["best"]["run_id"] == 0
    assert summary["metrics"]["cumulative_reward"].mean == pytest.approx(2.75)
    assert summary["metrics"]["cumulative_reward"].std == pytest.approx(3.25)
