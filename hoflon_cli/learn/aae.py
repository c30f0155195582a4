"""Adversarial autoencoder: the data-manifold term φ_lat of HOFLON (docs/method.md §5.2).

Features are min-max scaled to [−1, 1] with a scaler fitted on the training runs (all but the
last runs of the dataset). The default ("code") variant, as the authors ran it:

- encoder  in→64 (tanh)→16 (tanh)→4 (linear); decoder 4→16 (tanh)→64 (tanh)→in (linear);
- discriminator 4→32 (LeakyReLU 0.2)→16 (LeakyReLU 0.2)→1 (sigmoid); prior z ~ N(0, I_4);
- Xavier-uniform weights, zero biases; Adam for the autoencoder and for the discriminator;
- per batch: (1) reconstruction MSE step on encoder+decoder; (2) discriminator step with
  BCE(D(z_prior), 1) + BCE(D(enc(x).detach()), 0); (3) generator step BCE(D(enc(x)), 1) on the
  encoder (taken by the autoencoder's optimiser; the decoder has no gradient then).

The "paper" variant: encoder in→64→32→4 with batch-norm and LeakyReLU(0.1), decoder
4→32→64→in with LeakyReLU(0.1) and a tanh output, and a WGAN critic with gradient penalty:
L_D = E[D(enc(x))] − E[D(z)] + λ·E[(‖∇D(ẑ)‖₂ − 1)²], ẑ = εz + (1−ε)enc(x); L_G = −E[D(enc(x))].

φ_lat(x) = mean over features of the squared reconstruction error, in the [−1, 1] scaled space
or in the dataset's own feature units ("raw"); docs/method.md §6 uses raw for poly, scaled for paper.

Everything random (initial weights, shuffling, prior samples, interpolation) draws from one
local ``torch.Generator`` seeded by ``random_state``, and training runs with a fixed thread
count and deterministic algorithms, so a seed gives identical weights on a CPU.

This module is long because the model, its three losses, its training loop and its file
format (weights, scaler and model.json, checked on load) are one unit.
"""

from __future__ import annotations

import copy
import pickle
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import pandas as pd

from hoflon_cli.config import config_from_dict, config_to_dict, require
from hoflon_cli.errors import ArtifactError, DatasetError
from hoflon_cli.learn.aae_scoring import (
    WEIGHTS_FILE,
    ManifoldPass,
    TorchPass,
    read_weights,
    scoring_arrays,
    write_weights,
)
from hoflon_cli.learn.aae_train import (
    Loop,
    deterministic_cpu,
    gan_discriminator_loss,
    gan_generator_loss,
    gradient_penalty,
    initialise,
    train_networks,
)
from hoflon_cli.learn.critic import Progress, check_holdout
from hoflon_cli.learn.features import (
    CONDITIONS,
    as_matrix,
    check_model_identity,
    feature_matrix,
    library_versions,
    minmax_scaler,
    read_model_json,
    saving,
    scaler_from_dict,
    scaler_to_dict,
    split_runs,
    write_model_json,
)

if TYPE_CHECKING:
    import torch

    from hoflon_cli.learn.features import PlantLike

__all__ = [
    "AAEConfig",
    "AdversarialAutoencoder",
    "train_aae",
    "architecture",
    "aae_feature_names",
    "gan_discriminator_loss",
    "gan_generator_loss",
    "gradient_penalty",
    "Space",
    "Scoring",
]

Space = Literal["scaled", "raw"]


