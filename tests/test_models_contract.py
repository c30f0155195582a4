"""One contract, run over every learned model: fit -> predict -> save -> load -> same predictions.

Also: loading refuses another plant or feature spec, a seed fixes the result (XGBoost and
torch), fitted state ends in ``_``, and damaged files are one-line ArtifactErrors.

The fake datasets here have exactly the dataset columns of SPEC 2.5 / 3.5 and come from a
toy closed loop (stable linear plant, PI loops with per-run gains), so the learned models have
structure to find; ``test_learn_train`` imports them.
"""

from __future__ import annotations

import json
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

# ------------------------------------------------------------------------- fake plants / data


@dataclass(frozen=True)
class FakeSpec:
    """The PlantSpec attributes the learners read, plus what the toy data generator needs."""

    id: str
    short: str
    observations: tuple[str, ...]
    errors: tuple[str, ...]
    tracked: tuple[str, ...]
    integrators: tuple[str, ...]
    actions: tuple[str, ...]
    low: tuple[float, ...]
    high: tuple[float, ...]
    nominal: tuple[float, ...]
    loop_of_action: tuple[int, ...]  # which error drives each action
    extra: tuple[str, ...] = ()  # further logged columns (paper: err_metric)
    dt_min: float = 30.0

    @property
    def columns(self) -> tuple[str, ...]:
        return (
            ("run_id", "step", "time_min")
            + self.observations
            + self.errors
            + self.extra
            + self.integrators
            + self.actions
            + ("reward",)
        )

    @property
    def critic_features(self) -> tuple[str, ...]:
        return self.observations + self.errors + self.integrators + self.actions

    @property
    def state_features(self) -> tuple[str, ...]:
        return self.observations + self.errors + self.integrators

    @property
    def aae_features(self) -> tuple[str, ...]:
        if self.short == "poly":
            return self.observations + self.errors + self.actions
        return self.critic_features

    @property
    def aae_features_with_integrators(self) -> tuple[str, ...]:
        return self.critic_features

    @property
    def action_low(self) -> np.ndarray:
        return np.asarray(self.low)

    @property
    def action_high(self) -> np.ndarray:
        return np.asarray(self.high)


POLY = FakeSpec(
    id="polymerization-cstr",
    short="poly",
    observations=("M", "I", "R", "P", "T"),
    errors=("err_P", "err_T"),
    tracked=("P", "T"),
    integrators=("int_err_P", "int_err_T"),
    actions=("u_I", "u_Tc"),
    low=(0.0, 0.0),
    high=(1.0, 1.0),
    nominal=(0.3, 0.535),
    loop_of_action=(0, 1),
)

PAPER = FakeSpec(
    id="paper-machine",
    short="paper",
    observations=("Y1", "Y2", "Y3"),
    errors=("e1", "e2", "e3"),
    tracked=("Y1", "Y2", "Y3"),
    integrators=("int1", "int2", "int3", "int4"),
    actions=("U1", "U2", "U3", "U4"),
    low=(-1.0, -1.0, -1.0, -1.0),
    high=(1.0, 1.0, 1.0, 1.0),
    nominal=(0.0, 0.0, 0.0, 0.5),
    loop_of_action=(0, 1, 2, 0),
    extra=("err_metric",),
    dt_min=0.5,
)

SPECS = {"poly": POLY, "paper": PAPER}


