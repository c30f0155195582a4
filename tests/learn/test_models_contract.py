"""One contract, run over every learned model: fit -> predict -> save -> load -> same predictions.

Also: loading refuses another plant or feature spec, a seed fixes the result (XGBoost and
torch), fitted state ends in ``_``, and damaged files are one-line ArtifactErrors.

Fitting runs on the fake datasets of ``tests/learn/conftest.py``; the checks of loading saved
models (refusals, damaged files) use the toy store's models instead of training their own.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from hoflon_cli.config import load_config
from hoflon_cli.errors import ArtifactError
from hoflon_cli.learn.aae import AAEConfig, AdversarialAutoencoder
from hoflon_cli.learn.critic import CriticConfig, QCritic
from hoflon_cli.learn.iql import IQLConfig, IQLPolicyModel
from hoflon_cli.learn.returns import discounted_returns
from hoflon_cli.plants import POLY, get_plant

# --------------------------------------------------------------------------- model adapters


@dataclass
class Adapter:
    """How the contract fits, predicts and loads one kind of model."""

    name: str
    make: Any  # (spec, seed) -> unfitted model
    fit: Any  # (model, frame) -> model
    predict: Any  # (model, frame) -> ndarray
    features: Any  # spec -> the feature list load() checks
    load: Any  # (dir, plant, features) -> model


def _critic_fit(model: QCritic, frame: pd.DataFrame) -> QCritic:
    returns = discounted_returns(frame["reward"].to_numpy(), frame["run_id"].to_numpy(), 0.9)
    return model.fit(frame, returns)


def _iql_fit(model: IQLPolicyModel, frame: pd.DataFrame) -> IQLPolicyModel:
    return model.fit(frame, frame, frame["reward"].to_numpy(), frame["run_id"].to_numpy())


def _sampled(config: IQLConfig) -> IQLConfig:
    """Row subsampling in every booster, so that the seed matters (the defaults use none)."""
    return replace(
        config,
        q=replace(config.q, subsample=0.8),
        v=replace(config.v, subsample=0.8),
        policy=replace(config.policy, subsample=0.8),
    )


ADAPTERS = {
    "critic": Adapter(
        "critic",
        make=lambda spec, seed: QCritic(
            spec.critic_features,
            spec.id,
            load_config(CriticConfig, get_plant(spec.short), "critic", profile="small"),
            seed,
        ),
        fit=_critic_fit,
        predict=lambda model, frame: model.predict(frame),
        features=lambda spec: spec.critic_features,
        load=lambda path, plant, features: QCritic.load(path, plant=plant, features=features),
    ),
    "aae": Adapter(
        "aae",
        make=lambda spec, seed: AdversarialAutoencoder(
            spec.aae_features,
            spec.id,
            load_config(AAEConfig, get_plant(spec.short), "aae", profile="small"),
            seed,
        ),
        fit=lambda model, frame: model.fit(frame),
        predict=lambda model, frame: np.column_stack(
            [model.reconstruct(frame), model.reconstruction_error(frame)]
        ),
        features=lambda spec: spec.aae_features,
        load=lambda path, plant, features: AdversarialAutoencoder.load(
            path, plant=plant, features=features
        ),
    ),
    "iql": Adapter(
        "iql",
        make=lambda spec, seed: IQLPolicyModel(
            spec.state_features,
            spec.actions,
            spec.id,
            spec.low,
            spec.high,
            _sampled(load_config(IQLConfig, get_plant(spec.short), "iql", profile="small")),
            seed,
        ),
        fit=_iql_fit,
        predict=lambda model, frame: np.column_stack(
            [model.predict_actions(frame), model.predict_q(frame, frame), model.predict_v(frame)]
        ),
        features=lambda spec: spec.state_features,
        load=lambda path, plant, features: IQLPolicyModel.load(
            path, plant=plant, features=features
        ),
    ),
}


@pytest.fixture(scope="module")
def frames(fake_frame: Any) -> dict[str, pd.DataFrame]:
    return {short: fake_frame(short, n_runs=6, n_steps=30) for short in ("poly", "paper")}


CASES = [(model, plant) for model in ADAPTERS for plant in ("poly", "paper")]


WEIGHTS = {"critic": "model.ubj", "aae": "weights.npz", "iql": "q.ubj"}
"""The first weights file each kind of model writes (damaged by the tests below)."""


def _toy_model(toy_store: Path, kind: str, into: Path) -> Path:
    """A copy of the toy store's poly ``kind`` model (v1) in ``into``, safe to damage."""
    shutil.copytree(toy_store / POLY.id / kind / "v0001", into)
    return into


