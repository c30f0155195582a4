"""The AAE's scoring passes: φ_lat without nn.Module calls, in NumPy or torch (docs/method.md §5.2).

Scoring a few hundred candidates through the autoencoder's ``nn.Module`` calls costs ≈ 0.3 ms
per call whatever the row count (module dispatch, inference mode); the networks are tiny. Two
lean passes hold the encoder and the decoder of a fitted
:class:`~hoflon_cli.learn.aae.AdversarialAutoencoder`, taken once from its state_dict, with
the layer order and activations of ``aae._build_networks`` for both variants (linear layers,
tanh or LeakyReLU, batch-norm in eval mode, a tanh output for the paper variant):

- :class:`ManifoldPass`, NumPy float32: needs no torch at all (weights from ``weights.npz``).
  Its outputs equal the torch networks' to float32 rounding, not bit for bit (MKL and OpenBLAS
  round matrix products differently), so decisions that hinge on φ_lat's last bits can differ;
- :class:`TorchPass`: the same torch kernels the modules call, called directly, so its outputs
  are the modules' bit for bit.

``tests/learn/test_aae_scoring.py`` checks both against the modules, for both variants and
both plants' feature counts. In both, the min-max scaling is scikit-learn's arithmetic
(``x·scale_ + min_`` and back), without its per-call input validation.

A row's result in :class:`ManifoldPass` never depends on the rows that share its call, on any
CPU: its dense layers are a compiled loop (:func:`dense_kernel`) that sums each output over the
inputs in one fixed order, row by row. BLAS gives no such promise: OpenBLAS rounds a one-row
product (GEMV) differently from a many-row one (GEMM), and on some CPUs (seen on an AMD EPYC
with OpenBLAS 0.3.31) its GEMM rounds a row differently with its position and alignment in the
batch. Everything else is elementwise.

(torch's kernels for one to three rows round differently from larger batches; the objective
pads such calls, ``hoflon_cli.control.objective.MIN_AAE_ROWS``.)

``weights.npz`` (written beside ``model.pt`` at save time) stores the state_dict entries of the
encoder and the decoder under their torch names, as float32, in a zip with fixed timestamps (the
same weights give the same bytes). It is read with ``allow_pickle=False``.
"""

from __future__ import annotations

import io
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hoflon_cli.errors import ArtifactError
from hoflon_cli.jit import compiled

if TYPE_CHECKING:
    import torch

__all__ = [
    "WEIGHTS_FILE",
    "CHUNK_ROWS",
    "ManifoldPass",
    "TorchPass",
    "expected_shapes",
    "scoring_arrays",
    "write_weights",
    "read_weights",
]

WEIGHTS_FILE = "weights.npz"
"""Name of the float32 scoring weights beside ``model.pt``."""

CHUNK_ROWS = 128
"""Rows per chunk of a long batch (each layer's activations stay in cache)."""

_NETWORKS = ("encoder", "decoder")
_BATCH_NORM_ENTRIES = ("weight", "bias", "running_mean", "running_var")
_BATCH_NORM_EPS = 1e-5
"""torch.nn.BatchNorm1d's default eps (``aae._build_mlp`` keeps it)."""
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)


@dataclass(frozen=True)
class _Layer:
    """One step of a network: an affine map (linear or batch-norm) or an activation."""

    kind: str
    """"linear", "scale" (batch-norm in eval mode), "tanh" or "leaky_relu"."""
    a: np.ndarray | None = None
    """Linear: weight (in, out), C-contiguous; scale: the per-feature factor."""
    b: np.ndarray | None = None
    """Linear: bias (out,); scale: the per-feature offset."""
    slope: np.float32 = np.float32(0.0)
    """LeakyReLU's negative slope."""


def _entry_names(spec: Mapping[str, Any]) -> list[tuple[str, int]]:
    """(kind, Sequential index) of each layer of ``aae._build_mlp(spec)``, in order."""
    sizes = spec["sizes"]
    names: list[tuple[str, int]] = []
    index = 0
    for i in range(len(sizes) - 1):
        names.append(("linear", index))
        index += 1
        if i < len(sizes) - 2:
            if spec["batch_norm"]:
                names.append(("batch_norm", index))
                index += 1
            names.append((spec["hidden"], index))
            index += 1
    if spec["output"] == "tanh":
        names.append(("tanh", index))
    return names


def expected_shapes(architecture: Mapping[str, Any]) -> dict[str, tuple[int, ...]]:
    """State_dict names and shapes of the scoring weights (encoder and decoder) of a variant."""
    shapes: dict[str, tuple[int, ...]] = {}
    for network in _NETWORKS:
        spec = architecture[network]
        sizes = iter(spec["sizes"][1:])
        n_in = spec["sizes"][0]
        for kind, index in _entry_names(spec):
            prefix = f"{network}.{index}."
            if kind == "linear":
                n_out = next(sizes)
                shapes[prefix + "weight"] = (n_out, n_in)
                shapes[prefix + "bias"] = (n_out,)
                n_in = n_out
            elif kind == "batch_norm":
                for entry in _BATCH_NORM_ENTRIES:
                    shapes[prefix + entry] = (n_in,)
    return shapes


