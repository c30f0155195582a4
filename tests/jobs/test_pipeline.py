"""A tiny end-to-end pipeline through the CLI: (toy store) -> control -> report.

The toy store (tests/conftest.py) holds the generated poly dataset and the critic, AAE and IQL
trained on it, exactly what ``generate-data`` and ``train-*`` made here before. Also pins how
``control`` picks its artifacts (lineage) and its one-line errors when something is missing or
mismatched.
"""

from __future__ import annotations

import pandas as pd
import pytest

from hoflon_cli.store import ArtifactStore


def test_control_runs_every_strategy_and_records_lineage(store, cli) -> None:
    ids = {}
    for strategy in ("pi", "iql", "hoflon"):
        result = cli(
            store,
            "control",
            "--plant",
            "poly",
            "--policy",
            strategy,
            "--episodes",
            "2",
            "--steps",
            "12",
            "--profile",
            "small",
            json=True,
        )
        data = cli.json_out(result)
        ids[strategy] = data["artifact"]
        assert data["metrics"]["n_episodes"] == 2
    artifacts = ArtifactStore(store)
    hoflon_rollout = artifacts.resolve(ids["hoflon"])
    assert set(hoflon_rollout.extra["artifacts"]) == {"dataset", "critic", "aae"}
    assert "polymerization-cstr/dataset/v1" in hoflon_rollout.parents
    assert hoflon_rollout.config["seed"] == 0
    steps = pd.read_parquet(hoflon_rollout.file("steps.parquet"))
    assert len(steps) == 2 * 12
    for column in ("q_hat", "phi_lat", "solve_ms"):
        assert column in steps.columns
    episodes = pd.read_parquet(hoflon_rollout.file("episodes.parquet"))
    per_episode = steps.groupby("run_id")["reward"].sum().to_numpy()
    assert episodes["cumulative_reward"].to_numpy() == pytest.approx(per_episode)
    assert hoflon_rollout.metrics["cumulative_reward"]["mean"] == pytest.approx(per_episode.mean())
    iql_rollout = artifacts.resolve(ids["iql"])
    assert set(iql_rollout.extra["artifacts"]) == {"dataset", "iql"}

    report = cli.json_out(cli(store, "report", "--plant", "poly", json=True))
    assert report["artifact"].startswith("polymerization-cstr/report/")


def test_same_seed_same_rollout(store, cli) -> None:
    args = (
        "control",
        "--plant",
        "poly",
        "--policy",
        "hoflon",
        "--episodes",
        "2",
        "--steps",
        "6",
        "--seed",
        "5",
        "--profile",
        "small",
    )
    a = cli.json_out(cli(store, *args, json=True))
    b = cli.json_out(cli(store, *args, json=True))
    assert a["artifact"] != b["artifact"]
    artifacts = ArtifactStore(store)
    frame_a = pd.read_parquet(artifacts.resolve(a["artifact"]).file("steps.parquet"))
    frame_b = pd.read_parquet(artifacts.resolve(b["artifact"]).file("steps.parquet"))
    pd.testing.assert_frame_equal(
        frame_a.drop(columns="solve_ms"), frame_b.drop(columns="solve_ms")
    )


def test_control_names_the_missing_command(tmp_path, store, cli) -> None:
    result = cli(tmp_path, "control", "--plant", "paper", json=True, ok=False)
    assert result.exit_code != 0
    assert "hoflon generate-data --plant paper" in result.output
    # the toy store's paper dataset v1 with its models, taken away one by one
    cli(store, "store", "rm", "paper-machine/aae/v1")
    result = cli(store, "control", "--plant", "paper", "--policy", "hoflon", json=True, ok=False)
    assert result.exit_code != 0
    assert "hoflon train-aae --plant paper --dataset paper-machine/dataset/v1" in result.output
    cli(store, "store", "rm", "paper-machine/critic/v1")
    result = cli(store, "control", "--plant", "paper", "--policy", "hoflon", json=True, ok=False)
    assert result.exit_code != 0
    assert "hoflon train-critic --plant paper" in result.output
    assert "Traceback" not in result.output


def test_models_of_different_datasets_are_refused(store, cli) -> None:
    # the toy store: paper dataset v1 with critic v1 and aae v1; add dataset v2 and aae v2 on it
    cli(store, "generate-data", "--plant", "paper", "--runs", "3", "--seed", "1", json=True)
    cli(store, "train-aae", "--plant", "paper", "--profile", "small", json=True)
    aae = ArtifactStore(store).resolve("paper-machine/aae/v2")
    assert "paper-machine/dataset/v2" in aae.parents
    result = cli(
        store, "control", "--plant", "paper", "--critic", "v1", "--aae", "v2", json=True, ok=False
    )
    assert result.exit_code != 0
    assert "different datasets" in result.output
    # latest: the newest critic's dataset has no AAE -> say which command makes one
    cli(store, "store", "rm", "paper-machine/aae/v1")
    result = cli(store, "control", "--plant", "paper", json=True, ok=False)
    assert result.exit_code != 0
    assert "train-aae --plant paper --dataset paper-machine/dataset/v1" in result.output


def test_another_plants_artifact_is_refused(store, cli) -> None:
    result = cli(
        store,
        "control",
        "--plant",
        "paper",
        "--critic",
        "polymerization-cstr/critic/v1",
        json=True,
        ok=False,
    )
    assert result.exit_code != 0
    assert len(result.output.strip().splitlines()) == 1
