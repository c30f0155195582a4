"""A critic that knows its uncertainty: a bootstrap ensemble of XGBoost Q-critics (docs/method.md §5.4).

Member 0 is the single critic of :mod:`hoflon_cli.learn.critic`, fitted on every training run
with the critic's seed, so an ensemble of one member *is* today's critic (same trees, same
bytes). Members 1 … M−1 are fitted, with seeds ``seed + m``, on bootstrap resamples of whole
training runs (runs drawn with replacement, their rows repeated as often as the run was drawn):
steps of one run are strongly correlated, and resampling rows would understate the spread.

The ensemble predicts the members' mean μ and their spread σ (the sample standard deviation
over members, 0 for one member); the controller's critic term is μ − κσ
(``[control] kappa``, κ = 0: the mean). On disk it is the single critic's directory — member 0
in ``model.ubj`` — with ``member_1.ubj`` … beside it and ``model.json`` naming the members.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from hoflon_cli.errors import ArtifactError
from hoflon_cli.learn.critic import CriticConfig, Progress, QCritic, load_booster, train_critic
from hoflon_cli.learn.features import (
    as_matrix,
    feature_matrix,
    r2_score,
    read_model_json,
    saving,
    split_runs,
    write_model_json,
)
from hoflon_cli.learn.returns import discounted_returns

__all__ = [
    "CriticEnsemble",
    "lower_bound",
    "bootstrap_rows",
    "train_critic_ensemble",
    "interval_coverage",
]

Z95 = 1.959963984540054
"""Half-width of a two-sided 95 % normal interval, in standard deviations."""


def lower_bound(values: np.ndarray, kappa: float) -> np.ndarray:
    """μ − κσ over the last axis of member values (..., M), float64.

    σ is the sample standard deviation (ddof 1) over the members, 0 for a single member, whose
    values are returned unchanged (as float64).
    """
    values = np.asarray(values, dtype=np.float64)
    if values.shape[-1] == 1:
        return values[..., 0]
    mean = values.mean(axis=-1)
    if kappa == 0.0:
        return mean
    return mean - kappa * values.std(axis=-1, ddof=1)


def bootstrap_rows(run_ids: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Row indices of a bootstrap resample of whole runs (each drawn run's rows, in order).

    As many runs are drawn, with replacement, as ``run_ids`` holds; a run drawn twice
    contributes its rows twice.
    """
    run_ids = np.asarray(run_ids)
    runs, counts = np.unique(run_ids, return_counts=True)
    order = np.argsort(run_ids, kind="stable")  # rows grouped by run, in their own order
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    drawn = rng.integers(0, len(runs), size=len(runs))
    return np.concatenate([order[starts[i] : starts[i] + counts[i]] for i in drawn])


class CriticEnsemble:
    """Bootstrap ensemble of :class:`~hoflon_cli.learn.critic.QCritic` members.

    ``predict`` is the members' mean (what every caller that does not ask for the spread
    gets); :meth:`predict_members` and :meth:`predict_std` give the rest. The controller reads
    ``members`` and scores μ − κσ (:func:`lower_bound`).
    """

    kind = "critic"

    def __init__(self, members: Sequence[QCritic]) -> None:
        if not members:
            raise ValueError("an ensemble needs at least one member")
        first = members[0]
        for other in members[1:]:
            if other.features != first.features or other.plant_id != first.plant_id:
                raise ValueError("ensemble members must share their plant and features")
        self.members = tuple(members)
        self.features = first.features
        self.plant_id = first.plant_id
        self.config = first.config
        self.random_state = first.random_state
        self.return_stats_ = first.return_stats_
        self.n_features_in_ = len(self.features)

    def predict_members(self, X: Any) -> np.ndarray:
        """Each member's Q̂ for each row of ``X``: (n, M) float64."""
        matrix = as_matrix(X, self.features)
        return np.stack([m.predict(matrix) for m in self.members], axis=1)

    def predict(self, X: Any) -> np.ndarray:
        """The members' mean Q̂ for each row of ``X``."""
        return lower_bound(self.predict_members(X), 0.0)

    def predict_std(self, X: Any) -> np.ndarray:
        """The members' spread σ for each row (0 for one member)."""
        values = self.predict_members(X)
        if values.shape[1] == 1:
            return np.zeros(len(values))
        return values.std(axis=1, ddof=1)

    def save(self, directory: Path | str) -> list[Path]:
        """Member 0 as the single critic's files, the others as ``member_<m>.ubj`` beside them."""
        import xgboost

        directory = Path(directory)
        paths = self.members[0].save(directory)
        files = ["model.ubj"]
        for m, member in enumerate(self.members[1:], start=1):
            path = directory / f"member_{m}.ubj"
            with saving(path, xgboost.core.XGBoostError):
                member.booster_.save_model(str(path))
            files.append(path.name)
            paths.append(path)
        meta = read_model_json(directory, self.kind)
        meta.pop("schema_version", None)
        meta["ensemble"] = {
            "members": len(self.members),
            "files": files,
            "seeds": [member.random_state for member in self.members],
            "resampling": "member 0: every training run; members 1…: bootstrap of whole runs",
        }
        write_model_json(directory, meta)
        return paths

    @classmethod
    def load(
        cls,
        directory: Path | str,
        *,
        plant: Any = None,
        features: Sequence[str] | None = None,
        n_jobs: int | None = None,
    ) -> CriticEnsemble:
        """Load a saved ensemble (or a single critic, as an ensemble of one member).

        Raises:
            ArtifactError: Missing/corrupt files, another plant, other features.
        """

        first = QCritic.load(directory, plant=plant, features=features, n_jobs=n_jobs)
        entry = read_model_json(directory, cls.kind).get("ensemble") or {}
        files = list(entry.get("files", ["model.ubj"]))
        seeds = list(entry.get("seeds", [first.random_state]))
        if len(files) != int(entry.get("members", 1)) or len(seeds) != len(files):
            raise ArtifactError(f"'{directory}/model.json' lists an inconsistent ensemble")
        members = [first]
        for name, seed in zip(files[1:], seeds[1:], strict=True):
            member = QCritic(first.features, first.plant_id, first.config, int(seed))
            jobs = first.config.n_jobs if n_jobs is None else n_jobs
            booster = load_booster(Path(directory) / name, len(first.features), jobs)
            member.booster_ = booster
            member.n_features_in_ = len(first.features)
            member.return_stats_ = first.return_stats_
            members.append(member)
        return cls(members)


