"""Same seed, same bytes: datasets and trained models are reproducible across processes.

In-process repeatability of each model is pinned by test_models_contract and of the generator
by test_generate; here the same command runs in separate interpreters (different hash seeds,
and for the dataset also different --jobs), so nothing may depend on process state: dataset
files must be byte-identical, XGBoost models byte-identical, and the torch AAE's weights and
every model's predictions (CPU) exactly equal.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from hoflon_cli.cli.main import app
from hoflon_cli.plants.registry import get_plant_spec

POLY = "polymerization-cstr"
SPEC = get_plant_spec("poly")
TIMEOUT = 300


def _run(store: Path, *args: str, hash_seed: str = "0") -> dict:
    env = {**os.environ, "PYTHONHASHSEED": hash_seed, "PYTHONWARNINGS": "ignore"}
    env.pop("HOFLON_STORE", None)
    out = subprocess.run(
        [sys.executable, "-m", "hoflon_cli.cli.main", "--store", str(store), "--json", *args],
        capture_output=True,
        text=True,
        env=env,
        timeout=TIMEOUT,
    )
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def _data(store: Path, version: int = 1) -> bytes:
    return (store / POLY / "dataset" / f"v{version:04d}" / "data.parquet").read_bytes()


def test_same_seed_same_dataset_bytes_in_other_processes_and_with_other_jobs(
    tmp_path: Path,
) -> None:
    args = ("generate-data", "--plant", "poly", "--runs", "3", "--seed", "11")
    _run(tmp_path / "a", *args, hash_seed="0")
    _run(tmp_path / "b", *args, "--jobs", "2", hash_seed="4242")
    in_process = CliRunner().invoke(app, ["--store", str(tmp_path / "c"), *args])
    assert in_process.exit_code == 0, in_process.output
    assert _data(tmp_path / "a") == _data(tmp_path / "b") == _data(tmp_path / "c")
    other = CliRunner().invoke(app, ["--store", str(tmp_path / "c"), *args[:-1], "12"])
    assert other.exit_code == 0
    assert _data(tmp_path / "c", 2) != _data(tmp_path / "a")  # the seed does matter


TRAIN_ALL = """
import sys
from typer.testing import CliRunner
from hoflon_cli.cli.main import app

store = sys.argv[1]
for command in ("train-critic", "train-aae", "train-iql"):
    result = CliRunner().invoke(
        app, ["--store", store, command, "--plant", "poly", "--profile", "small", "--seed", "3"]
    )
    assert result.exit_code == 0, result.output
"""


@pytest.fixture(scope="module")
def twin_stores(tmp_path_factory) -> tuple[Path, Path]:
    """One dataset, then critic + AAE + IQL trained on it in two separate interpreters."""
    root = tmp_path_factory.mktemp("twins")
    first, second = root / "first", root / "second"
    result = CliRunner().invoke(
        app, ["--store", str(first), "generate-data", "--plant", "poly", "--runs", "4"]
    )
    assert result.exit_code == 0, result.output
    shutil.copytree(first, second, symlinks=True)
    for store, hash_seed in ((first, "1"), (second, "987")):
        env = {**os.environ, "PYTHONHASHSEED": hash_seed, "PYTHONWARNINGS": "ignore"}
        out = subprocess.run(
            [sys.executable, "-c", TRAIN_ALL, str(store)],
            capture_output=True,
            text=True,
            env=env,
            timeout=TIMEOUT,
        )
        assert out.returncode == 0, out.stderr
    return first, second


def _slot(store: Path, kind: str) -> Path:
    return store / POLY / kind / "v0001"


@pytest.mark.parametrize(
    ("kind", "files"),
    [
        ("critic", ["model.ubj"]),
        ("iql", ["q.ubj", "v.ubj", "policy_u_I.ubj", "policy_u_Tc.ubj"]),
        ("aae", ["scaler.json"]),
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
                "files": manifest["files"] if kind != "aae" else None}  # fmt: skip

    for kind in ("critic", "aae", "iql"):
        assert comparable(twin_stores[0], kind) == comparable(twin_stores[1], kind), kind