def make_fake_dataset(
    spec: FakeSpec, n_runs: int = 8, n_steps: int = 40, seed: int = 0
) -> pd.DataFrame:
    """A toy closed-loop dataset with exactly ``spec.columns``, all runs in lockstep.

    Observations relax towards set-point 1 (tracked) driven by the actions through a fixed
    random gain matrix; each action is a clipped PI law on its loop's error with a per-run gain;
    the reward is −50·Σ e² plus a proximity bonus, as in the real plants' shape.
    """
    rng = np.random.default_rng(seed)
    n_obs, n_act = len(spec.observations), len(spec.actions)
    tracked = [spec.observations.index(name) for name in spec.tracked]
    gains = rng.uniform(0.3, 1.0, size=(n_runs, n_act))
    coupling = rng.normal(0.0, 0.3, size=(n_act, n_obs))
    for j, loop in enumerate(spec.loop_of_action):
        coupling[j, tracked[loop]] = 0.6
    y = rng.uniform(-0.2, 0.2, size=(n_runs, n_obs))
    integrator = np.zeros((n_runs, len(spec.integrators)))
    low, high, nominal = np.asarray(spec.low), np.asarray(spec.high), np.asarray(spec.nominal)
    blocks = []
    for k in range(n_steps):
        measured = y + rng.normal(0.0, 0.01, size=y.shape)
        errors = 1.0 - measured[:, tracked]
        loop_errors = errors[:, list(spec.loop_of_action)]
        integrator[:, :n_act] += 0.1 * loop_errors
        actions = np.clip(nominal + gains * (loop_errors + 0.2 * integrator[:, :n_act]), low, high)
        metric = (errors**2).sum(axis=1)
        reward = 50.0 * (-metric + np.exp(-metric / 0.05))
        block = {"run_id": np.arange(n_runs), "step": np.full(n_runs, k)}
        block["time_min"] = np.full(n_runs, (k + 1) * spec.dt_min)
        for i, name in enumerate(spec.observations):
            block[name] = measured[:, i]
        for i, name in enumerate(spec.errors):
            block[name] = errors[:, i]
        if spec.extra:
            block["err_metric"] = metric
        for i, name in enumerate(spec.integrators):
            block[name] = integrator[:, i].copy()
        for i, name in enumerate(spec.actions):
            block[name] = actions[:, i]
        block["reward"] = reward
        blocks.append(pd.DataFrame(block))
        y = 0.8 * y + 0.2 * (actions - nominal) @ coupling * 3.0 + 0.2 * 0.5
    frame = pd.concat(blocks).sort_values(["run_id", "step"], kind="stable")
    frame = frame.reset_index(drop=True)[list(spec.columns)]
    frame["run_id"] = frame["run_id"].astype(np.int64)
    frame["step"] = frame["step"].astype(np.int64)
    return frame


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
            load_config(CriticConfig, spec.short, "critic", profile="small"),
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
            load_config(AAEConfig, spec.short, "aae", profile="small"),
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
            _sampled(load_config(IQLConfig, spec.short, "iql", profile="small")),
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
def frames() -> dict[str, pd.DataFrame]:
    return {short: make_fake_dataset(spec, n_runs=6, n_steps=30) for short, spec in SPECS.items()}


CASES = [(model, plant) for model in ADAPTERS for plant in SPECS]


@pytest.mark.parametrize(("model_name", "plant"), CASES)
def test_fit_predict_save_load_gives_identical_predictions(
    model_name: str, plant: str, frames: dict[str, pd.DataFrame], tmp_path: Path
) -> None:
    adapter, spec, frame = ADAPTERS[model_name], SPECS[plant], frames[plant]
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
def test_load_refuses_other_plant_or_features(
    model_name: str, frames: dict[str, pd.DataFrame], tmp_path: Path
) -> None:
    adapter = ADAPTERS[model_name]
    model = adapter.fit(adapter.make(POLY, 0), frames["poly"])
    model.save(tmp_path)
    with pytest.raises(ArtifactError, match="plant 'polymerization-cstr', not 'paper-machine'"):
        adapter.load(tmp_path, "paper-machine", None)
    with pytest.raises(ArtifactError, match="trained on features"):
        adapter.load(tmp_path, POLY.id, tuple(reversed(adapter.features(POLY))))
    # a spec object works in place of a plant id
    adapter.load(tmp_path, POLY, adapter.features(POLY))


@pytest.mark.parametrize("model_name", list(ADAPTERS))
def test_same_seed_same_predictions(model_name: str, frames: dict[str, pd.DataFrame]) -> None:
    adapter, frame = ADAPTERS[model_name], frames["poly"]
    first = adapter.predict(adapter.fit(adapter.make(POLY, 7), frame), frame)
    again = adapter.predict(adapter.fit(adapter.make(POLY, 7), frame), frame)
    other = adapter.predict(adapter.fit(adapter.make(POLY, 8), frame), frame)
    np.testing.assert_array_equal(first, again)
    assert not np.array_equal(first, other)


@pytest.mark.parametrize("model_name", list(ADAPTERS))
def test_predict_before_fit_is_refused(model_name: str, frames: dict[str, pd.DataFrame]) -> None:
    adapter = ADAPTERS[model_name]
    with pytest.raises(RuntimeError, match="not fitted"):
        adapter.predict(adapter.make(POLY, 0), frames["poly"])


@pytest.mark.parametrize("model_name", list(ADAPTERS))
def test_damaged_or_foreign_artifacts_are_one_line_errors(
    model_name: str, frames: dict[str, pd.DataFrame], tmp_path: Path
) -> None:
    adapter = ADAPTERS[model_name]
    with pytest.raises(ArtifactError, match="no model.json"):
        adapter.load(tmp_path / "empty", None, None)
    model = adapter.fit(adapter.make(POLY, 0), frames["poly"])
    files = model.save(tmp_path / "m")
    weights = next(f for f in files if Path(f).name != "model.json")
    Path(weights).write_bytes(b"not a model")
    with pytest.raises(ArtifactError) as info:
        adapter.load(tmp_path / "m", None, None)
    assert "\n" not in str(info.value)
    other = "aae" if model_name != "aae" else "critic"
    foreign = ADAPTERS[other].fit(ADAPTERS[other].make(POLY, 0), frames["poly"])
    foreign.save(tmp_path / "foreign")
    with pytest.raises(ArtifactError, match=f"not a '{model_name}' model"):
        adapter.load(tmp_path / "foreign", None, None)