def interval_coverage(truth: np.ndarray, mean: np.ndarray, std: np.ndarray) -> float:
    """Fraction of ``truth`` inside the 95 % intervals μ ± 1.96σ (a zero σ covers only ties)."""
    truth, mean, std = (np.asarray(v, dtype=np.float64) for v in (truth, mean, std))
    return float(np.mean(np.abs(truth - mean) <= Z95 * std))


def train_critic_ensemble(
    frame: pd.DataFrame,
    spec: Any,
    config: CriticConfig | None = None,
    seed: int = 0,
    *,
    progress: Progress | None = None,
) -> tuple[QCritic | CriticEnsemble, dict[str, Any]]:
    """Fit ``config.members`` critics; one member is exactly :func:`train_critic`.

    Metrics are :func:`train_critic`'s; with more members its R² and RMSE are the ensemble
    mean's (member 0's own hold-out R² is ``r2_holdout_runs_member0``), with
    ``coverage95_holdout_runs`` (the held-out returns inside μ ± 1.96σ),
    ``sigma_holdout_mean`` / ``sigma_train_mean`` (the mean spread on held-out and training
    rows), the members' own hold-out R² and ``train_seconds`` of them all.
    """
    config = config if config is not None else CriticConfig()
    started = time.perf_counter()
    first, metrics = train_critic(frame, spec, config, seed, progress=progress)
    if config.members == 1:
        return first, metrics
    features = tuple(spec.critic_features)
    X = feature_matrix(frame, features)
    run_ids = frame["run_id"].to_numpy()
    returns = discounted_returns(frame["reward"].to_numpy(), run_ids, config.gamma)
    split = split_runs(run_ids, config.holdout_runs, config.holdout_fraction)
    train_rows = np.flatnonzero(split.train)
    members = [first]
    for m in range(1, config.members):
        rng = np.random.default_rng([seed, m])
        rows = train_rows[bootstrap_rows(run_ids[train_rows], rng)]

        def member_progress(i: int, m: int = m, **fields: Any) -> None:
            if progress is not None:
                progress(m * config.n_estimators + i, **fields)

        member = QCritic(features, spec.id, config, seed + m).fit(
            X[rows], returns[rows], progress=member_progress
        )
        member.return_stats_ = first.return_stats_  # the scale of the whole training set
        members.append(member)
    ensemble = CriticEnsemble(members)
    test = split.test
    values = ensemble.predict_members(X[test])
    mean = values.mean(axis=1)
    std = values.std(axis=1, ddof=1)
    train_std = ensemble.predict_std(X[split.train])
    metrics.update(
        {
            "members": config.members,
            "r2_holdout_runs_member0": metrics["r2_holdout_runs"],
            "r2_holdout_runs": r2_score(returns[test], mean),
            "rmse_holdout_runs": float(np.sqrt(np.mean((returns[test] - mean) ** 2))),
            "r2_train": r2_score(returns[split.train], ensemble.predict(X[split.train])),
            "r2_holdout_runs_members": [r2_score(returns[test], v) for v in values.T],
            "coverage95_holdout_runs": interval_coverage(returns[test], mean, std),
            "sigma_holdout_mean": float(std.mean()),
            "sigma_train_mean": float(train_std.mean()),
            "train_seconds": time.perf_counter() - started,
        }
    )
    return ensemble, metrics
