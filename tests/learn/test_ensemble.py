"""The bootstrap critic ensemble: member 0 is the single critic, the others resample whole runs.

An ensemble of one member must be today's critic byte for byte; more members must be
reproducible for a seed, round-trip through their files, and report the hold-out R² of their
mean and the coverage of their 95 % intervals.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from hoflon_cli.config import load_config
from hoflon_cli.errors import ConfigError
from hoflon_cli.learn.critic import CriticConfig, QCritic, train_critic
from hoflon_cli.learn.critics import load_critic
from hoflon_cli.learn.ensemble import (
    CriticEnsemble,
    bootstrap_rows,
    interval_coverage,
    lower_bound,
    train_critic_ensemble,
)
from hoflon_cli.plants import get_plant


@pytest.fixture(scope="module")
def frame(fake_frame: Any) -> pd.DataFrame:
    return fake_frame("poly")


@pytest.fixture(scope="module")
def spec(fake_specs: Any) -> Any:
    return fake_specs["poly"]


def _config(members: int) -> CriticConfig:
    base = load_config(CriticConfig, get_plant("poly"), "critic", profile="small")
    return replace(base, members=members)


def _bytes(critic: QCritic) -> bytes:
    return bytes(critic.booster_.save_raw("ubj"))


def test_one_member_is_the_single_critic(frame: pd.DataFrame, spec: Any) -> None:
    single, metrics = train_critic(frame, spec, _config(1), seed=3)
    same, same_metrics = train_critic_ensemble(frame, spec, _config(1), seed=3)
    assert isinstance(same, QCritic)
    assert _bytes(same) == _bytes(single)
    assert {k: v for k, v in same_metrics.items() if k != "train_seconds"} == {
        k: v for k, v in metrics.items() if k != "train_seconds"
    }
    wrapped = CriticEnsemble([single])
    X = frame[list(spec.critic_features)].to_numpy()
    np.testing.assert_array_equal(wrapped.predict(X), single.predict(X))
    np.testing.assert_array_equal(wrapped.predict_std(X), np.zeros(len(X)))


def test_members_resample_whole_runs_reproducibly(
    frame: pd.DataFrame, spec: Any, tmp_path: Path
) -> None:
    ticks: list[int] = []
    config = _config(3)
    ensemble, metrics = train_critic_ensemble(frame, spec, config, seed=5, progress=ticks.append)
    again, _ = train_critic_ensemble(frame, spec, config, seed=5)
    single, _ = train_critic(frame, spec, config, seed=5)
    assert isinstance(ensemble, CriticEnsemble) and isinstance(again, CriticEnsemble)
    assert ticks == list(range(1, 3 * config.n_estimators + 1))
    first, *others = [_bytes(m) for m in ensemble.members]
    assert first == _bytes(single)  # member 0: every training run, the critic's own seed
    assert len({first, *others}) == 3  # the resampled members differ
    assert [_bytes(m) for m in again.members] == [first, *others]
    assert [m.random_state for m in ensemble.members] == [5, 6, 7]
    # the metrics of the mean and of the spread, on the whole held-out runs
    assert metrics["members"] == 3 and len(metrics["r2_holdout_runs_members"]) == 3
    assert metrics["r2_holdout_runs_member0"] == metrics["r2_holdout_runs_members"][0]
    assert 0.0 <= metrics["coverage95_holdout_runs"] <= 1.0
    assert metrics["sigma_holdout_mean"] > 0.0
    X = frame[list(spec.critic_features)].to_numpy()
    test = frame["run_id"].to_numpy() >= 6
    values = np.stack([m.predict(X[test]) for m in ensemble.members], axis=1)
    assert metrics["sigma_holdout_mean"] == pytest.approx(values.std(axis=1, ddof=1).mean())
    # saved beside member 0's files, loaded back with the same predictions
    ensemble.save(tmp_path / "critic")
    assert sorted(p.name for p in (tmp_path / "critic").iterdir()) == [
        "member_1.ubj",
        "member_2.ubj",
        "model.json",
        "model.ubj",
    ]
    loaded = load_critic(tmp_path / "critic", plant=spec.id, features=spec.critic_features)
    assert isinstance(loaded, CriticEnsemble)
    np.testing.assert_array_equal(loaded.predict_members(X), ensemble.predict_members(X))
    assert loaded.return_stats_ == ensemble.return_stats_
    # a single critic's directory loads as the critic itself
    single.save(tmp_path / "single")
    assert isinstance(load_critic(tmp_path / "single"), QCritic)


def test_bootstrap_draws_whole_runs_in_their_order() -> None:
    run_ids = np.array([7, 7, 4, 4, 4, 9, 9, 9, 9])  # not sorted: rows keep their run's order
    for seed in range(5):
        rows = bootstrap_rows(run_ids, np.random.default_rng(seed))
        runs = np.random.default_rng(seed).integers(0, 3, size=3)  # the runs it draws
        expected = np.concatenate([np.flatnonzero(run_ids == [4, 7, 9][r]) for r in runs])
        np.testing.assert_array_equal(rows, expected)


def test_lower_bound_by_hand() -> None:
    values = np.array([[1.0, 2.0, 3.0], [5.0, 5.0, 5.0]])
    np.testing.assert_allclose(lower_bound(values, 0.0), [2.0, 5.0])
    np.testing.assert_allclose(lower_bound(values, 3.0), [2.0 - 3.0 * 1.0, 5.0])
    np.testing.assert_array_equal(lower_bound(values[:, :1], 3.0), [1.0, 5.0])
    assert interval_coverage(np.array([0.0, 3.0, 10.0]), np.zeros(3), np.full(3, 2.0)) == 2 / 3


def test_bad_member_counts_are_refused() -> None:
    with pytest.raises(ConfigError, match="members"):
        CriticConfig(members=0)
    with pytest.raises(ConfigError, match="members"):
        CriticConfig(members=65)


def test_the_cli_trains_an_ensemble_and_controls_with_it(
    cli: Any, store: Path, tmp_path: Path
) -> None:
    critic_toml = tmp_path / "critic.toml"
    critic_toml.write_text("[critic]\nmembers = 2\n")
    result = cli(store, "train-critic", "--plant", "poly", "--profile", "small",
                 "--config", str(critic_toml))  # fmt: skip
    assert "members" in result.output and "95 % intervals cover" in result.output
    folder = store / "polymerization-cstr" / "critic"
    newest = sorted(folder.iterdir())[-1]
    assert (newest / "member_1.ubj").is_file()
    control_toml = tmp_path / "control.toml"
    control_toml.write_text("[control]\nkappa = 0.5\n")
    result = cli(store, "control", "--plant", "poly", "--profile", "small", "--episodes", "1",
                 "--steps", "5", "--config", str(control_toml))  # fmt: skip
    assert "critic: an ensemble of 2, scored mean − κ·spread with κ = 0.5" in result.output
    rollouts = sorted((store / "polymerization-cstr" / "rollout").iterdir())
    manifest = json.loads((rollouts[-1] / "manifest.json").read_text())
    assert any(p.endswith(f"critic/v{int(newest.name[1:])}") for p in manifest["parents"])
    assert manifest["config"]["control"]["kappa"] == 0.5


def test_bad_critic_settings_store_nothing(cli: Any, store: Path, tmp_path: Path) -> None:
    before = sorted(p.name for p in (store / "polymerization-cstr" / "critic").iterdir())
    for body in ("[critic]\nmembers = 0\n", '[critic]\nmodel = "sparse-gp"\nmembers = 2\n'):
        path = tmp_path / "bad.toml"
        path.write_text(body)
        result = cli(store, "train-critic", "--plant", "poly", "--config", str(path), ok=False)
        assert result.exit_code != 0
        assert "members" in result.output and "Traceback" not in result.output
        assert len(result.output.strip().splitlines()) == 1
    after = sorted(p.name for p in (store / "polymerization-cstr" / "critic").iterdir())
    assert after == before


def test_the_shipped_example_configures_an_ensemble() -> None:
    from hoflon_cli.control.config import ControlConfig

    example = Path(__file__).resolve().parents[2] / "examples" / "uncertain_critic.toml"
    plant = get_plant("poly")
    assert load_config(CriticConfig, plant, "critic", path=example).members == 5
    assert load_config(ControlConfig, plant, "control", path=example).kappa == 0.0