def scoring_arrays(state_dict: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """The encoder's and decoder's entries of a torch state_dict as float32 arrays (copies).

    Batch-norm's ``num_batches_tracked`` counters are left out (eval mode does not read them).
    """
    arrays = {}
    for name, value in state_dict.items():
        if name.split(".", 1)[0] in _NETWORKS and not name.endswith("num_batches_tracked"):
            arrays[name] = np.array(value.detach().cpu().numpy(), dtype=np.float32)
    return arrays


def write_weights(path: Path, arrays: Mapping[str, np.ndarray]) -> Path:
    """Write ``arrays`` as an ``.npz`` whose bytes depend only on the arrays (fixed timestamps)."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_STORED) as archive:
        for name in sorted(arrays):
            buffer = io.BytesIO()
            np.lib.format.write_array(
                buffer, np.ascontiguousarray(arrays[name]), allow_pickle=False
            )
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_DATE)
            info.external_attr = 0o644 << 16
            archive.writestr(info, buffer.getvalue())
    return path


def read_weights(path: Path) -> dict[str, np.ndarray]:
    """Read a :func:`write_weights` file (no pickles).

    Raises:
        ArtifactError: Missing, unreadable, or holding object arrays.
    """
    try:
        with np.load(path, allow_pickle=False) as archive:
            return {name: archive[name] for name in archive.files}
    except FileNotFoundError:
        raise ArtifactError(f"'{path}' is missing") from None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError):
        raise ArtifactError(f"'{path}' is not a readable weights file") from None


class ManifoldPass:
    """The encoder and decoder of a fitted AAE as float32 NumPy layers, with its min-max scaler.

    Args:
        architecture: The model's architecture (``aae.architecture``; ``model.json``).
        arrays: State_dict entries of the encoder and decoder (:func:`scoring_arrays`).
        scale: The scaler's per-feature factor (scikit-learn ``MinMaxScaler.scale_``).
        offset: The scaler's per-feature offset (``MinMaxScaler.min_``).
        source: What the arrays were read from, for error messages.

    Raises:
        ArtifactError: The arrays do not match the architecture (names, shapes, dtype).
    """

    def __init__(
        self,
        architecture: Mapping[str, Any],
        arrays: Mapping[str, np.ndarray],
        scale: np.ndarray,
        offset: np.ndarray,
        source: str = "the weights",
    ) -> None:
        expected = expected_shapes(architecture)
        have = {name: tuple(np.shape(value)) for name, value in arrays.items()}
        if have != expected or any(
            np.asarray(value).dtype != np.float32 for value in arrays.values()
        ):
            raise ArtifactError(f"{source} does not match the architecture in model.json")
        self.arrays = {name: np.asarray(value) for name, value in arrays.items()}
        self.n_features = int(architecture["n_features"])
        self.scale = np.asarray(scale, dtype=np.float64)
        self.offset = np.asarray(offset, dtype=np.float64)
        if self.scale.shape != (self.n_features,) or self.offset.shape != (self.n_features,):
            raise ArtifactError(f"the scaler does not have {self.n_features} features")
        self.encoder = self._layers(architecture, "encoder")
        self.decoder = self._layers(architecture, "decoder")

    def _layers(self, architecture: Mapping[str, Any], network: str) -> tuple[_Layer, ...]:
        spec = architecture[network]
        layers = []
        for kind, index in _entry_names(spec):
            prefix = f"{network}.{index}."
            if kind == "linear":
                weight = self.arrays[prefix + "weight"]
                layers.append(
                    _Layer("linear", np.ascontiguousarray(weight.T), self.arrays[prefix + "bias"])
                )
            elif kind == "batch_norm":
                # torch's eval-mode batch-norm: x·α + β with α = γ/√(σ² + ε), β = b − μ·α
                mean, var, gamma, beta = (
                    self.arrays[prefix + name]
                    for name in ("running_mean", "running_var", "weight", "bias")
                )
                alpha = (gamma / np.sqrt(var + np.float32(_BATCH_NORM_EPS))).astype(np.float32)
                layers.append(_Layer("scale", alpha, (beta - mean * alpha).astype(np.float32)))
            elif kind == "tanh":
                layers.append(_Layer("tanh"))
            else:
                layers.append(_Layer("leaky_relu", slope=np.float32(spec["slope"])))
        return tuple(layers)

    # ------------------------------------------------------------------------------ scoring

    def scale_rows(self, raw: np.ndarray) -> np.ndarray:
        """Raw rows in the [−1, 1] space, as scikit-learn's ``MinMaxScaler.transform`` does."""
        scaled = raw * self.scale
        scaled += self.offset
        return scaled

    def unscale_rows(self, scaled: np.ndarray) -> np.ndarray:
        """Rows of the [−1, 1] space in raw units (``MinMaxScaler.inverse_transform``)."""
        raw = scaled - self.offset
        raw /= self.scale
        return raw

    @staticmethod
    def _run(layers: tuple[_Layer, ...], h: np.ndarray) -> np.ndarray:
        for layer in layers:
            if layer.kind == "linear":
                out = np.empty((len(h), layer.a.shape[1]), dtype=np.float32)
                dense_kernel(np.ascontiguousarray(h), layer.a, layer.b, out)
                h = out
            elif layer.kind == "scale":
                h *= layer.a
                h += layer.b
            elif layer.kind == "tanh":
                np.tanh(h, out=h)
            else:
                np.maximum(h, h * layer.slope, out=h)
        return h

    def _apply(self, scaled: np.ndarray, layers: tuple[_Layer, ...]) -> np.ndarray:
        """``layers`` applied to scaled rows, float32 inside, float64 out."""
        x = scaled.astype(np.float32)
        if len(x) <= CHUNK_ROWS:
            out = self._run(layers, x)
        else:  # in chunks that stay in cache
            chunks = np.array_split(x, -(-len(x) // CHUNK_ROWS))
            out = np.concatenate([self._run(layers, chunk) for chunk in chunks])
        return out.astype(np.float64)

    def encode(self, scaled: np.ndarray) -> np.ndarray:
        """Latent codes (n, latent_dim) of scaled rows (n, n_features), float64."""
        return self._apply(scaled, self.encoder)

    def reconstruct(self, scaled: np.ndarray) -> np.ndarray:
        """Scaled reconstructions of scaled rows, float64."""
        return self._apply(scaled, self.encoder + self.decoder)


@compiled
def dense_kernel(h, a, b, out):  # pragma: no cover - compiled
    """``out = h @ a + b`` in float32, each output summed over j = 0 … m−1 in that order."""
    n, m = h.shape
    o = a.shape[1]
    for r in range(n):
        for c in range(o):
            out[r, c] = 0.0
        for j in range(m):
            x = h[r, j]
            for c in range(o):
                out[r, c] += x * a[j, c]
        for c in range(o):
            out[r, c] += b[c]


class TorchPass:
    """The encoder and decoder as direct calls of the kernels their modules call (eval mode).

    Bit-identical to ``decoder(encoder(x))`` on the modules under ``torch.inference_mode``
    (the same ops on the same tensors), without the per-module call overhead. The layers use
    detached views of the networks' parameters.

    Args:
        networks: The fitted networks (``encoder``, ``decoder``), in eval mode.
    """

    def __init__(self, networks: torch.nn.ModuleDict) -> None:
        self.encoder = _torch_steps(networks["encoder"])
        self.decoder = _torch_steps(networks["decoder"])

    @staticmethod
    def _run(steps: tuple[Any, ...], scaled: np.ndarray) -> np.ndarray:
        import torch

        with torch.inference_mode():
            h = torch.from_numpy(scaled.astype(np.float32))
            for step in steps:
                h = step(h)
            return h.numpy().astype(np.float64)

    def encode(self, scaled: np.ndarray) -> np.ndarray:
        """Latent codes of scaled rows, float64."""
        return self._run(self.encoder, scaled)

    def reconstruct(self, scaled: np.ndarray) -> np.ndarray:
        """Scaled reconstructions of scaled rows, float64."""
        return self._run(self.encoder + self.decoder, scaled)


def _torch_steps(sequential: torch.nn.Sequential) -> tuple[Any, ...]:
    """One callable per module of ``sequential``: the op its eval-mode ``forward`` calls."""
    import torch
    from torch import nn

    steps: list[Any] = []
    for module in sequential:
        if isinstance(module, nn.Linear):
            weight, bias = module.weight.detach(), module.bias.detach()
            steps.append(lambda h, w=weight, b=bias: torch._C._nn.linear(h, w, b))
        elif isinstance(module, nn.Tanh):
            steps.append(torch.tanh)
        elif isinstance(module, nn.LeakyReLU):
            steps.append(lambda h, s=module.negative_slope: torch._C._nn.leaky_relu(h, s))
        elif isinstance(module, nn.BatchNorm1d):
            steps.append(
                lambda h, m=module: torch.batch_norm(
                    h,
                    m.weight.detach(),
                    m.bias.detach(),
                    m.running_mean,
                    m.running_var,
                    False,
                    0.0 if m.momentum is None else m.momentum,
                    m.eps,
                    torch.backends.cudnn.enabled,
                )
            )
        else:
            raise TypeError(f"no scoring step for {type(module).__name__}")
    return tuple(steps)
