"""A sparse Gaussian-process Q-critic: mean and standard deviation (docs/method.md §5.4).

The HOFLON-sGP variant of the method's authors: a GP on the critic's features with a Matérn-5/2
kernel (one length scale per feature, an output scale and a noise variance), approximated by
Titsias' variational bound with M inducing inputs at k-means centres of the training rows
(SGPR). Its hyper-parameters are fitted with GPyTorch (``InducingPointKernel``, whose exact
marginal likelihood is the collapsed Titsias bound) on standardised features and returns; the
inducing inputs stay at their k-means centres.

After the fit the posterior is computed once, in float64 NumPy, and the model keeps only what a
prediction needs: the inducing inputs Z, the kernel's hyper-parameters, α and W with

    μ(x) = k(x, Z)·α,          σ²(x) = s² − ‖P·k(Z, x)‖² + ‖Q·k(Z, x)‖²

with α = (σ²K_ZZ + K_ZX K_XZ)⁻¹ K_ZX y, PᵀP = K_ZZ⁻¹ and QᵀQ = (K_ZZ + σ⁻² K_ZX K_XZ)⁻¹ (the
SGPR/DTC predictive distribution of the latent function; with Z = X it is the exact GP's),
computed in the stable form of :func:`_posterior`. So the
controller scores candidates without torch in the process, as fast as a few matrix products,
and the saved model is a handful of ``.npy`` files (deterministic bytes) and ``model.json``.
σ is the latent function's standard deviation (what the critic does not know); the 95 %
intervals of the hold-out returns add the noise variance.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from hoflon_cli.config import config_from_dict, config_to_dict
from hoflon_cli.errors import ArtifactError
from hoflon_cli.learn.critic import CriticConfig, Progress, SparseGPConfig, return_stats
from hoflon_cli.learn.features import (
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
    from hoflon_cli.learn.features import PlantLike

__all__ = ["SparseGPCritic", "matern52", "train_sparse_gp_critic"]

_ARRAYS = ("inducing", "lengthscale", "alpha", "p", "q", "x_mean", "x_std")
"""The arrays a fitted model saves, one ``gp_<name>.npy`` each."""


def matern52(a: np.ndarray, b: np.ndarray, lengthscale: np.ndarray, scale: float) -> np.ndarray:
    """Matérn-5/2 kernel matrix between rows of ``a`` (n, d) and ``b`` (m, d), ARD, float64."""
    a = np.asarray(a, dtype=np.float64) / lengthscale
    b = np.asarray(b, dtype=np.float64) / lengthscale
    sq = (a * a).sum(1)[:, None] + (b * b).sum(1)[None, :] - 2.0 * (a @ b.T)
    r = np.sqrt(5.0 * np.maximum(sq, 0.0))
    return scale * (1.0 + r + r * r / 3.0) * np.exp(-r)


class SparseGPCritic:
    """Sparse-GP Q-critic with the scikit-learn estimator contract and a standard deviation.

    Args:
        features: Feature names in column order (the plant's ``critic_features``).
        plant_id: Plant id the model belongs to.
        config: The critic settings (``config.gp`` holds the GP's own).
        random_state: Seed of the k-means centres, the row subsample and torch.
    """

    kind = "critic"
    model = "sparse-gp"

    def __init__(
        self,
        features: Sequence[str],
        plant_id: str = "",
        config: CriticConfig | None = None,
        random_state: int = 0,
    ) -> None:
        self.features = tuple(features)
        self.plant_id = plant_id
        self.config = config if config is not None else CriticConfig(model="sparse-gp")
        self.random_state = random_state

    # ------------------------------------------------------------------------------- fitting

    def fit(self, X: Any, y: np.ndarray, *, progress: Progress | None = None) -> SparseGPCritic:
        """Fit the hyper-parameters on the Titsias bound, then the posterior (module docstring)."""
        import torch

        matrix = as_matrix(X, self.features)
        y = np.asarray(y, dtype=np.float64)
        if y.shape != (len(matrix),):
            raise ValueError(f"y must have shape ({len(matrix)},), got {y.shape}")
        gp = self.config.gp
        self.x_mean_ = matrix.mean(axis=0)
        std = matrix.std(axis=0)
        self.x_std_ = np.where(std > 0, std, 1.0)
        self.y_mean_, self.y_std_ = float(y.mean()), float(y.std() or 1.0)
        x = (matrix - self.x_mean_) / self.x_std_
        t = (y - self.y_mean_) / self.y_std_
        self.inducing_ = _kmeans_centres(x, gp.inducing, self.random_state)
        threads = torch.get_num_threads()
        torch.set_num_threads(max(1, self.config.n_jobs))
        try:
            hyper = _fit_hyper(x, t, self.inducing_, gp, self.random_state, progress)
        finally:
            torch.set_num_threads(threads)
        self.lengthscale_, self.outputscale_, self.noise_ = hyper
        self.alpha_, self.p_, self.q_ = _posterior(x, t, self.inducing_, *hyper, gp.jitter)
        self.n_features_in_ = matrix.shape[1]
        self.return_stats_ = return_stats(y)
        return self

    def _check_fitted(self) -> None:
        if not hasattr(self, "alpha_"):
            raise RuntimeError("SparseGPCritic is not fitted; call fit() or load()")

    # ---------------------------------------------------------------------------- prediction

    def predict_mean_std(self, X: Any) -> tuple[np.ndarray, np.ndarray]:
        """Posterior mean and standard deviation of Q̂ for each row of ``X`` (return units)."""
        self._check_fitted()
        x = (as_matrix(X, self.features) - self.x_mean_) / self.x_std_
        k = matern52(x, self.inducing_, self.lengthscale_, self.outputscale_)
        mean = k @ self.alpha_
        a, b = k @ self.p_.T, k @ self.q_.T
        var = self.outputscale_ - np.einsum("ij,ij->i", a, a) + np.einsum("ij,ij->i", b, b)
        std = np.sqrt(np.maximum(var, 0.0))
        return self.y_mean_ + self.y_std_ * mean, self.y_std_ * std

    def predict(self, X: Any) -> np.ndarray:
        """Posterior mean Q̂ for each row of ``X``."""
        return self.predict_mean_std(X)[0]

    def predict_std(self, X: Any, *, noise: bool = False) -> np.ndarray:
        """Posterior standard deviation of Q̂ (``noise``: of a return, adding the noise)."""
        std = self.predict_mean_std(X)[1]
        if noise:
            std = np.sqrt(std * std + self.noise_ * self.y_std_**2)
        return std

    # ------------------------------------------------------------------------------ storage

    def save(self, directory: Path | str) -> list[Path]:
        """Write ``gp_<array>.npy`` files and ``model.json`` into ``directory``."""
        self._check_fitted()
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        paths = []
        for name in _ARRAYS:
            path = directory / f"gp_{name}.npy"
            with saving(path):
                np.save(path, np.ascontiguousarray(getattr(self, f"{name}_")), allow_pickle=False)
            paths.append(path)
        meta = {
            "kind": self.kind,
            "model": self.model,
            "plant": self.plant_id,
            "features": list(self.features),
            "target": f"discounted Monte-Carlo return, gamma={self.config.gamma}, truncated",
            "config": config_to_dict(self.config),
            "random_state": self.random_state,
            "gp": {
                "outputscale": self.outputscale_,
                "noise": self.noise_,
                "y_mean": self.y_mean_,
                "y_std": self.y_std_,
            },
            "return_stats": self.return_stats_,
            "versions": library_versions(torch=True),
        }
        return [*paths, write_model_json(directory, meta)]

    @classmethod
    def load(
        cls,
        directory: Path | str,
        *,
        plant: Any = None,
        features: Sequence[str] | None = None,
        n_jobs: int | None = None,
    ) -> SparseGPCritic:
        """Load a saved sparse-GP critic (NumPy only), refusing another plant or features."""
        meta = read_model_json(directory, cls.kind)
        check_model_identity(meta, directory, plant=plant, checks={"features": features})
        source = f"{directory}/model.json"
        model = cls(
            meta["features"],
            meta["plant"],
            config_from_dict(CriticConfig, meta["config"], source),
            meta["random_state"],
        )
        for name in _ARRAYS:
            path = Path(directory) / f"gp_{name}.npy"
            try:
                setattr(model, f"{name}_", np.load(path, allow_pickle=False))
            except (OSError, ValueError, EOFError) as err:  # EOFError: a truncated file
                raise ArtifactError(f"cannot load '{path}': {err}") from None
        try:
            gp = meta["gp"]
            model.outputscale_ = float(gp["outputscale"])
            model.noise_ = float(gp["noise"])
            model.y_mean_, model.y_std_ = float(gp["y_mean"]), float(gp["y_std"])
        except (KeyError, TypeError, ValueError):
            raise ArtifactError(f"'{source}' lacks the GP's hyper-parameters") from None
        d, m = len(model.features), len(model.inducing_)
        shapes = {
            "inducing": (m, d),
            "lengthscale": (d,),
            "alpha": (m,),
            "p": (m, m),
            "q": (m, m),
            "x_mean": (d,),
            "x_std": (d,),
        }
        for name, shape in shapes.items():
            if getattr(model, f"{name}_").shape != shape:
                raise ArtifactError(f"'{directory}/gp_{name}.npy' does not have shape {shape}")
        model.n_features_in_ = d
        model.return_stats_ = dict(meta["return_stats"])
        return model


# ------------------------------------------------------------------------------- internals


def _kmeans_centres(x: np.ndarray, m: int, seed: int) -> np.ndarray:
    """M k-means centres of the rows (all distinct rows when there are no more than M)."""
    unique = np.unique(x, axis=0)
    if len(unique) <= m:
        return unique
    from sklearn.cluster import KMeans

    km = KMeans(n_clusters=m, n_init=1, max_iter=100, random_state=seed)
    return np.asarray(km.fit(x).cluster_centers_, dtype=np.float64)


def _fit_hyper(
    x: np.ndarray,
    t: np.ndarray,
    inducing: np.ndarray,
    gp: SparseGPConfig,
    seed: int,
    progress: Progress | None,
) -> tuple[np.ndarray, float, float]:
    """Length scales, output scale and noise variance maximising the Titsias bound (GPyTorch)."""
    import gpytorch
    import torch

    torch.manual_seed(seed)
    if gp.max_rows and len(x) > gp.max_rows:
        rows = np.linspace(0, len(x) - 1, gp.max_rows).round().astype(np.int64)
        x, t = x[rows], t[rows]
    train_x = torch.as_tensor(x, dtype=torch.float64)
    train_y = torch.as_tensor(t, dtype=torch.float64)
    d = x.shape[1]

    class _SGPR(gpytorch.models.ExactGP):
        def __init__(self, likelihood: Any) -> None:
            super().__init__(train_x, train_y, likelihood)
            self.mean_module = gpytorch.means.ZeroMean()
            base = gpytorch.kernels.ScaleKernel(
                gpytorch.kernels.MaternKernel(nu=2.5, ard_num_dims=d)
            )
            self.covar_module = gpytorch.kernels.InducingPointKernel(
                base, inducing_points=torch.as_tensor(inducing), likelihood=likelihood
            )

        def forward(self, z: Any) -> Any:
            return gpytorch.distributions.MultivariateNormal(
                self.mean_module(z), self.covar_module(z)
            )

    likelihood = gpytorch.likelihoods.GaussianLikelihood()
    model = _SGPR(likelihood).double()
    model.covar_module.inducing_points.requires_grad_(False)  # stay at the k-means centres
    base = model.covar_module.base_kernel
    base.base_kernel.lengthscale = torch.full((1, d), math.sqrt(d), dtype=torch.float64)
    likelihood.noise = torch.tensor(0.1, dtype=torch.float64)
    model.train()
    likelihood.train()
    trained = [p for p in model.parameters() if p.requires_grad]
    optimizer = torch.optim.Adam(trained, lr=gp.learning_rate)
    mll = gpytorch.mlls.ExactMarginalLogLikelihood(likelihood, model)
    # the bound's low-rank-plus-diagonal covariance is factorised through its M × M capacitance
    # matrix (Woodbury): exact, no conjugate gradients, and O(N·M²) a step
    for i in range(gp.iterations):
        optimizer.zero_grad()
        loss = -mll(model(train_x), train_y)
        loss.backward()
        optimizer.step()
        if progress is not None:
            progress(i + 1, loss=float(loss.detach()))
    return (
        base.base_kernel.lengthscale.detach().numpy().reshape(d).astype(np.float64),
        float(base.outputscale.detach()),
        float(likelihood.noise.detach()),
    )


def _posterior(
    x: np.ndarray,
    t: np.ndarray,
    inducing: np.ndarray,
    lengthscale: np.ndarray,
    outputscale: float,
    noise: float,
    jitter: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """α, P and Q of the module docstring, on every training row, in float64.

    The stable form of the SGPR posterior: L = chol(K_ZZ), V = L⁻¹K_ZX, B = I + VVᵀ/σ²,
    L_B = chol(B); then P = L⁻¹, Q = L_B⁻¹L⁻¹ and α = Qᵀ L_B⁻¹ V y / σ² (never the product
    K_ZX K_XZ, whose condition number is the square of K's).
    """
    from scipy.linalg import cholesky, solve_triangular

    m = len(inducing)
    eye = np.eye(m)
    k_zz = matern52(inducing, inducing, lengthscale, outputscale) + jitter * outputscale * eye
    chol = cholesky(k_zz, lower=True)
    p = solve_triangular(chol, eye, lower=True)
    b = eye.copy()
    vy = np.zeros(m)
    for start in range(0, len(x), 8192):  # V in blocks: a few MB at a time
        block = slice(start, start + 8192)
        v = p @ matern52(inducing, x[block], lengthscale, outputscale)
        b += (v @ v.T) / noise
        vy += v @ t[block]
    chol_b = cholesky(0.5 * (b + b.T), lower=True)
    q = solve_triangular(chol_b, p, lower=True)
    alpha = q.T @ solve_triangular(chol_b, vy, lower=True) / noise
    return alpha, p, q


# ------------------------------------------------------------------------------ training job


def train_sparse_gp_critic(
    frame: pd.DataFrame,
    spec: PlantLike,
    config: CriticConfig,
    seed: int = 0,
    *,
    progress: Progress | None = None,
) -> tuple[SparseGPCritic, dict[str, Any]]:
    """Fit the sparse-GP critic on all but the last runs and score it on the held-out runs.

    Metrics as :func:`~hoflon_cli.learn.critic.train_critic` (R² and RMSE on the whole
    held-out runs, R² on the training rows), with ``coverage95_holdout_runs`` (held-out returns
    inside μ ± 1.96·√(σ² + noise)), ``coverage95_latent_holdout_runs`` (the same with σ alone)
    and the mean σ on held-out and training rows.
    """
    from hoflon_cli.learn.ensemble import interval_coverage

    features = tuple(spec.critic_features)
    X = feature_matrix(frame, features)
    run_ids = frame["run_id"].to_numpy()
    returns = discounted_returns(frame["reward"].to_numpy(), run_ids, config.gamma)
    split = split_runs(run_ids, config.holdout_runs, config.holdout_fraction)
    started = time.perf_counter()
    critic = SparseGPCritic(features, spec.id, config, seed).fit(
        X[split.train], returns[split.train], progress=progress
    )
    seconds = time.perf_counter() - started
    mean, std = critic.predict_mean_std(X[split.test])
    total = critic.predict_std(X[split.test], noise=True)
    truth = returns[split.test]
    metrics: dict[str, Any] = {
        "model": "sparse-gp",
        "r2_holdout_runs": r2_score(truth, mean),
        "rmse_holdout_runs": float(np.sqrt(np.mean((truth - mean) ** 2))),
        "r2_train": r2_score(returns[split.train], critic.predict(X[split.train])),
        "coverage95_holdout_runs": interval_coverage(truth, mean, total),
        "coverage95_latent_holdout_runs": interval_coverage(truth, mean, std),
        "sigma_holdout_mean": float(std.mean()),
        "sigma_train_mean": float(critic.predict_std(X[split.train]).mean()),
        "inducing": len(critic.inducing_),
        "n_train_rows": int(split.train.sum()),
        "n_test_rows": int(split.test.sum()),
        "n_train_runs": len(split.train_runs),
        "n_test_runs": len(split.test_runs),
        "holdout_run_ids": list(split.test_runs),
        "return_mean": critic.return_stats_["mean"],
        "return_std": critic.return_stats_["std"],
        "train_seconds": seconds,
    }
    return critic, metrics
