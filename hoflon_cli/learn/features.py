"""Feature matrices, run-wise splits, scalers as JSON, and the model-file checks shared by models.

The feature *names* always come from the plant spec (``critic_features``, ``aae_features``,
``state_features``, ``actions``); this module never hard-codes a column.
"""

from __future__ import annotations

import errno
import json
import math
import platform
import warnings
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import pandas as pd

from hoflon_cli.errors import ArtifactError, DatasetError

__all__ = [
    "PlantLike",
    "RunSplit",
    "MinMaxScaler",
    "StandardScaler",
    "scaler_from_dict",
    "feature_matrix",
    "split_runs",
    "as_matrix",
    "library_versions",
    "write_model_json",
    "saving",
    "read_model_json",
    "check_model_identity",
    "r2_score",
    "MODEL_SCHEMA_VERSION",
]

MODEL_SCHEMA_VERSION = 1
"""Version of the ``model.json`` layout written by every hoflon model."""


class PlantLike(Protocol):
    """What the trainers read from a plant spec (``hoflon_cli.plants.base.PlantSpec``)."""

    id: str
    actions: tuple[Any, ...]
    """Action signals (objects with ``.name``) or names, in order."""
    critic_features: tuple[str, ...]
    aae_features: tuple[str, ...]
    aae_features_with_integrators: tuple[str, ...]
    state_features: tuple[str, ...]

    @property
    def action_low(self) -> np.ndarray: ...

    @property
    def action_high(self) -> np.ndarray: ...


# -------------------------------------------------------------------------------- data handling


def feature_matrix(frame: pd.DataFrame, features: Sequence[str]) -> np.ndarray:
    """The columns ``features`` of ``frame`` as a C-contiguous float64 array (n_rows, n_features).

    Raises:
        DatasetError: A feature column is missing or holds non-finite values.
    """
    missing = [name for name in features if name not in frame.columns]
    if missing:
        raise DatasetError(f"dataset has no column '{missing[0]}' (needed as a model feature)")
    matrix = np.ascontiguousarray(frame[list(features)].to_numpy(dtype=np.float64))
    if not np.isfinite(matrix).all():
        column = features[int(np.where(~np.isfinite(matrix).all(axis=0))[0][0])]
        raise DatasetError(f"column '{column}' holds non-finite values")
    return matrix


def as_matrix(X: Any, features: Sequence[str]) -> np.ndarray:
    """Accept a DataFrame (columns picked by name) or an array in ``features`` order.

    Raises:
        ValueError: The array does not have ``len(features)`` columns.
    """
    if isinstance(X, pd.DataFrame):
        return feature_matrix(X, features)
    matrix = np.asarray(X, dtype=np.float64)
    if matrix.ndim == 1:
        matrix = matrix[None, :]
    if matrix.ndim != 2 or matrix.shape[1] != len(features):
        raise ValueError(
            f"expected an array of shape (n, {len(features)}) in order {list(features)}, "
            f"got shape {matrix.shape}"
        )
    return matrix


@dataclass(frozen=True)
class RunSplit:
    """Row masks of a run-wise train / hold-out split (whole runs never straddle the split)."""

    train: np.ndarray
    """Boolean mask of training rows."""
    test: np.ndarray
    """Boolean mask of held-out rows."""
    train_runs: tuple[int, ...]
    """Run ids used for training."""
    test_runs: tuple[int, ...]
    """Held-out run ids (the highest ids)."""


def split_runs(
    run_ids: np.ndarray, holdout_runs: int = 5, holdout_fraction: float = 0.0
) -> RunSplit:
    """Hold out the last runs (highest run ids): ``holdout_runs`` of them, or a fraction.

    Args:
        run_ids: Run id of every row.
        holdout_runs: Number of runs to hold out (used when ``holdout_fraction`` is 0).
        holdout_fraction: If > 0, hold out ``ceil(fraction * n_runs)`` runs instead.

    Raises:
        DatasetError: Fewer runs than needed to keep at least one training run.
    """
    run_ids = np.asarray(run_ids)
    runs = np.unique(run_ids)
    n_test = math.ceil(holdout_fraction * len(runs)) if holdout_fraction > 0 else holdout_runs
    if n_test < 1 or n_test >= len(runs):
        raise DatasetError(
            f"dataset has {len(runs)} runs; holding out {n_test} needs at least {n_test + 1} "
            "(and at least one held-out run)"
        )
    test_runs = runs[len(runs) - n_test :]
    test = np.isin(run_ids, test_runs)
    return RunSplit(
        train=~test,
        test=test,
        train_runs=tuple(int(r) for r in runs[: len(runs) - n_test]),
        test_runs=tuple(int(r) for r in test_runs),
    )


