"""The sparse-GP critic: its posterior is the SGPR one, and with every row inducing the exact GP's.

The posterior is computed by the project in NumPy from the hyper-parameters GPyTorch fits, so
it is checked against scikit-learn's dense GP with the same kernel (every training row an
inducing input) and against the textbook DTC formulas (fewer inducing inputs); then training,
storage, determinism and the controller's μ − κσ.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hoflon_cli.config import load_config
from hoflon_cli.control.config import ControlConfig
from hoflon_cli.control.decision import DecisionMaker
from hoflon_cli.control.objective import Objective
from hoflon_cli.errors import ConfigError
from hoflon_cli.learn.critic import CriticConfig, SparseGPConfig
from hoflon_cli.learn.critics import load_critic, train_any_critic
from hoflon_cli.learn.sgp import SparseGPCritic, matern52
from hoflon_cli.plants import get_plant
from tests.control.test_trees import _recorded


def _problem(n: int = 60, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    X = rng.uniform(-1, 1, (n, 3))
    return X, np.sin(3 * X[:, 0]) + X[:, 1] ** 2 + 0.05 * rng.normal(size=n)


def _fit(X: np.ndarray, y: np.ndarray, inducing: int, iterations: int = 40) -> SparseGPCritic:
    config = CriticConfig(model="sparse-gp", gp=SparseGPConfig(inducing, iterations))
    return SparseGPCritic(["a", "b", "c"], "toy", config, 0).fit(X, y)


def _scaled(critic: SparseGPCritic, X: np.ndarray) -> np.ndarray:
    return (X - critic.x_mean_) / critic.x_std_


def test_every_row_inducing_gives_the_dense_gp() -> None:
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import ConstantKernel, Matern

    X, y = _problem()
    critic = _fit(X, y, inducing=len(X))
    assert len(critic.inducing_) == len(X)
    kernel = ConstantKernel(critic.outputscale_, "fixed") * Matern(
        critic.lengthscale_, "fixed", nu=2.5
    )
    dense = GaussianProcessRegressor(kernel, alpha=critic.noise_, optimizer=None)
    dense.fit(_scaled(critic, X), (y - critic.y_mean_) / critic.y_std_)
    test = np.random.default_rng(1).uniform(-1.2, 1.2, (25, 3))
    mean, std = dense.predict(_scaled(critic, test), return_std=True)
    got_mean, got_std = critic.predict_mean_std(test)
    np.testing.assert_allclose(got_mean, critic.y_mean_ + critic.y_std_ * mean, atol=1e-4)
    np.testing.assert_allclose(got_std, critic.y_std_ * std, atol=1e-4)


def test_fewer_inducing_inputs_give_the_dtc_posterior() -> None:
    X, y = _problem(80, seed=2)
    critic = _fit(X, y, inducing=12)
    z, ls, s2, noise = critic.inducing_, critic.lengthscale_, critic.outputscale_, critic.noise_
    x, t = _scaled(critic, X), (y - critic.y_mean_) / critic.y_std_
    test = _scaled(critic, np.random.default_rng(3).uniform(-1, 1, (15, 3)))
    k_zz = matern52(z, z, ls, s2) + 1e-6 * s2 * np.eye(len(z))
    k_zx, k_sz = matern52(z, x, ls, s2), matern52(test, z, ls, s2)
    sigma = np.linalg.inv(k_zz + k_zx @ k_zx.T / noise)  # the textbook (unstable) form
    mean = k_sz @ sigma @ k_zx @ t / noise
    var = s2 - np.einsum("ij,ji->i", k_sz, np.linalg.solve(k_zz, k_sz.T))
    var += np.einsum("ij,ji->i", k_sz, sigma @ k_sz.T)
    got_mean, got_std = critic.predict_mean_std(test * critic.x_std_ + critic.x_mean_)
    np.testing.assert_allclose(got_mean, critic.y_mean_ + critic.y_std_ * mean, atol=1e-6)
    np.testing.assert_allclose(got_std, critic.y_std_ * np.sqrt(var), atol=1e-6)
    assert critic.noise_ > 0 and np.all(critic.lengthscale_ > 0)


def test_training_is_seeded_scored_on_held_out_runs_and_round_trips(
    fake_frame: Any, fake_specs: Any, tmp_path: Path
) -> None:
    frame, spec = fake_frame("poly"), fake_specs["poly"]
    config = CriticConfig(
        model="sparse-gp", holdout_runs=2, gp=SparseGPConfig(inducing=40, iterations=30)
    )
    ticks: list[int] = []
    critic, metrics = train_any_critic(
        frame, spec, config, seed=4, progress=lambda i, **_: ticks.append(i)
    )
    assert isinstance(critic, SparseGPCritic) and ticks == list(range(1, 31))
    assert metrics["r2_holdout_runs"] > 0.5 and metrics["holdout_run_ids"] == [6, 7]
    assert 0.0 <= metrics["coverage95_latent_holdout_runs"] <= metrics["coverage95_holdout_runs"]
    critic.save(tmp_path / "a")
    again, _ = train_any_critic(frame, spec, config, seed=4)
    again.save(tmp_path / "b")
    for path in sorted((tmp_path / "a").glob("gp_*.npy")):
        assert path.read_bytes() == (tmp_path / "b" / path.name).read_bytes(), path.name
    loaded = load_critic(tmp_path / "a", plant=spec.id, features=spec.critic_features)
    assert isinstance(loaded, SparseGPCritic)
    X = frame[list(spec.critic_features)].to_numpy()
    for got, want in zip(loaded.predict_mean_std(X), critic.predict_mean_std(X), strict=True):
        np.testing.assert_array_equal(got, want)


def test_the_controller_scores_mean_minus_kappa_std(fake_frame: Any, toy: Any) -> None:
    plant = toy["poly"].plant
    spec = plant.spec
    frame = toy["poly"].frame
    config = CriticConfig(
        model="sparse-gp", holdout_runs=2, gp=SparseGPConfig(inducing=30, iterations=10)
    )
    critic, _ = train_any_critic(frame, spec, config, seed=0)
    rows = frame[list(spec.critic_features)].to_numpy()[:50]
    mean, std = critic.predict_mean_std(rows)
    assert std.min() > 0
    for kappa in (0.0, 2.0):
        objective = Objective(spec, critic, toy["poly"].aae, kappa=kappa)
        assert objective.trees is None  # no trees: candidates go to predict_mean_std
        np.testing.assert_array_equal(objective.q_hat(rows), mean - kappa * std)
    settings = replace(load_config(ControlConfig, plant, "control", profile="small"), kappa=3.0)
    decision = DecisionMaker(plant, critic, toy["poly"].aae, settings).decide(
        _recorded(toy, "poly", np.array([1, 12]))
    )
    assert np.all(np.isfinite(decision.actions))
    assert np.all((decision.actions >= spec.action_low) & (decision.actions <= spec.action_high))


def test_bad_gp_settings_are_refused(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="members"):
        CriticConfig(model="sparse-gp", members=3)
    with pytest.raises(ConfigError, match="model"):
        CriticConfig(model="forest")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="inducing"):
        SparseGPConfig(inducing=0)
    path = tmp_path / "bad.toml"
    path.write_text('[critic]\nmodel = "sparse-gp"\n[critic.gp]\nknots = 3\n')
    with pytest.raises(ConfigError, match="knots"):
        load_config(CriticConfig, get_plant("poly"), "critic", path=path)
