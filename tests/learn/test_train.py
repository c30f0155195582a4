"""Training jobs (small profile): metrics, splits, options, scalers, figures, saved files.

Tests of training itself (hold-out metrics, progress, options, scalers fitted on the training
runs) fit on the fake datasets of ``tests/learn/conftest.py``; tests that only need *some*
trained model (prediction interfaces, figures, saved files) use the session ``toy`` models.
"""

from __future__ import annotations

import json
import warnings
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from hoflon_cli.config import load_config
from hoflon_cli.errors import ArtifactError, DatasetError
from hoflon_cli.learn.aae import AAEConfig, AdversarialAutoencoder, architecture, train_aae
from hoflon_cli.learn.critic import CriticConfig, QCritic, train_critic
from hoflon_cli.learn.features import (
    minmax_scaler,
    r2_score,
    scaler_from_dict,
    scaler_to_dict,
    split_runs,
)
from hoflon_cli.learn.iql import IQLConfig, iql_stage_count, train_iql
from hoflon_cli.learn.returns import discounted_returns
from hoflon_cli.plants import get_plant
from hoflon_cli.report.figures import (
    critic_surface,
    critic_surface_figure,
    reconstruction_figure,
    representative_state,
    save_figure,
)


@pytest.fixture(scope="module")
def frames(fake_frame: Any) -> dict[str, pd.DataFrame]:
    return {short: fake_frame(short, n_runs=8, n_steps=40) for short in ("poly", "paper")}


@pytest.fixture(scope="module")
def specs(fake_specs: Any) -> dict[str, Any]:
    return fake_specs


NAN = float("nan")


def small(cls: type, section: str, plant: str = "poly"):  # noqa: ANN201 - any config class
    return load_config(cls, get_plant(plant), section, profile="small")


# ------------------------------------------------------------------------------ splits/scalers


def test_split_holds_out_the_last_runs() -> None:
    run_ids = np.repeat([0, 1, 2, 3, 4, 5], 3)
    split = split_runs(run_ids, holdout_runs=2)
    assert split.test_runs == (4, 5) and split.train_runs == (0, 1, 2, 3)
    np.testing.assert_array_equal(split.test, run_ids >= 4)
    assert split_runs(run_ids, holdout_fraction=0.2).test_runs == (4, 5)  # ceil(1.2) = 2
    with pytest.raises(DatasetError, match="dataset has 6 runs; holding out 6"):
        split_runs(run_ids, holdout_runs=6)


def test_minmax_scaler_maps_range_to_minus_one_one_and_back() -> None:
    from sklearn.preprocessing import MinMaxScaler

    X = np.array([[0.0, 5.0, 2.0], [10.0, 7.0, 2.0], [5.0, 6.0, 2.0]])
    scaler = minmax_scaler((-1.0, 1.0)).fit(X)
    assert isinstance(scaler, MinMaxScaler) and scaler.feature_range == (-1.0, 1.0)
    # a constant feature maps to the range's low end (scikit-learn treats a zero range as 1)
    np.testing.assert_allclose(scaler.transform(X), [[-1, -1, -1], [1, 1, -1], [0, 0, -1]])
    np.testing.assert_allclose(scaler.inverse_transform(scaler.transform(X)), X)
    np.testing.assert_allclose(scaler.scale_, [0.2, 1.0, 2.0])


