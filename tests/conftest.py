"""Shared fixtures: toy stores and models trained once per test session.

The suite is grouped by layer (``plants/``, ``data/``, ``learn/``, ``control/``, ``evaluate/``,
``report/``, ``store/``, ``jobs/``, ``cli/``). Anything that needs trained models takes them
from here instead of training its own:

- ``toy_store``: a store (treat it as read-only) holding, for both built-in plants, a small
  dataset and a critic, AAE and IQL policy trained with the ``small`` profile:

  ============================  ====================================================
  polymerization-cstr           dataset v1 (5 runs, seed 1, tag ``baseline``),
                                critic v1, aae v1, iql v1 (seed 0)
  paper-machine                 dataset v1 (4 runs, seed 0), critic v1, aae v1, iql v1
  ============================  ====================================================

- ``store``: a private writable copy of ``toy_store`` for a test that writes or damages it;
- ``toy``: the same frames and loaded models in memory, by plant id (``toy["poly"]`` works too);
- ``cli``: run ``hoflon`` in-process (typer's CliRunner) against a store.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd
import pytest
from typer.testing import CliRunner

from hoflon_cli.plants import PAPER, POLY
from hoflon_cli.plants.definition import PlantDefinition

TOY_DATASETS = {
    POLY.id: {"runs": 5, "seed": 1, "tag": "baseline"},
    PAPER.id: {"runs": 4, "seed": 0},
}
"""How the toy store's datasets are generated."""


@dataclass(frozen=True)
class Toy:
    """One plant's toy dataset and models (trained with the ``small`` profile)."""

    plant: PlantDefinition
    frame: pd.DataFrame
    critic: Any
    aae: Any
    iql: Any


def _build_toy_store(root: Path) -> None:
    from hoflon_cli.jobs.data import generate
    from hoflon_cli.jobs.store import open_store
    from hoflon_cli.jobs.train import train

    store = open_store(root)
    for plant in (POLY, PAPER):
        settings = TOY_DATASETS[plant.id]
        generate(
            store, plant, runs=settings["runs"], seed=settings["seed"], tag=settings.get("tag")
        )
        for kind in ("critic", "aae", "iql"):
            train(store, plant, kind, profile="small", seed=0)


@pytest.fixture(scope="session")
def toy_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The shared toy store (module docstring). Do not write into it: use ``store``."""
    root = tmp_path_factory.mktemp("toy") / "store"
    _build_toy_store(root)
    return root


@pytest.fixture
def store(toy_store: Path, tmp_path: Path) -> Path:
    """A private, writable copy of the toy store."""
    copy = tmp_path / "store"
    shutil.copytree(toy_store, copy, symlinks=True)
    return copy


class _Toys(dict):
    """Toy models by plant id, also reachable by a plant's short name."""

    def __missing__(self, key: str) -> Toy:
        for toy in self.values():
            if key in toy.plant.names:
                return toy
        raise KeyError(key)


@pytest.fixture(scope="session")
def toy(toy_store: Path) -> dict[str, Toy]:
    """The toy store's frames and models, loaded once: ``toy["poly"].critic`` …"""
    from hoflon_cli.data.io import DATASET_FILE, read_dataset
    from hoflon_cli.learn.aae import AdversarialAutoencoder
    from hoflon_cli.learn.critic import QCritic
    from hoflon_cli.learn.iql import IQLPolicyModel

    toys = _Toys()
    for plant in (POLY, PAPER):
        spec, folder = plant.spec, toy_store / plant.id
        frame, _ = read_dataset(folder / "dataset" / "v0001" / DATASET_FILE, spec)
        toys[plant.id] = Toy(
            plant=plant,
            frame=frame,
            critic=QCritic.load(folder / "critic" / "v0001", plant=spec.id),
            aae=AdversarialAutoencoder.load(folder / "aae" / "v0001", plant=spec.id),
            iql=IQLPolicyModel.load(folder / "iql" / "v0001", plant=spec.id),
        )
    return toys


class Cli:
    """Run ``hoflon --store S [--json] ARGS`` in-process; ``json_out`` parses stdout."""

    def __init__(self) -> None:
        self.runner = CliRunner()

    def __call__(self, store: Path | str, *args: str, ok: bool = True, json: bool = False) -> Any:
        from hoflon_cli.cli.main import app

        prefix = ["--store", str(store), *(["--json"] if json else [])]
        result = self.runner.invoke(app, [*prefix, *args])
        if ok:
            assert result.exit_code == 0, result.output
        return result

    @staticmethod
    def json_out(result: Any) -> Any:
        """The JSON a ``--json`` command printed on stdout."""
        return json.loads(result.stdout)


@pytest.fixture(scope="session")
def cli() -> Cli:
    """The in-process ``hoflon`` runner (see :class:`Cli`)."""
    return Cli()