@dataclass(frozen=True)
class AAEConfig:
    """Training settings of the adversarial autoencoder (defaults: the authors' code recipe).

    The paper's poly variant is ``variant = "paper"`` together with ``adam_beta1 = 0.5``,
    ``epochs = 250`` and ``patience = 20``.
    """

    features: Literal["default", "with_integrators"] = "default"
    """Feature set: the plant's aae_features, or aae_features_with_integrators (poly: 11)."""
    variant: Literal["code", "paper"] = "code"
    """Architecture and adversarial loss: the authors' code (GAN) or the paper's (WGAN-GP)."""
    latent_dim: int = 4
    """Size of the latent code (prior N(0, I))."""
    learning_rate: float = 1e-5
    """Adam learning rate of the encoder/decoder."""
    disc_learning_rate: float = 1e-5
    """Adam learning rate of the discriminator."""
    adam_beta1: float = 0.9
    """Adam β1 of both optimisers (the paper's variant uses 0.5)."""
    adam_beta2: float = 0.999
    """Adam β2 of both optimisers."""
    batch_size: int = 256
    """Rows per mini-batch."""
    epochs: int = 500
    """Maximum number of passes over the training rows."""
    patience: int = 0
    """Stop after this many epochs without a better validation MSE; 0 disables early stopping."""
    validation_runs: int = 5
    """With patience > 0: final training runs kept out of the gradient steps for validation."""
    gradient_penalty: float = 10.0
    """WGAN-GP weight λ (paper variant only)."""
    holdout_runs: int = 5
    """Number of final runs held out as the test set (used when holdout_fraction is 0)."""
    holdout_fraction: float = 0.0
    """If > 0, hold out ceil(fraction · n_runs) final runs instead of holdout_runs."""
    phi_space: Space = "raw"
    """Default space of φ_lat: "raw" (dataset units) or "scaled" ([−1, 1] min-max space)."""
    n_threads: int = 1
    """Torch CPU threads while training (fixed so results do not depend on the machine)."""

    condition: Literal["none", "target", "per-target", "deviation"] = "none"
    """What the model is conditioned on (a plant with grade changes, method.md §5.5): "none"
    (the plant's features), "target" (the set-point of every tracked output joins them),
    "per-target" (one model per target grade, each on the runs towards it) or "deviation" (one
    model on every run, in coordinates relative to each run's target: tracking errors and
    inputs minus the target grade's steady-state inputs)."""

    def __post_init__(self) -> None:
        require(
            self.condition in CONDITIONS,
            "condition",
            self.condition,
            "'none', 'target', 'per-target' or 'deviation'",
        )
        require(self.latent_dim >= 1, "latent_dim", self.latent_dim, ">= 1")
        require(self.learning_rate > 0, "learning_rate", self.learning_rate, "> 0")
        require(self.disc_learning_rate > 0, "disc_learning_rate", self.disc_learning_rate, "> 0")
        require(0 <= self.adam_beta1 < 1, "adam_beta1", self.adam_beta1, "in [0, 1)")
        require(0 <= self.adam_beta2 < 1, "adam_beta2", self.adam_beta2, "in [0, 1)")
        require(self.batch_size >= 2, "batch_size", self.batch_size, ">= 2")
        require(self.epochs >= 0, "epochs", self.epochs, ">= 0")
        require(self.patience >= 0, "patience", self.patience, ">= 0")
        require(self.validation_runs >= 1, "validation_runs", self.validation_runs, ">= 1")
        require(self.gradient_penalty >= 0, "gradient_penalty", self.gradient_penalty, ">= 0")
        require(self.n_threads >= 1, "n_threads", self.n_threads, ">= 1")
        check_holdout(self)


def aae_feature_names(spec: PlantLike, config: AAEConfig) -> tuple[str, ...]:
    """The plant's AAE feature names selected by ``config.features``."""
    if config.features == "with_integrators":
        return tuple(spec.aae_features_with_integrators)
    return tuple(spec.aae_features)


def architecture(variant: str, n_features: int, latent_dim: int = 4) -> dict[str, Any]:
    """JSON description of the three networks of a variant (saved beside the weights)."""
    if variant == "code":
        return {
            "variant": variant,
            "n_features": n_features,
            "latent_dim": latent_dim,
            "encoder": _mlp_spec([n_features, 64, 16, latent_dim], "tanh", 0.0, False, "linear"),
            "decoder": _mlp_spec([latent_dim, 16, 64, n_features], "tanh", 0.0, False, "linear"),
            "discriminator": _mlp_spec([latent_dim, 32, 16, 1], "leaky_relu", 0.2, False, "linear"),
            "adversary": "gan",
        }
    if variant == "paper":
        return {
            "variant": variant,
            "n_features": n_features,
            "latent_dim": latent_dim,
            "encoder": _mlp_spec(
                [n_features, 64, 32, latent_dim], "leaky_relu", 0.1, True, "linear"
            ),
            "decoder": _mlp_spec(
                [latent_dim, 32, 64, n_features], "leaky_relu", 0.1, False, "tanh"
            ),
            "discriminator": _mlp_spec([latent_dim, 32, 16, 1], "leaky_relu", 0.2, False, "linear"),
            "adversary": "wgan-gp",
        }
    raise ValueError(f"unknown AAE variant {variant!r}")