@pytest.mark.parametrize(("model_name", "plant"), CASES)
def test_fit_predict_save_load_gives_identical_predictions(
    model_name: str, plant: str, frames: dict[str, pd.DataFrame], fake_specs: Any, tmp_path: Path
) -> None:
    adapter, spec, frame = ADAPTERS[model_name], fake_specs[plant], frames[plant]
    model = adapter.make(spec, 3)
    assert [k for k in vars(model) if k.endswith("_")] == []  # __init__ only stores params
    assert adapter.fit(model, frame) is model
    assert [k for k in vars(model) if k.endswith("_")]
    before = adapter.predict(model, frame)
    assert before.shape[0] == len(frame)
    assert np.isfinite(before).all()
    files = model.save(tmp_path / "m")
    assert all(Path(f).is_file() for f in files)
    loaded = adapter.load(tmp_path / "m", spec.id, adapter.features(spec))
    np.testing.assert_array_equal(adapter.predict(loaded, frame), before)
    meta = json.loads((tmp_path / "m" / "model.json").read_text())
    assert meta["plant"] == spec.id
    assert meta["features"] == list(adapter.features(spec))
    assert "xgboost" in meta["versions"] and "hoflon" in meta["versions"]


@pytest.mark.parametrize("model_name", list(ADAPTERS))
def test_load_refuses_other_plant_or_features(model_name: str, toy_store: Path) -> None:
    adapter, spec = ADAPTERS[model_name], POLY.spec
    saved = toy_store / POLY.id / model_name / "v0001"  # only read
    with pytest.raises(ArtifactError, match="plant 'polymerization-cstr', not 'paper-machine'"):
        adapter.load(saved, "paper-machine", None)
    with pytest.raises(ArtifactError, match="trained on features"):
        adapter.load(saved, POLY.id, tuple(reversed(adapter.features(spec))))
    # a spec or a plant definition works in place of a plant id
    adapter.load(saved, spec, adapter.features(spec))
    adapter.load(saved, POLY, adapter.features(spec))


@pytest.mark.parametrize("model_name", list(ADAPTERS))
def test_same_seed_same_predictions(
    model_name: str, frames: dict[str, pd.DataFrame], fake_specs: Any
) -> None:
    adapter, frame, spec = ADAPTERS[model_name], frames["poly"], fake_specs["poly"]
    first = adapter.predict(adapter.fit(adapter.make(spec, 7), frame), frame)
    again = adapter.predict(adapter.fit(adapter.make(spec, 7), frame), frame)
    other = adapter.predict(adapter.fit(adapter.make(spec, 8), frame), frame)
    np.testing.assert_array_equal(first, again)
    assert not np.array_equal(first, other)


@pytest.mark.parametrize("model_name", list(ADAPTERS))
def test_predict_before_fit_is_refused(
    model_name: str, frames: dict[str, pd.DataFrame], fake_specs: Any
) -> None:
    adapter = ADAPTERS[model_name]
    with pytest.raises(RuntimeError, match="not fitted"):
        adapter.predict(adapter.make(fake_specs["poly"], 0), frames["poly"])


@pytest.mark.parametrize("model_name", list(ADAPTERS))
def test_damaged_or_foreign_artifacts_are_one_line_errors(
    model_name: str, toy_store: Path, tmp_path: Path
) -> None:
    adapter = ADAPTERS[model_name]
    with pytest.raises(ArtifactError, match="no model.json"):
        adapter.load(tmp_path / "empty", None, None)
    damaged = _toy_model(toy_store, model_name, tmp_path / "m")
    (damaged / WEIGHTS[model_name]).write_bytes(b"not a model")
    with pytest.raises(ArtifactError) as info:
        adapter.load(damaged, None, None)
    assert "\n" not in str(info.value)
    other = "aae" if model_name != "aae" else "critic"
    foreign = _toy_model(toy_store, other, tmp_path / "foreign")
    with pytest.raises(ArtifactError, match=f"not a '{model_name}' model"):
        adapter.load(foreign, None, None)
