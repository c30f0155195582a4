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


def test_dask_local_cluster_matches_jobs_1_for_hoflon_control(toy) -> None:
    """Closed-loop HOFLON episodes (real small models) on a local Dask cluster == jobs 1."""
    from hoflon_cli.config import load_config
    from hoflon_cli.control.config import ControlConfig
    from hoflon_cli.control.controller import HoflonController
    from hoflon_cli.evaluate.closed_loop import evaluate
    from hoflon_cli.plants import PAPER

    critic, aae = toy["paper"].critic, toy["paper"].aae
    config = load_config(ControlConfig, PAPER, "control", profile="small")
    controller = HoflonController(PAPER, critic, aae, config)
    reference = evaluate(PAPER, controller, 4, seed=2, n_steps=6, chunk_size=2, jobs=1)
    on_dask = evaluate(
        PAPER, controller, 4, seed=2, n_steps=6, chunk_size=2, jobs=2, backend="dask"
    )
    timing = ["solve_ms"]
    pd.testing.assert_frame_equal(
        reference.frame.drop(columns=timing), on_dask.frame.drop(columns=timing)
    )
    pd.testing.assert_frame_equal(
        reference.episodes.drop(columns=["mean_solve_ms"]),
        on_dask.episodes.drop(columns=["mean_solve_ms"]),
    )
    assert len(reference.frame) == 4 * 6


def test_control_refuses_a_bad_backend_before_any_work(tmp_path, cli) -> None:
    store = tmp_path / "s"
    result = cli(
        store, "control", "--plant", "paper", "--policy", "pi", "--backend", "spark", ok=False
    )
    assert result.exit_code != 0
    assert "unknown backend 'spark'" in result.output
    assert not store.exists() or not any(store.rglob("manifest.json"))
