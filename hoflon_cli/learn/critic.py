"""The Q-critic: an XGBoost regressor of the discounted Monte-Carlo return (docs/method.md §5.1).

Q̂(s, e, I, a) ≈ G_k = Σ_{j=0}^{H−1−k} γ^j r_{k+j}, truncated at the run's end. Features are the
plant's ``critic_features`` in that order (poly 11, paper 14). Quality is reported as R² on
*whole held-out runs* (the last runs of the dataset); a row-random split leaks neighbouring
steps into the hold-out and is only reported when asked for, labelled as such.

Saved as XGBoost's native ``model.ubj`` plus ``model.json`` (features, plant id, config,
library versions and the spread of the training returns, which controllers use to make the
critic term dimensionless).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import pandas as pd

from hoflon_cli.config import config_from_dict, config_to_dict, require
from hoflon_cli.errors import ArtifactError, DatasetError
from hoflon_cli.learn.features import (
    CONDITIONS,
    as_matrix,
    check_model_identity,
    feature_matrix,
    library_versions,
    r2_score,
    read_model_json,
    saving,
    split_runs,
    write_model_json,
)
from hoflon_cli.learn.returns import discounted_returns

if TYPE_CHECKING:
    import xgboost

    from hoflon_cli.learn.features import PlantLike

__all__ = [
    "BoosterConfig",
    "CriticConfig",
    "SparseGPConfig",
    "QCritic",
    "train_critic",
    "fit_booster",
    "fit_booster_predicting",
    "booster_predict",
    "set_threads",
    "load_booster",
    "return_stats",
    "check_booster",
    "check_holdout",
    "Progress",
]

Progress = Callable[..., None]
"""``progress(i, **fields)``: called after unit ``i`` (1-based: tree, epoch, stage) is done."""


@dataclass(frozen=True)
class BoosterConfig:
    """Hyper-parameters of one XGBoost regressor (squared error)."""

    n_estimators: int = 100
    """Number of boosting rounds (trees)."""
    learning_rate: float = 0.05
    """Shrinkage applied to each tree."""
    max_depth: int = 6
    """Maximum depth of a tree."""
    subsample: float = 1.0
    """Fraction of rows sampled for each tree."""
    colsample_bytree: float = 1.0
    """Fraction of features sampled for each tree."""
    reg_lambda: float = 1.0
    """L2 regularisation on leaf weights."""
    min_child_weight: float = 1.0
    """Minimum summed hessian (weight) in a leaf."""
    max_bin: int = 256
    """Histogram bins per feature (XGBoost's default). Split finding costs in proportion to it,
    so fewer bins train faster, with coarser split thresholds (a different model)."""

    def __post_init__(self) -> None:
        check_booster(self)
        require(self.max_bin >= 2, "max_bin", self.max_bin, ">= 2")


@dataclass(frozen=True)
class SparseGPConfig:
    """Settings of the sparse-GP critic (``[critic.gp]``, used with ``model = "sparse-gp"``)."""

    inducing: int = 500
    """Inducing inputs M, at k-means centres of the (standardised) training rows."""
    iterations: int = 150
    """Adam steps on the Titsias bound."""
    learning_rate: float = 0.05
    """Adam's step size (on the log hyper-parameters)."""
    max_rows: int = 6000
    """Fit the hyper-parameters on at most this many training rows, evenly spaced over the
    runs (0: all); the posterior always uses every training row. A step of the bound costs
    O(rows · M²): about 0.75 s for 6 000 rows and 500 inducing inputs on one core here."""
    jitter: float = 1e-6
    """Added to the diagonal of K_ZZ (standardised units) for the factorisations."""

    def __post_init__(self) -> None:
        require(self.inducing >= 1, "inducing", self.inducing, ">= 1")
        require(self.iterations >= 0, "iterations", self.iterations, ">= 0")
        require(self.learning_rate > 0, "learning_rate", self.learning_rate, "> 0")
        require(self.max_rows >= 0, "max_rows", self.max_rows, ">= 0")
        require(self.jitter > 0, "jitter", self.jitter, "> 0")


@dataclass(frozen=True)
class CriticConfig:
    """Training settings of the Q-critic (defaults: poly; per-plant values live in TOML)."""

    gamma: float = 0.90
    """Discount factor of the Monte-Carlo return target."""
    n_estimators: int = 1600
    """Number of boosting rounds (trees)."""
    learning_rate: float = 0.03
    """Shrinkage applied to each tree."""
    max_depth: int = 8
    """Maximum depth of a tree."""
    subsample: float = 0.9
    """Fraction of rows sampled for each tree."""
    colsample_bytree: float = 0.9
    """Fraction of features sampled for each tree."""
    reg_lambda: float = 1.0
    """L2 regularisation on leaf weights."""
    min_child_weight: float = 1.0
    """Minimum summed hessian in a leaf."""
    tree_method: Literal["hist", "approx", "exact"] = "hist"
    """XGBoost tree construction algorithm."""
    holdout_runs: int = 5
    """Number of final runs held out for the R² report (used when holdout_fraction is 0)."""
    holdout_fraction: float = 0.0
    """If > 0, hold out ceil(fraction · n_runs) final runs instead of holdout_runs."""
    row_split_r2: bool = False
    """Also fit a second model on a row-random 80/20 split and report its (leaky) R²."""
    n_jobs: int = 1
    """XGBoost threads for training and prediction; 0 means all cores (slow when shared)."""
    model: Literal["xgboost", "sparse-gp"] = "xgboost"
    """The regressor: XGBoost trees (the method's critic) or a sparse Gaussian process with a
    standard deviation (``hoflon_cli.learn.sgp``, settings in ``gp``)."""
    gp: SparseGPConfig = field(default_factory=SparseGPConfig)
    """Settings of the sparse-GP critic (``[critic.gp]``)."""
    members: int = 1
    """Critics in a bootstrap ensemble (``hoflon_cli.learn.ensemble``): 1 is the single critic;
    member 0 is always the critic on every training run, members 1… are fitted on bootstrap
    resamples of whole training runs; the controller scores μ − κσ over them."""

    condition: Literal["none", "target", "per-target", "deviation"] = "none"
    """What the model is conditioned on (a plant with grade changes, method.md §5.5): "none"
    (the plant's features), "target" (the set-point of every tracked output joins them),
    "per-target" (one model per target grade, each on the runs towards it) or "deviation" (one
    model on every run, in coordinates relative to each run's target: tracking errors and
    inputs minus the target grade's steady-state inputs)."""

    def __post_init__(self) -> None:
        require(0.0 <= self.gamma <= 1.0, "gamma", self.gamma, "in [0, 1]")
        require(
            self.condition in CONDITIONS,
            "condition",
            self.condition,
            "'none', 'target', 'per-target' or 'deviation'",
        )
        require(1 <= self.members <= 64, "members", self.members, "in [1, 64]")
        require(
            self.model in ("xgboost", "sparse-gp"), "model", self.model, "'xgboost' or 'sparse-gp'"
        )
        require(
            self.model == "xgboost" or self.members == 1,
            "members",
            self.members,
            "1 with model = 'sparse-gp' (a GP has its own standard deviation)",
        )
        require(
            self.condition != "deviation" or (self.model == "xgboost" and self.members == 1),
            "condition",
            self.condition,
            "not 'deviation' for an ensemble or a sparse GP (a critic relative to the target "
            "moves the splits of one XGBoost critic)",
        )
        check_booster(self)
        check_holdout(self)

    @property
    def booster(self) -> BoosterConfig:
        """The tree hyper-parameters as a :class:`BoosterConfig`."""
        return BoosterConfig(
            n_estimators=self.n_estimators,
            learning_rate=self.learning_rate,
            max_depth=self.max_depth,
            subsample=self.subsample,
            colsample_bytree=self.colsample_bytree,
            reg_lambda=self.reg_lambda,
            min_child_weight=self.min_child_weight,
        )


def check_booster(config: Any) -> None:
    """Range checks shared by every config with tree hyper-parameters."""
    require(config.n_estimators >= 1, "n_estimators", config.n_estimators, ">= 1")
    require(config.learning_rate > 0, "learning_rate", config.learning_rate, "> 0")
    require(config.max_depth >= 0, "max_depth", config.max_depth, ">= 0")
    require(0 < config.subsample <= 1, "subsample", config.subsample, "in (0, 1]")
    require(
        0 < config.colsample_bytree <= 1, "colsample_bytree", config.colsample_bytree, "in (0, 1]"
    )
    require(config.reg_lambda >= 0, "reg_lambda", config.reg_lambda, ">= 0")
    require(config.min_child_weight >= 0, "min_child_weight", config.min_child_weight, ">= 0")


def check_holdout(config: Any) -> None:
    """Range checks of the hold-out split and thread count shared by the training configs."""
    require(config.holdout_runs >= 1, "holdout_runs", config.holdout_runs, ">= 1")
    require(
        0 <= config.holdout_fraction < 1, "holdout_fraction", config.holdout_fraction, "in [0, 1)"
    )
    if hasattr(config, "n_jobs"):
        require(config.n_jobs >= 0, "n_jobs", config.n_jobs, ">= 0")


# ------------------------------------------------------------------------- XGBoost plumbing


def fit_booster(
    X: np.ndarray,
    y: np.ndarray,
    config: BoosterConfig,
    *,
    seed: int,
    weights: np.ndarray | None = None,
    tree_method: str = "hist",
    n_jobs: int = 0,
    progress: Progress | None = None,
) -> xgboost.Booster:
    """Fit one squared-error XGBoost booster (optionally weighted). Deterministic for a seed.

    The model does not depend on ``n_jobs`` (XGBoost's hist builder gives the same trees on any
    number of threads; ``benchmarks/bench_train.py`` compares the saved bytes).
    """
    return _train(X, y, config, seed, weights, tree_method, n_jobs, progress)[0]


def fit_booster_predicting(
    X: np.ndarray,
    y: np.ndarray,
    config: BoosterConfig,
    *,
    seed: int,
    weights: np.ndarray | None = None,
    tree_method: str = "hist",
    n_jobs: int = 0,
) -> tuple[xgboost.Booster, np.ndarray]:
    """:func:`fit_booster`, and its predictions on the training rows ``X`` as float64.

    The predictions come from XGBoost's training cache (the sum of each tree's leaf values,
    kept up to date while boosting), which equals :func:`booster_predict` on ``X`` bit for bit
    without walking the trees again.
    """
    booster, dtrain = _train(X, y, config, seed, weights, tree_method, n_jobs, None)
    return booster, np.asarray(booster.predict(dtrain), dtype=np.float64)


def _train(
    X: np.ndarray,
    y: np.ndarray,
    config: BoosterConfig,
    seed: int,
    weights: np.ndarray | None,
    tree_method: str,
    n_jobs: int,
    progress: Progress | None,
) -> tuple[xgboost.Booster, xgboost.DMatrix]:
    import xgboost

    params = {
        "objective": "reg:squarederror",
        "tree_method": tree_method,
        "eta": config.learning_rate,
        "max_depth": config.max_depth,
        "subsample": config.subsample,
        "colsample_bytree": config.colsample_bytree,
        "lambda": config.reg_lambda,
        "min_child_weight": config.min_child_weight,
        "max_bin": config.max_bin,
        "seed": int(seed),
        "nthread": int(n_jobs) if n_jobs > 0 else 0,
        "verbosity": 0,
    }
    dtrain = xgboost.DMatrix(X, label=y, weight=weights)
    callbacks = None
    if progress is not None:
        report = progress

        class _Report(xgboost.callback.TrainingCallback):
            def after_iteration(self, model: Any, epoch: int, evals_log: Any) -> bool:
                report(epoch + 1)
                return False  # never stop training early

        callbacks = [_Report()]
    booster = xgboost.train(
        params, dtrain, num_boost_round=config.n_estimators, callbacks=callbacks, verbose_eval=False
    )
    return booster, dtrain


def load_booster(path: Path, n_features: int, n_jobs: int) -> xgboost.Booster:
    """A saved booster with ``n_features`` features, predicting on ``n_jobs`` threads.

    Raises:
        ArtifactError: An unreadable file, or a booster of another feature count.
    """
    import xgboost

    booster = xgboost.Booster()
    try:
        booster.load_model(str(path))
    except xgboost.core.XGBoostError as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else "unreadable"
        raise ArtifactError(f"cannot load '{path}': {first}") from None
    if booster.num_features() != n_features:
        raise ArtifactError(
            f"'{path}' has {booster.num_features()} features, model.json lists {n_features}"
        )
    set_threads(booster, n_jobs)
    return booster


def set_threads(booster: xgboost.Booster, n_jobs: int) -> None:
    """Threads a booster predicts with (XGBoost does not store them in the model file)."""
    booster.set_param({"nthread": int(n_jobs) if n_jobs > 0 else 0})


def booster_predict(booster: xgboost.Booster, X: np.ndarray) -> np.ndarray:
    """Predictions of a booster as float64 (in-place prediction: no DMatrix, no copy)."""
    return np.asarray(booster.inplace_predict(np.ascontiguousarray(X)), dtype=np.float64)


def return_stats(returns: np.ndarray) -> dict[str, float]:
    """Summary of training returns: mean, std, min, max and the 1/5/25/50/75/95/99th percentiles."""
    returns = np.asarray(returns, dtype=np.float64)
    stats = {
        "mean": float(returns.mean()),
        "std": float(returns.std()),
        "min": float(returns.min()),
        "max": float(returns.max()),
    }
    for q in (1, 5, 25, 50, 75, 95, 99):
        stats[f"p{q:02d}"] = float(np.percentile(returns, q))
    return stats


# --------------------------------------------------------------------------------- the model


class QCritic:
    """XGBoost Q-critic with the scikit-learn estimator contract.

    Args:
        features: Feature names in column order (the plant's ``critic_features``).
        plant_id: Plant id the model belongs to (kebab-case).
        config: Tree and target settings.
        random_state: Seed of XGBoost's row/column sampling.
    """

    kind = "critic"

    def __init__(
        self,
        features: Sequence[str],
        plant_id: str = "",
        config: CriticConfig | None = None,
        random_state: int = 0,
    ) -> None:
        self.features = tuple(features)
        self.plant_id = plant_id
        self.config = config if config is not None else CriticConfig()
        self.random_state = random_state

    def fit(self, X: Any, y: np.ndarray, *, progress: Progress | None = None) -> QCritic:
        """Fit Q̂ to returns ``y`` from features ``X`` (DataFrame or array in ``features`` order)."""
        matrix = as_matrix(X, self.features)
        y = np.asarray(y, dtype=np.float64)
        if y.shape != (len(matrix),):
            raise ValueError(f"y must have shape ({len(matrix)},), got {y.shape}")
        self.booster_ = fit_booster(
            matrix,
            y,
            self.config.booster,
            seed=self.random_state,
            tree_method=self.config.tree_method,
            n_jobs=self.config.n_jobs,
            progress=progress,
        )
        self.n_features_in_ = matrix.shape[1]
        self.return_stats_ = return_stats(y)
        return self

    def _check_fitted(self) -> None:
        if not hasattr(self, "booster_"):
            raise RuntimeError("QCritic is not fitted; call fit() or QCritic.load()")

    def predict(self, X: Any) -> np.ndarray:
        """Q̂ for each row of ``X`` (DataFrame, or array of shape (n, n_features))."""
        self._check_fitted()
        return booster_predict(self.booster_, as_matrix(X, self.features))

    def save(self, directory: Path | str) -> list[Path]:
        """Write ``model.ubj`` and ``model.json`` into ``directory``; returns the paths."""
        self._check_fitted()
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        model_path = directory / "model.ubj"
        import xgboost

        with saving(model_path, xgboost.core.XGBoostError):
            self.booster_.save_model(str(model_path))
        meta = {
            "kind": self.kind,
            "plant": self.plant_id,
            "features": list(self.features),
            "target": f"discounted Monte-Carlo return, gamma={self.config.gamma}, truncated",
            "config": config_to_dict(self.config),
            "random_state": self.random_state,
            "return_stats": self.return_stats_,
            "versions": library_versions(),
        }
        return [model_path, write_model_json(directory, meta)]

    @classmethod
    def load(
        cls,
        directory: Path | str,
        *,
        plant: Any = None,
        features: Sequence[str] | None = None,
        n_jobs: int | None = None,
    ) -> QCritic:
        """Load a saved critic, refusing another plant or feature spec.

        Args:
            directory: Directory written by :meth:`save`.
            plant: Expected plant id (or a spec with ``.id``); None skips the check.
            features: Expected feature names in order; None skips the check.
            n_jobs: Prediction threads (0: all cores); None uses the saved config's n_jobs.

        Raises:
            ArtifactError: Missing/corrupt files, another plant, other features.
        """

        meta = read_model_json(directory, cls.kind)
        check_model_identity(meta, directory, plant=plant, checks={"features": features})
        model = cls(
            meta["features"],
            meta["plant"],
            config_from_dict(CriticConfig, meta["config"], f"{directory}/model.json"),
            meta["random_state"],
        )
        booster = load_booster(
            Path(directory) / "model.ubj",
            len(model.features),
            model.config.n_jobs if n_jobs is None else n_jobs,
        )
        model.booster_ = booster
        model.n_features_in_ = len(model.features)
        model.return_stats_ = dict(meta["return_stats"])
        return model


# ------------------------------------------------------------------------------ training job


def _require(frame: pd.DataFrame, columns: Sequence[str]) -> None:
    for name in columns:
        if name not in frame.columns:
            raise DatasetError(f"dataset has no column '{name}'")


def train_critic(
    frame: pd.DataFrame,
    spec: PlantLike,
    config: CriticConfig | None = None,
    seed: int = 0,
    *,
    progress: Progress | None = None,
) -> tuple[QCritic, dict[str, Any]]:
    """Fit the Q-critic on all but the last runs and score it on the held-out runs.

    Args:
        frame: A dataset (docs/method.md §2.5 / §3.5 columns), rows grouped by run in step order.
        spec: The plant spec (``id`` and ``critic_features`` are read).
        config: Critic settings (defaults: :class:`CriticConfig`).
        seed: XGBoost seed.
        progress: ``progress(tree)`` after each boosting round of the main model.

    Returns:
        (fitted critic, metrics). Metrics: ``r2_holdout_runs`` (whole held-out runs),
        ``rmse_holdout_runs``, ``r2_train``, row/run counts, ``holdout_run_ids``,
        ``return_std``, ``train_seconds`` and, if ``config.row_split_r2``,
        ``r2_random_rows_leaky`` (the authors' row-random split, optimistic by construction).
    """
    config = config if config is not None else CriticConfig()
    _require(frame, ["run_id", "reward"])
    features = tuple(spec.critic_features)
    X = feature_matrix(frame, features)
    run_ids = frame["run_id"].to_numpy()
    returns = discounted_returns(frame["reward"].to_numpy(), run_ids, config.gamma)
    split = split_runs(run_ids, config.holdout_runs, config.holdout_fraction)

    started = time.perf_counter()
    critic = QCritic(features, spec.id, config, seed).fit(
        X[split.train], returns[split.train], progress=progress
    )
    seconds = time.perf_counter() - started
    predicted = critic.predict(X[split.test])
    metrics: dict[str, Any] = {
        "r2_holdout_runs": r2_score(returns[split.test], predicted),
        "rmse_holdout_runs": float(np.sqrt(np.mean((returns[split.test] - predicted) ** 2))),
        "r2_train": r2_score(returns[split.train], critic.predict(X[split.train])),
        "n_train_rows": int(split.train.sum()),
        "n_test_rows": int(split.test.sum()),
        "n_train_runs": len(split.train_runs),
        "n_test_runs": len(split.test_runs),
        "holdout_run_ids": list(split.test_runs),
        "return_mean": critic.return_stats_["mean"],
        "return_std": critic.return_stats_["std"],
        "train_seconds": seconds,
    }
    if config.row_split_r2:
        rng = np.random.default_rng(seed)
        test_rows = rng.random(len(X)) < 0.2
        leaky = QCritic(features, spec.id, config, seed).fit(X[~test_rows], returns[~test_rows])
        metrics["r2_random_rows_leaky"] = r2_score(returns[test_rows], leaky.predict(X[test_rows]))
    return critic, metrics