def _mlp_spec(
    sizes: list[int], hidden: str, slope: float, batch_norm: bool, output: str
) -> dict[str, Any]:
    # The GAN discriminator's sigmoid is folded into BCE-with-logits for numerical stability,
    # so its last layer is stored as linear.
    return {
        "sizes": sizes,
        "hidden": hidden,
        "slope": slope,
        "batch_norm": batch_norm,
        "output": output,
    }


def _build_mlp(spec: dict[str, Any]) -> torch.nn.Sequential:
    from torch import nn

    sizes = spec["sizes"]
    layers: list[nn.Module] = []
    for i, (n_in, n_out) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        layers.append(nn.Linear(n_in, n_out))
        if i < len(sizes) - 2:
            if spec["batch_norm"]:
                layers.append(nn.BatchNorm1d(n_out))
            layers.append(nn.Tanh() if spec["hidden"] == "tanh" else nn.LeakyReLU(spec["slope"]))
    if spec["output"] == "tanh":
        layers.append(nn.Tanh())
    return nn.Sequential(*layers)


def _build_networks(arch: dict[str, Any]) -> torch.nn.ModuleDict:
    from torch import nn

    return nn.ModuleDict(
        {
            "encoder": _build_mlp(arch["encoder"]),
            "decoder": _build_mlp(arch["decoder"]),
            "discriminator": _build_mlp(arch["discriminator"]),
        }
    )


# --------------------------------------------------------------------------------- the model


Scoring = Literal["numpy", "torch"]
"""How a fitted AAE scores rows (:mod:`~hoflon_cli.learn.aae_scoring`): NumPy float32 (no
torch; equal to the networks to float32 rounding) or torch's kernels called directly (equal to
the networks' modules bit for bit)."""