def r2_score(y_true: np.ndarray, y_pred: np.ndarray) -> float:
    """Coefficient of determination R² = 1 − Σ(y − ŷ)² / Σ(y − ȳ)² (NaN for constant y)."""
    y_true = np.asarray(y_true, dtype=np.float64)
    y_pred = np.asarray(y_pred, dtype=np.float64)
    total = float(np.sum((y_true - y_true.mean()) ** 2))
    if total == 0.0:
        return float("nan")
    return 1.0 - float(np.sum((y_true - y_pred) ** 2)) / total


# ------------------------------------------------------------------------------------- scalers


class MinMaxScaler:
    """Affine map of each feature from its [min, max] on the fitting data to [low, high].

    x_s = low + (x − min)·(high − low)/(max − min); a constant feature maps to the middle.
    """

    kind = "minmax"

    def __init__(self, feature_range: tuple[float, float] = (-1.0, 1.0)) -> None:
        self.feature_range = feature_range

    def fit(self, X: np.ndarray) -> MinMaxScaler:
        X = np.asarray(X, dtype=np.float64)
        self.data_min_ = X.min(axis=0)
        self.data_max_ = X.max(axis=0)
        return self

    def _coefficients(self) -> tuple[np.ndarray, np.ndarray]:
        if not hasattr(self, "data_min_"):
            raise RuntimeError("MinMaxScaler is not fitted")
        low, high = self.feature_range
        span = self.data_max_ - self.data_min_
        constant = span == 0
        scale = np.where(constant, 1.0, (high - low) / np.where(constant, 1.0, span))
        # constant features map to the middle of the range
        offset = np.where(constant, (low + high) / 2 - self.data_min_, low - self.data_min_ * scale)
        return scale, offset

    def transform(self, X: np.ndarray) -> np.ndarray:
        scale, offset = self._coefficients()
        return np.asarray(X, dtype=np.float64) * scale + offset

    def inverse_transform(self, X_scaled: np.ndarray) -> np.ndarray:
        scale, offset = self._coefficients()
        return (np.asarray(X_scaled, dtype=np.float64) - offset) / scale

    @property
    def scale_(self) -> np.ndarray:
        """d x_s / d x per feature (raw-space errors = scaled-space errors / scale_)."""
        return self._coefficients()[0]

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "feature_range": list(self.feature_range),
            "data_min": self.data_min_.tolist(),
            "data_max": self.data_max_.tolist(),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> MinMaxScaler:
        scaler = cls(tuple(data["feature_range"]))  # type: ignore[arg-type]
        scaler.data_min_ = np.asarray(data["data_min"], dtype=np.float64)
        scaler.data_max_ = np.asarray(data["data_max"], dtype=np.float64)
        return scaler


class StandardScaler:
    """x_s = (x − mean)/std per feature (std 0 is treated as 1)."""

    kind = "standard"

    def fit(self, X: np.ndarray) -> StandardScaler:
        X = np.asarray(X, dtype=np.float64)
        self.mean_ = X.mean(axis=0)
        std = X.std(axis=0)
        self.std_ = np.where(std == 0, 1.0, std)
        return self

    def transform(self, X: np.ndarray) -> np.ndarray:
        if not hasattr(self, "mean_"):
            raise RuntimeError("StandardScaler is not fitted")
        return (np.asarray(X, dtype=np.float64) - self.mean_) / self.std_

    def inverse_transform(self, X_scaled: np.ndarray) -> np.ndarray:
        if not hasattr(self, "mean_"):
            raise RuntimeError("StandardScaler is not fitted")
        return np.asarray(X_scaled, dtype=np.float64) * self.std_ + self.mean_

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "mean": self.mean_.tolist(), "std": self.std_.tolist()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> StandardScaler:
        scaler = cls()
        scaler.mean_ = np.asarray(data["mean"], dtype=np.float64)
        scaler.std_ = np.asarray(data["std"], dtype=np.float64)
        return scaler