def test_scaler_json_round_trips_a_fitted_scikit_learn_scaler_exactly() -> None:
    from sklearn.preprocessing import MinMaxScaler

    rng = np.random.default_rng(0)
    X = np.column_stack([rng.normal(300, 40, 200), rng.uniform(-1e-6, 3e-6, 200), np.full(200, 7)])
    Y = rng.normal(0, 1, (50, 3)) * X.std(axis=0) + X.mean(axis=0)  # other rows, out of range too
    for feature_range in ((-1.0, 1.0), (0.0, 1.0)):
        fitted = MinMaxScaler(feature_range=feature_range).fit(X)
        data = scaler_to_dict(fitted)
        # the documented layout: the range and the per-feature min and max seen in fit
        assert data == {
            "kind": "minmax",
            "feature_range": list(feature_range),
            "data_min": X.min(axis=0).tolist(),
            "data_max": X.max(axis=0).tolist(),
        }
        again = scaler_from_dict(json.loads(json.dumps(data)))
        assert isinstance(again, MinMaxScaler) and again.feature_range == feature_range
        for name in ("scale_", "min_", "data_min_", "data_max_", "data_range_"):
            np.testing.assert_array_equal(getattr(again, name), getattr(fitted, name), name)
        for rows in (X, Y):  # the same bits, both ways
            np.testing.assert_array_equal(again.transform(rows), fitted.transform(rows))
            np.testing.assert_array_equal(
                again.inverse_transform(rows), fitted.inverse_transform(rows)
            )


@pytest.mark.parametrize(
    ("data", "match"),
    [
        ({"kind": "standard", "mean": [0.0], "scale": [1.0]}, "unknown scaler kind 'standard'"),
        ({"feature_range": [-1, 1], "data_min": [0.0], "data_max": [1.0]}, "unknown scaler kind"),
        ({"kind": "minmax", "data_min": [0.0], "data_max": [1.0]}, "malformed scaler"),
        ({"kind": "minmax", "feature_range": [-1, 1], "data_min": [0.0]}, "malformed scaler"),
        (
            {"kind": "minmax", "feature_range": [-1, 1], "data_min": ["a"], "data_max": [1.0]},
            "malformed scaler",
        ),
        (
            {"kind": "minmax", "feature_range": [-1, 1], "data_min": [0.0], "data_max": [1, 2]},
            "malformed scaler",
        ),
        (
            {"kind": "minmax", "feature_range": 3, "data_min": [0.0], "data_max": [1.0]},
            "malformed scaler",
        ),
        (
            {"kind": "minmax", "feature_range": [1, -1], "data_min": [0.0], "data_max": [1.0]},
            "malformed scaler: feature_range",
        ),
        (
            {"kind": "minmax", "feature_range": [0, 1, 2], "data_min": [0.0], "data_max": [1.0]},
            "malformed scaler: feature_range",
        ),
        (
            {"kind": "minmax", "feature_range": [-1, 1], "data_min": [2.0], "data_max": [1.0]},
            "min <= max",
        ),
        (
            {"kind": "minmax", "feature_range": [-1, 1], "data_min": [NAN], "data_max": [1.0]},
            "must be finite",
        ),
        ({"kind": "minmax", "feature_range": [-1, 1], "data_min": [], "data_max": []}, "shape"),
        (["minmax", [-1, 1]], "expected a JSON object, got list"),
    ],
)
def test_malformed_or_unknown_scaler_json_is_an_artifact_error(data: dict, match: str) -> None:
    with pytest.raises(ArtifactError, match=match):
        scaler_from_dict(data)


def test_r2_score_by_hand_and_nan_for_a_constant_target() -> None:
    # y = [1, 2, 3], ŷ = [1, 2, 4]: 1 − 1/2 = 0.5
    assert r2_score(np.array([1.0, 2.0, 3.0]), np.array([1.0, 2.0, 4.0])) == pytest.approx(0.5)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # and without a RuntimeWarning from the division
        assert np.isnan(r2_score(np.full(4, 2.0), np.array([2.0, 2.0, 2.0, 2.1])))
        assert np.isnan(r2_score(np.full(4, 2.0), np.full(4, 2.0)))  # even a perfect fit


# ------------------------------------------------------------------------------------- critic


