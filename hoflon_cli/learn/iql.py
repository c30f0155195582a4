"""XGBoost implicit Q-learning (IQL) baseline, as in the paper (docs/method.md §5.3).

With states s (the plant's ``state_features``), actions a and rewards r on the training runs:

1. Q-values start as the Monte-Carlo discounted returns (``q_init = "mc_return"``; the
   sample Q of the behaviour policy) or as the rewards.
2. Each of ``n_outer`` passes: fit V_τ(s) to the current Q-values by expectile regression
   (``n_irls`` rounds of weighted least squares, weight τ where q − V ≥ 0 else 1 − τ, the first
   round of the first pass unweighted); then fit Q̂(s, a) to r_k + γ·V_τ(s_{k+1}), with V = 0
   after a run's last step, and take its predictions as the new Q-values.
3. A final V_τ on the final Q̂; advantages A = Q̂ − V_τ; AWR weights w = min(exp(A/β), w_max)
   (A/β clipped to ±clip first when configured).
4. Policy: one weighted XGBoost regressor per action dimension on the state features,
   predictions clipped to the action bounds.

The last runs are held out for diagnostics (policy R² per action).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import pandas as pd

from hoflon_cli.config import config_from_dict, config_to_dict, require
from hoflon_cli.errors import ArtifactError, DatasetError
from hoflon_cli.learn.critic import (
    BoosterConfig,
    Progress,
    booster_predict,
    check_holdout,
    fit_booster,
    fit_booster_predicting,
    set_threads,
)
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
from hoflon_cli.learn.returns import discounted_returns, next_in_run

if TYPE_CHECKING:
    import xgboost

    from hoflon_cli.learn.features import PlantLike

__all__ = [
    "IQLConfig",
    "IQLPolicyModel",
    "IQLPolicy",
    "train_iql",
    "expectile_loss",
    "expectile_weights",
    "awr_weights",
    "iql_stage_count",
]


# ---------------------------------------------------------------------------- pure functions


def expectile_loss(residual: np.ndarray, tau: float) -> float:
    """Expectile (asymmetric squared) loss L_τ(u) = mean_i |τ − 1(u_i < 0)|·u_i².

    Args:
        residual: u = target − prediction (for V: u = Q̂(s, a) − V(s)).
        tau: Expectile in (0, 1); τ > 0.5 penalises under-prediction more (upper expectile).
    """
    residual = np.asarray(residual, dtype=np.float64)
    return float(np.mean(expectile_weights(residual, tau) * residual**2))


def expectile_weights(residual: np.ndarray, tau: float) -> np.ndarray:
    """IRLS weights of the expectile loss: τ where residual ≥ 0, else 1 − τ."""
    residual = np.asarray(residual, dtype=np.float64)
    return np.where(residual >= 0, tau, 1.0 - tau)


def awr_weights(
    advantage: np.ndarray, beta: float, w_max: float, clip: float | None = None
) -> np.ndarray:
    """Advantage-weighted-regression weights w = min(exp(A/β), w_max).

    Args:
        advantage: A = Q̂(s, a) − V_τ(s).
        beta: Temperature β > 0.
        w_max: Upper bound on a weight.
        clip: If given, A/β is first clipped to [−clip, clip].
    """
    if beta <= 0:
        raise ValueError(f"beta must be positive, got {beta}")
    scaled = np.asarray(advantage, dtype=np.float64) / beta
    if clip is not None:
        scaled = np.clip(scaled, -clip, clip)
    # exp of a huge A/β overflows to inf; the min with w_max makes that harmless
    with np.errstate(over="ignore"):
        return np.minimum(np.exp(scaled), w_max)


# ------------------------------------------------------------------------------------ config


@dataclass(frozen=True)
class IQLConfig:
    """Settings of the XGBoost IQL baseline (defaults: poly; per-plant values live in TOML)."""

    gamma: float = 0.95
    """Discount factor of the bootstrapped Q target r + γ·V(s')."""
    tau: float = 0.9
    """Expectile of V_τ."""
    beta: float = 12.0
    """AWR temperature β."""
    w_max: float = 50.0
    """Upper bound of an AWR weight."""
    advantage_clip: float = 0.0
    """If > 0, clip A/β to ±advantage_clip before the exponential (paper machine: 10)."""
    n_outer: int = 3
    """Alternating V/Q passes."""
    n_irls: int = 2
    """Weighted least-squares rounds per V fit."""
    q_init: Literal["mc_return", "reward"] = "mc_return"
    """Initial Q-values for the first V fit: discounted Monte-Carlo returns, or rewards."""
    q: BoosterConfig = field(
        default_factory=lambda: BoosterConfig(n_estimators=1200, learning_rate=0.03, max_depth=10)
    )
    """Trees of Q̂(s, a)."""
    v: BoosterConfig = field(
        default_factory=lambda: BoosterConfig(n_estimators=800, learning_rate=0.05, max_depth=8)
    )
    """Trees of V_τ(s)."""
    policy: BoosterConfig = field(
        default_factory=lambda: BoosterConfig(n_estimators=600, learning_rate=0.05, max_depth=6)
    )
    """Trees of each per-action policy regressor."""
    tree_method: Literal["hist", "approx", "exact"] = "hist"
    """XGBoost tree construction algorithm."""
    holdout_runs: int = 5
    """Number of final runs held out for diagnostics (used when holdout_fraction is 0)."""
    holdout_fraction: float = 0.0
    """If > 0, hold out ceil(fraction · n_runs) final runs instead of holdout_runs."""
    n_jobs: int = 1
    """XGBoost threads for training and prediction; 0 means all cores (slow when shared)."""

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
        require(0.0 < self.tau < 1.0, "tau", self.tau, "in (0, 1)")
        require(self.beta > 0, "beta", self.beta, "> 0")
        require(self.w_max > 0, "w_max", self.w_max, "> 0")
        require(self.advantage_clip >= 0, "advantage_clip", self.advantage_clip, ">= 0")
        require(self.n_outer >= 1, "n_outer", self.n_outer, ">= 1")
        require(self.n_irls >= 1, "n_irls", self.n_irls, ">= 1")
        check_holdout(self)


def iql_stage_count(config: IQLConfig, n_actions: int) -> int:
    """Number of booster fits (progress units) of one IQL training."""
    return config.n_outer * (config.n_irls + 1) + config.n_irls + n_actions


def _name(signal: Any) -> str:
    return signal if isinstance(signal, str) else str(signal.name)


# --------------------------------------------------------------------------------- the model


class IQLPolicyModel:
    """IQL value functions and per-action policy regressors (scikit-learn style).

    Args:
        state_features: Policy inputs in column order (the plant's ``state_features``).
        actions: Action names in order.
        plant_id: Plant id the model belongs to.
        action_low: Lower action bounds (clip); None means unbounded.
        action_high: Upper action bounds (clip); None means unbounded.
        config: IQL settings.
        random_state: Root seed of every booster's sampling.
    """

    kind = "iql"

    def __init__(
        self,
        state_features: Sequence[str],
        actions: Sequence[str],
        plant_id: str = "",
        action_low: Sequence[float] | None = None,
        action_high: Sequence[float] | None = None,
        config: IQLConfig | None = None,
        random_state: int = 0,
    ) -> None:
        self.state_features = tuple(state_features)
        self.actions = tuple(_name(a) for a in actions)
        self.plant_id = plant_id
        self.action_low = action_low
        self.action_high = action_high
        self.config = config if config is not None else IQLConfig()
        self.random_state = random_state

    @property
    def q_features(self) -> tuple[str, ...]:
        """Inputs of Q̂: the state features followed by the actions."""
        return self.state_features + self.actions

    def _seed(self, stage: int) -> int:
        return int(np.random.SeedSequence([int(self.random_state), stage]).generate_state(1)[0])

    def fit(
        self,
        states: Any,
        actions: Any,
        rewards: np.ndarray,
        run_ids: np.ndarray,
        *,
        progress: Progress | None = None,
        training_predictions: Literal["cache", "trees"] = "cache",
    ) -> IQLPolicyModel:
        """Fit V_τ, Q̂ and the policy on transitions grouped by run in step order.

        Args:
            states: (n, n_state) state features (DataFrame or array in ``state_features`` order).
            actions: (n, n_actions) logged actions (DataFrame or array in ``actions`` order).
            rewards: (n,) rewards.
            run_ids: (n,) run id of each row (V = 0 after each run's last row).
            progress: ``progress(stage, stage_name=...)`` after each booster fit.
            training_predictions: Where V_τ's and Q̂'s predictions on the training rows come
                from: XGBoost's training cache ("cache") or a new walk of the trees ("trees",
                the former path); the same values bit for bit, hence the same model.
        """
        if training_predictions not in ("cache", "trees"):
            raise ValueError(
                f"training_predictions must be 'cache' or 'trees', got {training_predictions!r}"
            )
        cfg = self.config
        S = as_matrix(states, self.state_features)
        A = as_matrix(actions, self.actions)
        rewards = np.asarray(rewards, dtype=np.float64)
        run_ids = np.asarray(run_ids)
        SA = np.hstack([S, A])
        stage = 0

        def report(name: str) -> None:
            if progress is not None:
                progress(stage, stage_name=name)

        def fit_predicting(
            X: np.ndarray, y: np.ndarray, config: Any, weights: np.ndarray | None = None
        ) -> tuple[Any, np.ndarray]:
            options = {
                "seed": self._seed(stage),
                "weights": weights,
                "tree_method": cfg.tree_method,
                "n_jobs": cfg.n_jobs,
            }
            if training_predictions == "cache":
                return fit_booster_predicting(X, y, config, **options)
            booster = fit_booster(X, y, config, **options)
            return booster, booster_predict(booster, X)

        def fit_v(
            q_values: np.ndarray, v_pred: np.ndarray | None, label: str
        ) -> tuple[Any, np.ndarray]:
            nonlocal stage
            booster = None
            for round_index in range(cfg.n_irls):
                weights = None if v_pred is None else expectile_weights(q_values - v_pred, cfg.tau)
                stage += 1
                booster, v_pred = fit_predicting(S, q_values, cfg.v, weights)
                report(f"{label} irls {round_index + 1}")
            assert v_pred is not None  # IQLConfig guarantees n_irls >= 1
            return booster, v_pred

        if cfg.q_init == "mc_return":
            q_values = discounted_returns(rewards, run_ids, cfg.gamma)
        else:
            q_values = rewards.copy()
        v_pred: np.ndarray | None = None
        for outer in range(1, cfg.n_outer + 1):
            _, v_pred = fit_v(q_values, v_pred, f"V pass {outer}")
            targets = rewards + cfg.gamma * next_in_run(v_pred, run_ids, fill=0.0)
            stage += 1
            q_booster, q_values = fit_predicting(SA, targets, cfg.q)
            report(f"Q pass {outer}")
        v_booster, v_pred = fit_v(q_values, v_pred, "V final")

        advantage = q_values - v_pred
        clip = cfg.advantage_clip if cfg.advantage_clip > 0 else None
        weights = awr_weights(advantage, cfg.beta, cfg.w_max, clip)
        policies = []
        for j, name in enumerate(self.actions):
            stage += 1
            policies.append(
                fit_booster(
                    S,
                    A[:, j],
                    cfg.policy,
                    seed=self._seed(stage),
                    weights=weights,
                    tree_method=cfg.tree_method,
                    n_jobs=cfg.n_jobs,
                )
            )
            report(f"policy {name}")

        self.q_booster_ = q_booster
        self.v_booster_ = v_booster
        self.policy_boosters_ = policies
        self.n_features_in_ = S.shape[1]
        self.training_stats_ = {
            "advantage_mean": float(advantage.mean()),
            "advantage_std": float(advantage.std()),
            "weight_mean": float(weights.mean()),
            "weight_at_max_fraction": float(np.mean(weights >= cfg.w_max)),
            "effective_sample_fraction": float(
                weights.sum() ** 2 / (len(weights) * (weights**2).sum())
            ),
            "v_mean": float(v_pred.mean()),
            "q_mean": float(q_values.mean()),
        }
        return self

    def _check_fitted(self) -> None:
        if not hasattr(self, "policy_boosters_"):
            raise RuntimeError("IQLPolicyModel is not fitted; call fit() or load()")

    def predict_actions(
        self,
        states: Any,
        low: Sequence[float] | None = None,
        high: Sequence[float] | None = None,
    ) -> np.ndarray:
        """Policy actions (n, n_actions) for states, clipped to ``low``/``high`` (default: the
        bounds given at construction)."""
        return self.clipped(self.raw_actions(states), low, high)

    def raw_actions(self, states: Any) -> np.ndarray:
        """The policy's actions (n, n_actions) for states, before any clip."""
        self._check_fitted()
        S = as_matrix(states, self.state_features)
        return np.column_stack([booster_predict(b, S) for b in self.policy_boosters_])

    def clipped(
        self,
        actions: np.ndarray,
        low: Sequence[float] | None = None,
        high: Sequence[float] | None = None,
    ) -> np.ndarray:
        """``actions`` clipped to ``low``/``high`` (default: the bounds given at construction;
        none: unclipped)."""
        low = low if low is not None else self.action_low
        high = high if high is not None else self.action_high
        if low is None and high is None:
            return actions
        return np.clip(
            actions,
            -np.inf if low is None else np.asarray(low, dtype=np.float64),
            np.inf if high is None else np.asarray(high, dtype=np.float64),
        )

    predict = predict_actions

    def predict_q(self, states: Any, actions: Any) -> np.ndarray:
        """Q̂(s, a) per row."""
        self._check_fitted()
        S = as_matrix(states, self.state_features)
        A = as_matrix(actions, self.actions)
        return booster_predict(self.q_booster_, np.hstack([S, A]))

    def predict_v(self, states: Any) -> np.ndarray:
        """V_τ(s) per row."""
        self._check_fitted()
        return booster_predict(self.v_booster_, as_matrix(states, self.state_features))

    # ------------------------------------------------------------------------------- storage

    def _files(self) -> dict[str, str]:
        files = {"q": "q.ubj", "v": "v.ubj"}
        for name in self.actions:
            files[f"policy:{name}"] = f"policy_{name}.ubj"
        return files

    def save(self, directory: Path | str) -> list[Path]:
        """Write ``q.ubj``, ``v.ubj``, ``policy_<action>.ubj`` and ``model.json``."""
        self._check_fitted()
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        boosters = [self.q_booster_, self.v_booster_, *self.policy_boosters_]
        paths = []
        import xgboost

        for booster, filename in zip(boosters, self._files().values(), strict=True):
            path = directory / filename
            with saving(path, xgboost.core.XGBoostError):
                booster.save_model(str(path))
            paths.append(path)
        meta = {
            "kind": self.kind,
            "plant": self.plant_id,
            "features": list(self.state_features),
            "actions": list(self.actions),
            "action_low": None if self.action_low is None else [float(v) for v in self.action_low],
            "action_high": None
            if self.action_high is None
            else [float(v) for v in self.action_high],
            "files": self._files(),
            "config": config_to_dict(self.config),
            "random_state": self.random_state,
            "training_stats": self.training_stats_,
            "versions": library_versions(),
        }
        paths.append(write_model_json(directory, meta))
        return paths

    @classmethod
    def load(
        cls,
        directory: Path | str,
        *,
        plant: Any = None,
        features: Sequence[str] | None = None,
        actions: Sequence[Any] | None = None,
        n_jobs: int | None = None,
    ) -> IQLPolicyModel:
        """Load a saved IQL model, refusing another plant, state features or actions.

        ``n_jobs`` sets the prediction threads (0: all cores; None: the saved config's).

        Raises:
            ArtifactError: Missing/corrupt files, another plant, other features or actions.
        """
        import xgboost

        directory = Path(directory)
        meta = read_model_json(directory, cls.kind)
        expected_actions = None if actions is None else [_name(a) for a in actions]
        check_model_identity(
            meta, directory, plant=plant, checks={"features": features, "actions": expected_actions}
        )
        model = cls(
            meta["features"],
            meta["actions"],
            meta["plant"],
            meta["action_low"],
            meta["action_high"],
            config_from_dict(IQLConfig, meta["config"], f"{directory}/model.json"),
            meta["random_state"],
        )
        boosters: list[xgboost.Booster] = []
        for filename in model._files().values():
            booster = xgboost.Booster()
            try:
                booster.load_model(str(directory / filename))
            except xgboost.core.XGBoostError as err:
                first = str(err).strip().splitlines()[0] if str(err).strip() else "unreadable"
                raise ArtifactError(f"cannot load '{directory / filename}': {first}") from None
            set_threads(booster, model.config.n_jobs if n_jobs is None else n_jobs)
            boosters.append(booster)
        model.q_booster_, model.v_booster_ = boosters[0], boosters[1]
        model.policy_boosters_ = boosters[2:]
        model.n_features_in_ = len(model.state_features)
        model.training_stats_ = dict(meta.get("training_stats", {}))
        return model


IQLPolicy = IQLPolicyModel
"""Alias (the name used in the interface notes)."""


# ------------------------------------------------------------------------------ training job


def train_iql(
    frame: pd.DataFrame,
    spec: PlantLike,
    config: IQLConfig | None = None,
    seed: int = 0,
    *,
    progress: Progress | None = None,
    training_predictions: Literal["cache", "trees"] = "cache",
) -> tuple[IQLPolicyModel, dict[str, Any]]:
    """Fit IQL on all but the last runs; report policy R² per action on the held-out runs.

    Args:
        frame: A dataset, rows grouped by run in step order.
        spec: The plant spec (``id``, ``state_features``, ``actions``, ``action_low``,
            ``action_high`` are read).
        config: IQL settings.
        seed: Root seed of the boosters.
        progress: ``progress(stage, stage_name=...)`` after each of
            :func:`iql_stage_count` booster fits.
        training_predictions: See :meth:`IQLPolicyModel.fit` (the same model either way).

    Returns:
        (fitted model, metrics). Metrics: ``policy_r2_holdout`` {action: R²},
        ``policy_r2_train``, ``q_r2_holdout`` (Q̂ against r + γ·V(s') on held-out runs),
        advantage/weight statistics, row/run counts, ``holdout_run_ids``, ``train_seconds``.
    """
    config = config if config is not None else IQLConfig()
    for column in ("run_id", "reward"):
        if column not in frame.columns:
            raise DatasetError(f"dataset has no column '{column}'")
    action_names = tuple(_name(a) for a in spec.actions)
    S = feature_matrix(frame, spec.state_features)
    A = feature_matrix(frame, action_names)
    rewards = frame["reward"].to_numpy(dtype=np.float64)
    run_ids = frame["run_id"].to_numpy()
    split = split_runs(run_ids, config.holdout_runs, config.holdout_fraction)
    model = IQLPolicyModel(
        spec.state_features,
        action_names,
        spec.id,
        np.asarray(spec.action_low, dtype=np.float64).tolist(),
        np.asarray(spec.action_high, dtype=np.float64).tolist(),
        config,
        seed,
    )
    started = time.perf_counter()
    model.fit(
        S[split.train],
        A[split.train],
        rewards[split.train],
        run_ids[split.train],
        progress=progress,
        training_predictions=training_predictions,
    )
    seconds = time.perf_counter() - started
    test_actions = model.predict_actions(S[split.test])
    train_actions = model.predict_actions(S[split.train])
    v_test = model.predict_v(S[split.test])
    q_targets = rewards[split.test] + config.gamma * next_in_run(v_test, run_ids[split.test])
    metrics: dict[str, Any] = {
        "policy_r2_holdout": {
            name: r2_score(A[split.test, j], test_actions[:, j])
            for j, name in enumerate(action_names)
        },
        "policy_r2_train": {
            name: r2_score(A[split.train, j], train_actions[:, j])
            for j, name in enumerate(action_names)
        },
        "q_r2_holdout": r2_score(q_targets, model.predict_q(S[split.test], A[split.test])),
        **model.training_stats_,
        "n_train_rows": int(split.train.sum()),
        "n_test_rows": int(split.test.sum()),
        "n_train_runs": len(split.train_runs),
        "n_test_runs": len(split.test_runs),
        "holdout_run_ids": list(split.test_runs),
        "train_seconds": seconds,
    }
    return model, metrics