def scaler_from_dict(data: dict[str, Any]) -> MinMaxScaler | StandardScaler:
    """Rebuild a scaler written by ``to_dict`` (dispatch on its ``kind``)."""
    if data.get("kind") == MinMaxScaler.kind:
        return MinMaxScaler.from_dict(data)
    if data.get("kind") == StandardScaler.kind:
        return StandardScaler.from_dict(data)
    raise ArtifactError(f"unknown scaler kind {data.get('kind')!r}")


# ------------------------------------------------------------------------------- model files


def library_versions(*, torch: bool = False) -> dict[str, str]:
    """Versions of the libraries that wrote a model (recorded in its ``model.json``)."""
    import xgboost

    import hoflon_cli

    versions = {
        "hoflon": hoflon_cli.__version__,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "xgboost": xgboost.__version__,
    }
    if torch:
        import torch as torch_module

        versions["torch"] = torch_module.__version__
    return versions


@contextmanager
def saving(path: Path, *errors: type[BaseException]) -> Iterator[None]:
    """Turn a failure to write model file ``path`` into a one-line OSError naming the file.

    Args:
        path: The file being written.
        errors: The library's own error types for a refused write (XGBoost raises
            ``XGBoostError``, torch ``RuntimeError`` when the disk is full).
    """
    try:
        yield
    except OSError as err:
        reason = err.strerror or str(err).strip().splitlines()[0]
        raise OSError(err.errno, f"cannot write {path} ({reason})") from None
    except errors:
        raise OSError(
            errno.EIO, f"cannot write {path} (the write failed part-way; is the disk full?)"
        ) from None


def write_model_json(directory: Path, payload: dict[str, Any]) -> Path:
    """Write ``model.json`` (with the schema version) into ``directory``."""
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / "model.json"
    body = {"schema_version": MODEL_SCHEMA_VERSION, **payload}
    path.write_text(json.dumps(body, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    return path


def read_model_json(directory: Path | str, kind: str) -> dict[str, Any]:
    """Read and sanity-check ``model.json`` of a ``kind`` model ("critic", "aae", "iql").

    Raises:
        ArtifactError: Missing or unreadable file, wrong kind, unknown schema version.
    """
    path = Path(directory) / "model.json"
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ArtifactError(f"no model.json in '{directory}'") from None
    except (OSError, ValueError) as err:
        raise ArtifactError(f"cannot read '{path}': {err}") from None
    if not isinstance(meta, dict) or meta.get("kind") != kind:
        found = meta.get("kind") if isinstance(meta, dict) else None
        raise ArtifactError(f"'{directory}' holds a {found!r} model, not a {kind!r} model")
    if meta.get("schema_version") != MODEL_SCHEMA_VERSION:
        raise ArtifactError(
            f"'{path}' has model schema version {meta.get('schema_version')!r}; "
            f"this hoflon reads version {MODEL_SCHEMA_VERSION}"
        )
    for key in ("plant", "features", "config", "random_state", "versions"):
        if key not in meta:
            raise ArtifactError(f"'{path}' has no '{key}' entry")
    return meta


def _plant_id(plant: Any) -> str:
    return plant if isinstance(plant, str) else str(plant.id)


def check_model_identity(
    meta: dict[str, Any],
    directory: Path | str,
    *,
    plant: Any = None,
    checks: dict[str, Sequence[str] | None] | None = None,
) -> None:
    """Refuse a model of another plant or feature spec; warn when library versions differ.

    Args:
        meta: The parsed ``model.json``.
        directory: Where it came from (for messages).
        plant: Expected plant id (or any object with ``.id``); None skips the check.
        checks: ``{key in meta: expected names}``, e.g. ``{"features": spec.critic_features}``;
            None values are skipped.

    Raises:
        ArtifactError: The plant or a name list differs.
    """
    if plant is not None and meta.get("plant") != _plant_id(plant):
        raise ArtifactError(
            f"model in '{directory}' is for plant '{meta.get('plant')}', not '{_plant_id(plant)}'"
        )
    for key, expected in (checks or {}).items():
        if expected is None:
            continue
        if list(meta.get(key, [])) != list(expected):
            raise ArtifactError(
                f"model in '{directory}' was trained on {key} {meta.get(key)}, not {list(expected)}"
            )
    saved = meta.get("versions", {})
    current = library_versions(torch="torch" in saved)
    for name in ("xgboost", "torch"):
        if name in saved and saved[name] != current.get(name):
            warnings.warn(
                f"model in '{directory}' was written with {name} {saved[name]}, "
                f"loading with {current.get(name)}",
                stacklevel=3,
            )