def test_train_critic_scores_whole_held_out_runs(
    frames: dict[str, pd.DataFrame], specs: dict[str, Any]
) -> None:
    frame = frames["poly"]
    ticks: list[int] = []
    config = replace(small(CriticConfig, "critic"), row_split_r2=True)
    critic, metrics = train_critic(frame, specs["poly"], config, seed=0, progress=ticks.append)
    assert ticks == list(range(1, config.n_estimators + 1))
    assert metrics["holdout_run_ids"] == [6, 7]
    assert metrics["n_train_rows"] == 6 * 40 and metrics["n_test_rows"] == 2 * 40
    assert metrics["r2_holdout_runs"] > 0.5
    assert metrics["r2_train"] >= metrics["r2_holdout_runs"]
    assert "r2_random_rows_leaky" in metrics
    # the return statistics describe the training runs' returns only
    returns = discounted_returns(frame["reward"].to_numpy(), frame["run_id"].to_numpy(), 0.9)
    assert critic.return_stats_["std"] == pytest.approx(returns[frame["run_id"] < 6].std())
    assert set(critic.return_stats_) >= {"mean", "std", "p05", "p95"}


def test_critic_predict_accepts_frames_and_arrays(toy: Any) -> None:
    frame, critic, spec = toy["paper"].frame, toy["paper"].critic, toy["paper"].plant.spec
    shuffled = frame[list(reversed(frame.columns))]  # columns picked by name
    matrix = frame[list(spec.critic_features)].to_numpy()
    np.testing.assert_array_equal(critic.predict(shuffled), critic.predict(matrix))
    with pytest.raises(ValueError, match="shape"):
        critic.predict(matrix[:, :-1])
    with pytest.raises(DatasetError, match="no column 'U4'"):
        train_critic(frame.drop(columns="U4"), spec, small(CriticConfig, "critic", "paper"))


# ---------------------------------------------------------------------------------------- AAE


def test_train_aae_reports_test_mse_and_calls_progress(
    frames: dict[str, pd.DataFrame], specs: dict[str, Any]
) -> None:
    spec = specs["poly"]
    calls: list[tuple[int, dict]] = []
    config = small(AAEConfig, "aae")
    model, metrics = train_aae(
        frames["poly"], spec, config, seed=1, progress=lambda e, **f: calls.append((e, f))
    )
    assert [e for e, _ in calls] == list(range(1, config.epochs + 1))
    assert set(calls[0][1]) == {"recon_loss", "adv_loss", "disc_loss"}
    assert metrics["epochs_run"] == config.epochs
    assert metrics["holdout_run_ids"] == [6, 7]
    assert metrics["features"] == list(spec.aae_features)
    assert np.isfinite(metrics["test_mse"]) and metrics["test_mse"] > 0
    # the scaler is fitted on the training runs only: they span exactly [-1, 1]
    train = frames["poly"][frames["poly"]["run_id"] < 6][list(spec.aae_features)].to_numpy()
    scaled = model.scaler_.transform(train)
    np.testing.assert_allclose(scaled.min(axis=0), -1.0)
    np.testing.assert_allclose(scaled.max(axis=0), 1.0)


def test_reconstruction_error_spaces(toy: Any) -> None:
    model, spec = toy["poly"].aae, toy["poly"].plant.spec
    X = toy["poly"].frame[list(spec.aae_features)].to_numpy()[:50]
    recon = model.reconstruct(X)
    np.testing.assert_allclose(
        model.reconstruction_error(X, "raw"), np.mean((recon - X) ** 2, axis=1), rtol=1e-10
    )
    # raw errors are scaled errors divided by each feature's min-max slope
    scaled_err = model.scaler_.transform(recon) - model.scaler_.transform(X)
    np.testing.assert_allclose(
        model.reconstruction_error(X, "scaled"), np.mean(scaled_err**2, axis=1), rtol=1e-5
    )
    # default space comes from the config (poly: raw); batches equal row by row
    np.testing.assert_array_equal(
        model.reconstruction_error(X), model.reconstruction_error(X, "raw")
    )
    one_by_one = np.concatenate([model.reconstruction_error(X[i : i + 1]) for i in range(5)])
    np.testing.assert_allclose(one_by_one, model.reconstruction_error(X)[:5], rtol=1e-6)
    with pytest.raises(ValueError, match="space"):
        model.reconstruction_error(X, "latent")  # type: ignore[arg-type]


