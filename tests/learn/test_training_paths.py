"""The faster training paths give the models of the former ones, bit for bit.

- the AAE's lean loop against the module-call reference (``hoflon_cli/learn/aae_train.py``; it
  calls torch's kernels directly, so a torch upgrade that changes either shows up here);
- IQL's training predictions from XGBoost's cache against walking the trees again;
- XGBoost boosters trained on one thread or two.

All on the fake datasets of ``tests/learn/conftest.py``.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from hoflon_cli.config import load_config
from hoflon_cli.learn.aae import AAEConfig, train_aae
from hoflon_cli.learn.aae_train import train_networks
from hoflon_cli.learn.critic import BoosterConfig, booster_predict, fit_booster
from hoflon_cli.learn.iql import IQLConfig, train_iql
from hoflon_cli.plants import get_plant

SETTINGS = {
    "code": {},
    # batch-norm, WGAN-GP and early stopping on 2 of the 6 training runs: 4 runs of 40 rows are
    # fitted, 160 = 159 + 1, a one-row last batch that batch-norm cannot train on
    "paper": {"adam_beta1": 0.5, "patience": 2, "validation_runs": 2, "batch_size": 159},
}


@pytest.mark.parametrize("variant", ["code", "paper"])
def test_lean_and_reference_loops_give_identical_models(
    variant: str, fake_frame: Any, fake_specs: Any
) -> None:
    import torch

    config = AAEConfig(
        variant=variant,
        epochs=6,
        batch_size=64,
        learning_rate=1e-3,
        disc_learning_rate=1e-3,
        holdout_runs=2,
    )
    config = replace(config, **SETTINGS[variant])
    frame, spec = fake_frame("poly", n_runs=8, n_steps=40), fake_specs["poly"]
    lean, lean_metrics = train_aae(frame, spec, config, seed=4, loop="lean")
    reference, metrics = train_aae(frame, spec, config, seed=4, loop="modules")
    first, second = lean.networks_.state_dict(), reference.networks_.state_dict()
    assert list(first) == list(second)
    for name in first:
        assert torch.equal(first[name], second[name]), name
    assert lean.history_ == reference.history_
    lean_metrics.pop("train_seconds"), metrics.pop("train_seconds")
    assert lean_metrics == metrics
    if variant == "paper":
        assert "best_epoch" in lean.history_


def test_an_unknown_loop_is_refused() -> None:
    with pytest.raises(ValueError, match="loop"):
        train_networks(None, None, None, None, AAEConfig(), "gan", loop="compiled")  # type: ignore[arg-type]


def _bytes(booster: Any) -> bytes:
    return bytes(booster.save_raw("ubj"))


@pytest.mark.parametrize("plant", ["poly", "paper"])
def test_iql_predictions_from_the_training_cache_give_the_same_model(
    plant: str, fake_frame: Any, fake_specs: Any
) -> None:
    config = load_config(IQLConfig, get_plant(plant), "iql", profile="small")
    sampled = replace(config.v, subsample=0.8, n_estimators=20)
    config = replace(config, n_outer=2, n_irls=2, v=sampled, q=replace(config.q, subsample=0.8))
    frame, spec = fake_frame(plant, n_runs=6, n_steps=30), fake_specs[plant]
    cached, cached_metrics = train_iql(frame, spec, config, seed=2)
    walked, metrics = train_iql(frame, spec, config, seed=2, training_predictions="trees")
    for a, b in zip(
        [cached.q_booster_, cached.v_booster_, *cached.policy_boosters_],
        [walked.q_booster_, walked.v_booster_, *walked.policy_boosters_],
        strict=True,
    ):
        assert _bytes(a) == _bytes(b)
    cached_metrics.pop("train_seconds"), metrics.pop("train_seconds")
    assert cached_metrics == metrics
    with pytest.raises(ValueError, match="training_predictions"):
        train_iql(frame, spec, config, training_predictions="guess")  # type: ignore[arg-type]


def test_boosters_do_not_depend_on_the_thread_count(fake_frame: Any, fake_specs: Any) -> None:
    frame, spec = fake_frame("paper", n_runs=6, n_steps=30), fake_specs["paper"]
    X = frame[list(spec.critic_features)].to_numpy()
    y = frame["reward"].to_numpy()
    config = BoosterConfig(n_estimators=25, max_depth=6, subsample=0.8, colsample_bytree=0.8)
    one, two = (fit_booster(X, y, config, seed=5, n_jobs=n) for n in (1, 2))
    assert _bytes(one) == _bytes(two)
    np.testing.assert_array_equal(booster_predict(one, X), booster_predict(two, X))
    coarse = fit_booster(X, y, replace(config, max_bin=16), seed=5, n_jobs=1)
    assert _bytes(coarse) != _bytes(one)  # max_bin reaches XGBoost
