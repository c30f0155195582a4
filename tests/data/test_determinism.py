"""Same seed, same bytes: datasets and trained models are reproducible across processes.

In-process repeatability of each model is pinned by test_models_contract and of the generator
by test_generate; here the same command runs in separate interpreters (different hash seeds,
and for the dataset also different --jobs), so nothing may depend on process state: dataset
files must be byte-identical, XGBoost models byte-identical, and the torch AAE's weights and
every model's predictions (CPU) exactly equal.

The reference is the session's toy store (conftest.py: the CSTR's dataset generated and its
critic, AAE and IQL trained in the test process, after whatever other tests ran there). Two
fresh interpreters with other hash seeds, started together, redo that work: one the dataset
through ``hoflon generate-data --jobs 2``, the other the dataset and the three models through
the same job calls the toy store was made with.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

POLY = "polymerization-cstr"
TIMEOUT = 300


def _start(args: list[str], hash_seed: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONHASHSEED": hash_seed, "PYTHONWARNINGS": "ignore"}
    env.pop("HOFLON_STORE", None)
    return subprocess.Popen(
        [sys.executable, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
    )


def _finish(process: subprocess.Popen) -> str:
    try:
        out, err = process.communicate(timeout=TIMEOUT)
    except subprocess.TimeoutExpired:
        process.kill()
        raise
    assert process.returncode == 0, err
    return out


def _data(store: Path, version: int = 1) -> bytes:
    return (store / POLY / "dataset" / f"v{version:04d}" / "data.parquet").read_bytes()


REDO_TOY = """
import sys
from hoflon_cli.jobs.data import generate
from hoflon_cli.jobs.store import open_store
from hoflon_cli.jobs.train import train
from hoflon_cli.plants import POLY

store = open_store(sys.argv[1])
generate(store, POLY, runs=int(sys.argv[2]), seed=int(sys.argv[3]))
for kind in ("critic", "aae", "iql"):
    train(store, POLY, kind, profile="small", seed=0)
"""
"""The toy store's CSTR lineage, as conftest._build_toy_store makes it."""


@pytest.fixture(scope="module")
def toy_dataset(toy_store: Path) -> dict:
    """How the toy store's CSTR dataset was generated (its manifest's config)."""
    manifest = json.loads((_slot(toy_store, "dataset") / "manifest.json").read_text())
    return manifest["config"]


@pytest.fixture(scope="module")
def fresh(tmp_path_factory, toy_dataset) -> tuple[Path, Path]:
    """(store of a CLI generate-data --jobs 2, store of the redone toy lineage), two processes."""
    root = tmp_path_factory.mktemp("fresh")
    cli_store, lineage = root / "cli", root / "lineage"
    runs, seed = str(toy_dataset["n_runs"]), str(toy_dataset["seed"])
    generating = _start(
        ["-m", "hoflon_cli.cli.main", "--store", str(cli_store), "--json", "generate-data",
         "--plant", "poly", "--runs", runs, "--seed", seed, "--jobs", "2"],
        hash_seed="4242",
    )  # fmt: skip
    training = _start(["-c", REDO_TOY, str(lineage), runs, seed], hash_seed="987")
    data = json.loads(_finish(generating))
    _finish(training)
    assert data["artifact"] == f"{POLY}/dataset/v1" and data["n_runs"] == int(runs)
    return cli_store, lineage


def test_same_seed_same_dataset_bytes_in_other_processes_and_with_other_jobs(
    toy_store: Path, fresh, toy_dataset, cli, tmp_path: Path
) -> None:
    cli_store, lineage = fresh
    assert _data(toy_store) == _data(cli_store) == _data(lineage)
    runs, seed = str(toy_dataset["n_runs"]), str(toy_dataset["seed"] + 1)
    cli(tmp_path / "c", "generate-data", "--plant", "poly", "--runs", runs, "--seed", seed)
    assert _data(tmp_path / "c") != _data(toy_store)  # the seed does matter


@pytest.fixture(scope="module")
def twin_stores(toy_store: Path, fresh) -> tuple[Path, Path]:
    """The toy store and the store of its lineage redone in another interpreter."""
    return toy_store, fresh[1]


def _slot(store: Path, kind: str) -> Path:
    return store / POLY / kind / "v0001"


@pytest.mark.parametrize(
    ("kind", "files"),
    [
        ("critic", ["model.ubj"]),
        ("iql", ["q.ubj", "v.ubj", "policy_u_I.ubj", "policy_u_Tc.ubj"]),
        ("aae", ["scaler.json", "weights.npz"]),
    ],
)
def test_model_files_are_byte_identical(twin_stores, kind: str, files: list[str]) -> None:
    first, second = twin_stores
    for name in files:
        assert (_slot(first, kind) / name).read_bytes() == (_slot(second, kind) / name).read_bytes()


def test_torch_weights_are_identical(twin_stores) -> None:
    import torch

    first, second = (
        torch.load(_slot(store, "aae") / "model.pt", map_location="cpu", weights_only=True)
        for store in twin_stores
    )
    assert list(first) == list(second)
    for name in first:
        assert torch.equal(first[name], second[name]), name


def test_predictions_are_identical(twin_stores) -> None:
    from hoflon_cli.learn.aae import AdversarialAutoencoder
    from hoflon_cli.learn.critic import QCritic
    from hoflon_cli.learn.iql import IQLPolicyModel

    frame = pd.read_parquet(_slot(twin_stores[0], "dataset") / "data.parquet")
    predictions = []
    for store in twin_stores:
        critic = QCritic.load(_slot(store, "critic"), plant=POLY)
        aae = AdversarialAutoencoder.load(_slot(store, "aae"), plant=POLY)
        iql = IQLPolicyModel.load(_slot(store, "iql"), plant=POLY)
        predictions.append(
            {
                "q": critic.predict(frame),
                "phi_raw": aae.reconstruction_error(frame[list(aae.features)], "raw"),
                "phi_scaled": aae.reconstruction_error(frame[list(aae.features)], "scaled"),
                "policy": iql.predict(frame),
                "v": iql.predict_v(frame),
            }
        )
    for name in predictions[0]:
        assert np.array_equal(predictions[0][name], predictions[1][name]), name
        assert np.isfinite(predictions[0][name]).all()


def test_manifests_agree_except_for_timings(twin_stores) -> None:
    def comparable(store: Path, kind: str) -> dict:
        manifest = json.loads((_slot(store, kind) / "manifest.json").read_text())
        metrics = {k: v for k, v in manifest["metrics"].items() if "seconds" not in k}
        return {"config": manifest["config"], "seed": manifest["seed"], "metrics": metrics,
                "parents": manifest["parents"],
                "files": manifest["files"] if kind != "aae" else None}  # fmt: skip

    for kind in ("dataset", "critic", "aae", "iql"):
        assert comparable(twin_stores[0], kind) == comparable(twin_stores[1], kind), kind