def test_aae_learns_with_a_larger_learning_rate(
    frames: dict[str, pd.DataFrame], specs: dict[str, Any]
) -> None:
    config = replace(small(AAEConfig, "aae"), epochs=40, learning_rate=3e-3)
    model, metrics = train_aae(frames["poly"], specs["poly"], config, seed=0)
    history = model.history_["recon_loss"]
    assert history[-1] < 0.5 * history[0]
    assert metrics["test_mse"] < 0.1


def test_aae_options_integrators_and_paper_variant(
    frames: dict[str, pd.DataFrame], specs: dict[str, Any]
) -> None:
    spec = specs["poly"]
    config = replace(
        small(AAEConfig, "aae"),
        features="with_integrators",
        variant="paper",
        adam_beta1=0.5,
        epochs=30,
        patience=2,
        validation_runs=1,
    )
    model, metrics = train_aae(frames["poly"], spec, config, seed=0)
    assert model.features == spec.aae_features_with_integrators
    assert model.architecture_["adversary"] == "wgan-gp"
    assert model.architecture_["encoder"]["sizes"] == [11, 64, 32, 4]
    assert model.architecture_["encoder"]["batch_norm"] is True
    assert "val_loss" in model.history_
    stopped = metrics["epochs_run"]
    assert stopped == config.epochs or stopped - metrics["best_epoch"] == config.patience
    # the tanh decoder output keeps reconstructions inside the scaled box
    X = frames["poly"][list(model.features)].to_numpy()
    _, _, recon = model._scaled_reconstruction(X)
    assert np.abs(recon).max() <= 1.0


def test_code_architecture_is_the_spec_one() -> None:
    arch = architecture("code", 9)
    assert arch["encoder"]["sizes"] == [9, 64, 16, 4] and arch["encoder"]["hidden"] == "tanh"
    assert arch["decoder"]["sizes"] == [4, 16, 64, 9] and arch["decoder"]["output"] == "linear"
    assert arch["discriminator"]["sizes"] == [4, 32, 16, 1]
    assert arch["discriminator"]["slope"] == 0.2 and arch["adversary"] == "gan"
    model = AdversarialAutoencoder(["a", "b"], "x", AAEConfig(epochs=0), random_state=0)
    model.fit(np.random.default_rng(0).normal(size=(10, 2)))
    for name, net in model.networks_.items():
        for layer in net:
            if isinstance(layer, __import__("torch").nn.Linear):
                assert float(layer.bias.detach().abs().max()) == 0.0, name  # zero biases at init


# ---------------------------------------------------------------------------------------- IQL


@pytest.mark.parametrize("plant", ["poly", "paper"])
def test_train_iql_policy_r2_per_action_and_bounds(
    plant: str, frames: dict[str, pd.DataFrame], specs: dict[str, Any]
) -> None:
    spec, frame = specs[plant], frames[plant]
    config = small(IQLConfig, "iql", plant)
    config = replace(config, policy=replace(config.policy, n_estimators=40))
    stages: list[int] = []
    model, metrics = train_iql(
        frame, spec, config, seed=0, progress=lambda i, **f: stages.append(i)
    )
    assert stages == list(range(1, iql_stage_count(config, len(spec.actions)) + 1))
    assert list(metrics["policy_r2_holdout"]) == list(spec.actions)
    r2 = list(metrics["policy_r2_holdout"].values())
    assert min(r2) > 0.0 and np.mean(r2) > 0.3  # better than the mean action, on unseen runs
    actions = model.predict_actions(frame)
    assert actions.shape == (len(frame), len(spec.actions))
    assert (actions >= spec.action_low).all() and (actions <= spec.action_high).all()
    narrow = model.predict_actions(
        frame, low=[0.4] * len(spec.actions), high=[0.6] * len(spec.actions)
    )
    assert narrow.min() >= 0.4 and narrow.max() <= 0.6
    assert 0 < metrics["effective_sample_fraction"] <= 1


