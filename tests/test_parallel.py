"""Parallel backends give the same results as a run in this process."""

from __future__ import annotations

import pandas as pd
import pytest

from hoflon_cli.data.generate import generate_dataset
from hoflon_cli.errors import ConfigError
from hoflon_cli.parallel import run_chunks


def _square(x: int) -> int:
    return x * x


def test_run_chunks_keeps_task_order() -> None:
    tasks = [(i,) for i in range(5)]
    assert list(run_chunks(_square, tasks, jobs=1)) == [0, 1, 4, 9, 16]
    assert list(run_chunks(_square, tasks, jobs=2)) == [0, 1, 4, 9, 16]


def test_unknown_backend_and_stray_scheduler() -> None:
    with pytest.raises(ConfigError, match="unknown backend 'spark'"):
        list(run_chunks(_square, [(1,)], backend="spark"))
    with pytest.raises(ConfigError, match="--scheduler goes with --backend dask"):
        list(run_chunks(_square, [(1,)], scheduler="tcp://127.0.0.1:1"))


def test_dask_local_cluster_matches_jobs_1() -> None:
    reference = generate_dataset("paper", 4, seed=3, jobs=1, n_steps=20)
    on_dask = generate_dataset("paper", 4, seed=3, jobs=2, n_steps=20, backend="dask")
    pd.testing.assert_frame_equal(reference.frame, on_dask.frame)
    assert reference.metadata == on_dask.metadata