class AdversarialAutoencoder:
    """Adversarial autoencoder with the scikit-learn estimator contract.

    Scoring (:meth:`encode`, :meth:`reconstruct`, :meth:`reconstruction_error`) runs one of the
    lean passes of :mod:`~hoflon_cli.learn.aae_scoring`, never the modules: by default the
    modules' own kernels called directly (``scoring="torch"``: their outputs bit for bit), or
    NumPy float32 (``scoring="numpy"``: no torch; equal to float32 rounding). The torch
    networks are needed to train, to save and to score with torch; a model loaded with
    ``scoring="numpy"`` from a directory with ``weights.npz`` reads ``model.pt`` (and imports
    torch) only if they are asked for.

    Args:
        features: Feature names in column order (the plant's AAE features).
        plant_id: Plant id the model belongs to.
        config: Architecture variant and training settings.
        random_state: Seed of the local torch generator (weights, shuffling, prior samples).
        scoring: "numpy" or "torch" (:data:`Scoring`).
    """

    kind = "aae"

    def __init__(
        self,
        features: Sequence[str],
        plant_id: str = "",
        config: AAEConfig | None = None,
        random_state: int = 0,
        scoring: Scoring = "torch",
    ) -> None:
        if scoring not in ("numpy", "torch"):
            raise ValueError(f"scoring must be 'numpy' or 'torch', got {scoring!r}")
        self.features = tuple(features)
        self.plant_id = plant_id
        self.config = config if config is not None else AAEConfig()
        self.random_state = random_state
        self.scoring = scoring
        self._networks: torch.nn.ModuleDict | None = None
        self._torch_pass: TorchPass | None = None
        self._weights_file: Path | None = None

    # ------------------------------------------------------------------------------ training

    def fit(
        self,
        X: Any,
        *,
        validation: Any = None,
        progress: Progress | None = None,
        loop: Loop = "lean",
    ) -> AdversarialAutoencoder:
        """Fit the scaler and the three networks.

        Args:
            X: Training rows (DataFrame, or array in ``features`` order), raw dataset units.
            validation: Optional rows for early stopping (used when ``config.patience > 0``);
                the scaler is fitted on ``X`` and ``validation`` together.
            progress: ``progress(epoch, recon_loss=, adv_loss=, disc_loss=[, val_loss=])``
                after every epoch (epoch is 1-based; losses are means over the epoch's batches).
            loop: The training loop, "lean" or the "modules" reference: the same weights
                (:mod:`~hoflon_cli.learn.aae_train`).
        """
        import torch

        cfg = self.config
        train = as_matrix(X, self.features)
        val = as_matrix(validation, self.features) if validation is not None else None
        self.scaler_ = minmax_scaler((-1.0, 1.0)).fit(
            train if val is None else np.vstack([train, val])
        )
        self.architecture_ = architecture(cfg.variant, len(self.features), cfg.latent_dim)
        with deterministic_cpu(cfg.n_threads):
            generator = torch.Generator().manual_seed(int(self.random_state))
            networks = _build_networks(self.architecture_)
            initialise(networks, generator)
            self.history_ = train_networks(
                networks,
                self._scaled_tensor(train),
                None if val is None else self._scaled_tensor(val),
                generator,
                cfg,
                self.architecture_["adversary"],
                progress,
                loop,
            )
        networks.eval()
        self._networks, self._weights_file = networks, None
        self.lean_ = self._lean_pass(scoring_arrays(networks.state_dict()), "the networks")
        self.n_features_in_ = len(self.features)
        # the statistics and metrics of training come from torch, as they always have (NumPy
        # agrees to float32 rounding), so the artifacts stay what they were
        reference = self.with_scoring("torch")
        self.phi_stats_ = {
            space: _phi_stats(reference.reconstruction_error(train, space))
            for space in ("scaled", "raw")
        }
        return self

    def _scaled_tensor(self, rows: np.ndarray) -> torch.Tensor:
        import torch

        return torch.as_tensor(self.scaler_.transform(rows), dtype=torch.float32)

    def _lean_pass(self, arrays: dict[str, np.ndarray], source: str) -> ManifoldPass:
        return ManifoldPass(
            self.architecture_, arrays, self.scaler_.scale_, self.scaler_.min_, source
        )

    @property
    def networks_(self) -> torch.nn.ModuleDict:
        """The torch networks (encoder, decoder, discriminator) in eval mode.

        After a load from ``weights.npz`` they are read from ``model.pt`` on first use.

        Raises:
            ArtifactError: ``model.pt`` is missing or does not match the architecture.
        """
        if self._networks is None:
            if self._weights_file is None:
                raise AttributeError("networks_")  # not fitted (hasattr() is False)
            self._networks = _read_networks(self._weights_file, self.architecture_)
        return self._networks

    def with_scoring(self, scoring: Scoring) -> AdversarialAutoencoder:
        """The same fitted model scoring with ``scoring`` (a shallow copy; networks shared)."""
        if scoring not in ("numpy", "torch"):
            raise ValueError(f"scoring must be 'numpy' or 'torch', got {scoring!r}")
        if scoring == "torch" and self._torch_pass is None:
            self._torch_pass = TorchPass(self.networks_)  # read model.pt now, and once
        twin = copy.copy(self)
        twin.scoring = scoring
        return twin

    def __getstate__(self) -> dict[str, Any]:
        # the torch pass is rebuilt where needed; a numpy-scoring model that can re-read its
        # networks travels without them (and without torch)
        state = dict(self.__dict__)
        state["_torch_pass"] = None
        if self.scoring == "numpy" and self._weights_file is not None:
            state["_networks"] = None
        return state

    # ----------------------------------------------------------------------------- inference

    def _check_fitted(self) -> None:
        if not hasattr(self, "lean_"):
            raise RuntimeError("AdversarialAutoencoder is not fitted; call fit() or load()")

    def _scorer(self) -> ManifoldPass | TorchPass:
        if self.scoring == "numpy":
            return self.lean_
        if self._torch_pass is None:
            self._torch_pass = TorchPass(self.networks_)
        return self._torch_pass

    def _scaled_reconstruction(self, X: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(raw X, scaled X, scaled reconstruction), float64, without autograd."""
        self._check_fitted()
        raw = as_matrix(X, self.features)
        scaled = self.lean_.scale_rows(raw)
        return raw, scaled, self._scorer().reconstruct(scaled)

    def encode(self, X: Any) -> np.ndarray:
        """Latent codes (n, latent_dim) of raw-unit rows."""
        self._check_fitted()
        return self._scorer().encode(self.lean_.scale_rows(as_matrix(X, self.features)))

    def reconstruct(self, X: Any) -> np.ndarray:
        """Reconstructions of raw-unit rows, in raw units."""
        _, _, recon = self._scaled_reconstruction(X)
        return self.lean_.unscale_rows(recon)

    predict = reconstruct

    def reconstruction_error(self, X: Any, space: Space | None = None) -> np.ndarray:
        """φ_lat per row: mean over features of the squared reconstruction error.

        With ``scoring="numpy"`` a row's value does not depend on the other rows of the call;
        torch's kernels for one to three rows round differently from larger batches.

        Args:
            X: Rows in raw dataset units (DataFrame, or array (n, n_features) in feature order).
            space: "scaled" ([−1, 1] min-max space) or "raw" (dataset units); None uses
                ``config.phi_space``.

        Returns:
            float64 array (n,).
        """
        space = space if space is not None else self.config.phi_space
        if space not in ("scaled", "raw"):
            raise ValueError(f"space must be 'scaled' or 'raw', got {space!r}")
        raw, scaled, recon = self._scaled_reconstruction(X)
        if space == "scaled":
            return np.mean((recon - scaled) ** 2, axis=1)
        return np.mean((self.lean_.unscale_rows(recon) - raw) ** 2, axis=1)

    # ------------------------------------------------------------------------------- storage

    def save(self, directory: Path | str) -> list[Path]:
        """Write ``model.pt`` (state_dict), ``weights.npz``, ``scaler.json`` and ``model.json``."""
        import json

        import torch

        self._check_fitted()
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        weights = directory / "model.pt"
        with saving(weights, RuntimeError):  # torch reports a refused write as RuntimeError
            torch.save(self.networks_.state_dict(), weights)
        lean = directory / WEIGHTS_FILE
        with saving(lean):
            write_weights(lean, self.lean_.arrays)
        scaler = directory / "scaler.json"
        scaler.write_text(
            json.dumps(scaler_to_dict(self.scaler_), indent=2) + "\n", encoding="utf-8"
        )
        meta = {
            "kind": self.kind,
            "plant": self.plant_id,
            "features": list(self.features),
            "architecture": self.architecture_,
            "config": config_to_dict(self.config),
            "random_state": self.random_state,
            "phi_stats": self.phi_stats_,
            "history": self.history_,
            "versions": library_versions(torch=True),
        }
        return [weights, lean, scaler, write_model_json(directory, meta)]

    @classmethod
    def load(
        cls,
        directory: Path | str,
        *,
        plant: Any = None,
        features: Sequence[str] | None = None,
        scoring: Scoring = "torch",
    ) -> AdversarialAutoencoder:
        """Load a saved AAE, refusing another plant or other features.

        ``scoring="torch"`` reads ``model.pt`` (with ``weights_only=True``) now. With
        ``scoring="numpy"`` and a ``weights.npz`` (read without pickles) torch is not imported;
        an older artifact without that file has its scoring weights taken from ``model.pt``.

        Raises:
            ArtifactError: Missing/corrupt files, another plant, other features.
        """
        import json

        directory = Path(directory)
        meta = read_model_json(directory, cls.kind)
        check_model_identity(meta, directory, plant=plant, checks={"features": features})
        model = cls(
            meta["features"],
            meta["plant"],
            config_from_dict(AAEConfig, meta["config"], f"{directory}/model.json"),
            meta["random_state"],
            scoring,
        )
        try:
            scaler = scaler_from_dict(json.loads((directory / "scaler.json").read_text("utf-8")))
        except (OSError, ValueError, KeyError, TypeError, ArtifactError):
            raise ArtifactError(f"'{directory / 'scaler.json'}' is missing or invalid") from None
        model.architecture_ = meta["architecture"]
        model.scaler_ = scaler
        model._weights_file = directory / "model.pt"
        if scoring == "torch":
            model._torch_pass = TorchPass(model.networks_)  # read and check model.pt now
        lean = directory / WEIGHTS_FILE
        if lean.exists():
            arrays, source = read_weights(lean), f"'{lean}'"
        else:  # an artifact from before weights.npz: the scoring weights are in model.pt
            arrays = scoring_arrays(model.networks_.state_dict())
            source = f"'{model._weights_file}'"
        model.lean_ = model._lean_pass(arrays, source)
        model.history_ = meta.get("history", {})
        model.phi_stats_ = meta["phi_stats"]
        model.n_features_in_ = len(model.features)
        return model


def _read_networks(weights: Path, arch: dict[str, Any]) -> torch.nn.ModuleDict:
    """The networks of ``arch`` with the state_dict of ``weights`` (``weights_only=True``), in eval mode.

    Raises:
        ArtifactError: The file is missing, unreadable, or does not match the architecture.
    """
    import torch

    try:
        state = torch.load(weights, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise ArtifactError(f"'{weights}' is missing") from None
    except (OSError, RuntimeError, EOFError, pickle.UnpicklingError):
        raise ArtifactError(f"'{weights}' is not a readable torch state_dict") from None
    networks = _build_networks(arch)
    try:
        networks.load_state_dict(state, strict=True)
    except (RuntimeError, TypeError, AttributeError):
        raise ArtifactError(f"'{weights}' does not match the architecture in model.json") from None
    networks.eval()
    return networks


def _phi_stats(values: np.ndarray) -> dict[str, float]:
    stats = {"mean": float(values.mean()), "max": float(values.max())}
    for q in (50, 90, 95, 99):
        stats[f"p{q}"] = float(np.percentile(values, q))
    return stats


# ------------------------------------------------------------------------------ training job


def train_aae(
    frame: pd.DataFrame,
    spec: PlantLike,
    config: AAEConfig | None = None,
    seed: int = 0,
    *,
    progress: Progress | None = None,
    loop: Loop = "lean",
) -> tuple[AdversarialAutoencoder, dict[str, Any]]:
    """Fit the AAE on all but the last runs; report the test MSE on the held-out runs.

    Args:
        frame: A dataset, rows grouped by run in step order.
        spec: The plant spec (``id`` and the AAE feature lists are read).
        config: AAE settings.
        seed: Seed of the local torch generator.
        progress: Per-epoch callback (see :meth:`AdversarialAutoencoder.fit`).
        loop: The training loop, "lean" or the "modules" reference (the same weights).

    Returns:
        (fitted model, metrics). Metrics: ``test_mse`` (scaled space, the paper's figure),
        ``test_mse_raw``, ``train_mse``, ``train_mse_raw``, ``epochs_run``, final losses,
        row/run counts, ``holdout_run_ids``, ``phi_train_p95_scaled``/``_raw``,
        ``train_seconds``.
    """
    config = config if config is not None else AAEConfig()
    if "run_id" not in frame.columns:
        raise DatasetError("dataset has no column 'run_id'")
    features = aae_feature_names(spec, config)
    X = feature_matrix(frame, features)
    run_ids = frame["run_id"].to_numpy()
    split = split_runs(run_ids, config.holdout_runs, config.holdout_fraction)
    fit_mask, val_mask = split.train, None
    if config.patience > 0:
        inner = split_runs(run_ids[split.train], config.validation_runs)
        fit_mask = split.train.copy()
        fit_mask[split.train] = inner.train
        val_mask = split.train.copy()
        val_mask[split.train] = inner.test
    started = time.perf_counter()
    model = AdversarialAutoencoder(features, spec.id, config, seed).fit(
        X[fit_mask],
        validation=X[val_mask] if val_mask is not None else None,
        progress=progress,
        loop=loop,
    )
    seconds = time.perf_counter() - started
    history = model.history_
    phi = model.with_scoring("torch").reconstruction_error  # as in fit(): the reference pass
    metrics: dict[str, Any] = {
        "test_mse": float(phi(X[split.test], "scaled").mean()),
        "test_mse_raw": float(phi(X[split.test], "raw").mean()),
        "train_mse": float(phi(X[split.train], "scaled").mean()),
        "train_mse_raw": float(phi(X[split.train], "raw").mean()),
        "epochs_run": history["epochs_run"],
        "final_recon_loss": history["recon_loss"][-1] if history["recon_loss"] else None,
        "final_adv_loss": history["adv_loss"][-1] if history["adv_loss"] else None,
        "final_disc_loss": history["disc_loss"][-1] if history["disc_loss"] else None,
        "n_train_rows": int(split.train.sum()),
        "n_test_rows": int(split.test.sum()),
        "n_train_runs": len(split.train_runs),
        "n_test_runs": len(split.test_runs),
        "holdout_run_ids": list(split.test_runs),
        "features": list(features),
        "phi_space": config.phi_space,
        "phi_train_p95_scaled": model.phi_stats_["scaled"]["p95"],
        "phi_train_p95_raw": model.phi_stats_["raw"]["p95"],
        "train_seconds": seconds,
    }
    if "best_epoch" in history:
        metrics["best_epoch"] = history["best_epoch"]
    return model, metrics