def test_iql_awr_weights_move_the_policy_towards_high_advantage_actions(
    frames: dict[str, pd.DataFrame], specs: dict[str, Any]
) -> None:
    # a tiny temperature makes the weighted regression follow the best-advantage rows more
    frame, spec = frames["poly"], specs["poly"]
    base = small(IQLConfig, "iql")
    flat = replace(base, beta=1e9)  # w = exp(0) = 1 for every row: plain behaviour cloning
    model_flat, metrics_flat = train_iql(frame, spec, flat, seed=0)
    assert metrics_flat["weight_mean"] == pytest.approx(1.0)
    sharp = replace(base, beta=1e-2, w_max=1e3)
    _, metrics_sharp = train_iql(frame, spec, sharp, seed=0)
    assert metrics_sharp["effective_sample_fraction"] < metrics_flat["effective_sample_fraction"]


# ---------------------------------------------------------------------------------- figures


def test_critic_surface_figure(toy: Any, tmp_path: Path) -> None:
    frame, critic, spec = toy["poly"].frame, toy["poly"].critic, toy["poly"].plant.spec
    state = representative_state(frame, spec.critic_features, step=5)
    axis0, axis1, q = critic_surface(critic, state, ("u_I", "u_Tc"), (0, 0), (1, 1), n_grid=11)
    assert q.shape == (11, 11)
    row = np.array([[state[name] for name in spec.critic_features]])
    row[0, -2:] = (axis0[3], axis1[7])
    assert q[7, 3] == pytest.approx(critic.predict(row)[0])
    fig = critic_surface_figure(
        critic,
        state,
        data_actions=frame[["u_I", "u_Tc"]].to_numpy(),
        units={"u_I": "kg/h", "u_Tc": "K"},
        transforms={"u_I": lambda u: 2.5 * u, "u_Tc": lambda u: 280 + 120 * u},
        n_grid=11,
        title="critic",
    )
    ax = fig.axes[0]
    assert ax.get_xlabel() == "u_I [kg/h]" and ax.get_ylabel() == "u_Tc [K]"
    assert ax.get_xlim()[1] == pytest.approx(2.5, abs=0.2)  # physical axis from the transform
    assert any("data action range" in str(p.get_label()) for p in ax.patches)
    path = save_figure(fig, tmp_path / "surface.png")
    assert path.stat().st_size > 1000


@pytest.mark.parametrize("plant", ["poly", "paper"])
def test_reconstruction_figure(plant: str, toy: Any, tmp_path: Path) -> None:
    spec, frame, model = toy[plant].plant.spec, toy[plant].frame, toy[plant].aae
    run = frame[frame["run_id"] == frame["run_id"].max()]  # a held-out run
    first = spec.observation_names[0]
    fig = reconstruction_figure(model, run, units={first: "g/m2", "time_min": "min"})
    visible = [ax for ax in fig.axes if ax.get_visible()]
    assert model.features == spec.aae_features
    assert len(visible) == len(spec.aae_features)
    assert visible[0].get_ylabel() == f"{first} [g/m2]"
    assert visible[0].get_xlabel() == "time_min [min]"
    assert len(visible[0].lines) == 2
    assert save_figure(fig, tmp_path / "recon.png").stat().st_size > 1000


def test_saved_critic_json_carries_what_a_controller_needs(
    toy: Any, toy_store: Path, tmp_path: Path
) -> None:
    critic, spec = toy["poly"].critic, toy["poly"].plant.spec
    for directory in (toy_store / spec.id / "critic" / "v0001", tmp_path):  # trained, re-saved
        if directory == tmp_path:
            critic.save(tmp_path)
        meta = json.loads((directory / "model.json").read_text())
        assert meta["kind"] == "critic" and meta["config"]["gamma"] == 0.9
        assert meta["return_stats"]["std"] == pytest.approx(critic.return_stats_["std"])
        loaded = QCritic.load(directory, plant=spec.id, features=spec.critic_features)
        assert loaded.config == critic.config
        assert loaded.return_stats_ == critic.return_stats_
