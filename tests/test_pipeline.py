"""A tiny end-to-end pipeline through the CLI: generate -> train -> control -> report.

Also pins how `control` picks its artifacts (lineage) and its one-line errors when something is
missing or mismatched.
"""

from __future__ import annotations

import json

import pandas as pd
import pytest
from typer.testing import CliRunner

from hoflon_cli.cli.main import app
from hoflon_cli.store import ArtifactStore

runner = CliRunner()


def hoflon(store, *args: str, ok: bool = True):
    result = runner.invoke(app, ["--store", str(store), "--json", *args])
    if ok:
        assert result.exit_code == 0, result.output
    return result


def out_json(result) -> dict:
    return json.loads(result.stdout)


@pytest.fixture(scope="module")
def poly_store(tmp_path_factory):
    store = tmp_path_factory.mktemp("store")
    hoflon(store, "generate-data", "--plant", "poly", "--runs", "5", "--seed", "1")
    for command in ("train-critic", "train-aae", "train-iql"):
        hoflon(store, command, "--plant", "poly", "--profile", "small")
    return store


def test_control_runs_every_strategy_and_records_lineage(poly_store) -> None:
    ids = {}
    for strategy in ("pi", "iql", "hoflon"):
        result = hoflon(
            poly_store,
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
        )
        data = out_json(result)
        ids[strategy] = data["artifact"]
        assert data["metrics"]["n_episodes"] == 2
    store = ArtifactStore(poly_store)
    hoflon_rollout = store.resolve(ids["hoflon"])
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
    iql_rollout = store.resolve(ids["iql"])
    assert set(iql_rollout.extra["artifacts"]) == {"dataset", "iql"}

    report = out_json(hoflon(poly_store, "report", "--plant", "poly"))
    assert report["artifact"].startswith("polymerization-cstr/report/")


def test_same_seed_same_rollout(poly_store) -> None:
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
    a = out_json(hoflon(poly_store, *args))
    b = out_json(hoflon(poly_store, *args))
    store = ArtifactStore(poly_store)
    frame_a = pd.read_parquet(store.resolve(a["artifact"]).file("steps.parquet"))
    frame_b = pd.read_parquet(store.resolve(b["artifact"]).file("steps.parquet"))
    pd.testing.assert_frame_equal(
        frame_a.drop(columns="solve_ms"), frame_b.drop(columns="solve_ms")
    )


def test_control_names_the_missing_command(tmp_path) -> None:
    result = hoflon(tmp_path, "control", "--plant", "paper", ok=False)
    assert result.exit_code != 0
    assert "hoflon generate-data --plant paper" in result.output
    hoflon(tmp_path, "generate-data", "--plant", "paper", "--runs", "3")
    result = hoflon(tmp_path, "control", "--plant", "paper", "--policy", "hoflon", ok=False)
    assert "hoflon train-critic --plant paper" in result.output
    hoflon(tmp_path, "train-critic", "--plant", "paper", "--profile", "small")
    result = hoflon(tmp_path, "control", "--plant", "paper", "--policy", "hoflon", ok=False)
    assert "hoflon train-aae --plant paper --dataset paper-machine/dataset/v1" in result.output
    assert "Traceback" not in result.output


def test_models_of_different_datasets_are_refused(tmp_path) -> None:
    hoflon(tmp_path, "generate-data", "--plant", "paper", "--runs", "3", "--seed", "0")
    hoflon(tmp_path, "train-critic", "--plant", "paper", "--profile", "small")
    hoflon(tmp_path, "generate-data", "--plant", "paper", "--runs", "3", "--seed", "1")
    hoflon(tmp_path, "train-aae", "--plant", "paper", "--profile", "small")
    result = hoflon(
        tmp_path, "control", "--plant", "paper", "--critic", "v1", "--aae", "v1", ok=False
    )
    assert result.exit_code != 0
    assert "different datasets" in result.output
    # latest: the newest critic's dataset has no AAE -> say which command makes one
    result = hoflon(tmp_path, "control", "--plant", "paper", ok=False)
    assert "train-aae --plant paper --dataset paper-machine/dataset/v1" in result.output


def test_another_plants_artifact_is_refused(poly_store) -> None:
    result = hoflon(
        poly_store,
        "control",
        "--plant",
        "paper",
        "--critic",
        "polymerization-cstr/critic/v1",
        ok=False,
    )
    assert result.exit_code != 0
    assert len(result.output.strip().splitlines()) == 1
