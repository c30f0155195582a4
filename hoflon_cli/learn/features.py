"""Feature matrices, run-wise splits, scalers as JSON, and the model-file checks shared by models.

The feature *names* always come from the plant spec (``critic_features``, ``aae_features``,
``state_features``, ``actions``); this module never hard-codes a column.
"""

from __future__ import annotations

import errno
import json
import math
import platform
import sys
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
    "minmax_scaler",
    "scaler_to_dict",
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
    "CONDITIONS",
]

MODEL_SCHEMA_VERSION = 1
"""Version of the ``model.json`` layout written by every hoflon model."""

CONDITIONS = ("none", "target", "per-target", "deviation")
"""What a model can be conditioned on (``condition`` in ``[critic]``, ``[aae]``, ``[iql]``): the
plant's own features, those and the target set-point, one model per target grade, or one model
in coordinates relative to the target (docs/method.md §5.5)."""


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
    """Coefficient of determination R² = 1 − Σ(y − ŷ)² / Σ(y − ȳ)² (NaN for constant y).

    scikit-learn's ``r2_score`` without its finite fallback (a constant target has no R²).
    """
    from sklearn.metrics import r2_score as sklearn_r2

    with np.errstate(divide="ignore", invalid="ignore"):  # a constant target: NaN, silently
        value = sklearn_r2(np.asarray(y_true, float), np.asarray(y_pred, float), force_finite=False)
    return float(value) if np.isfinite(value) else float("nan")


# ------------------------------------------------------------------------------------- scalers


def minmax_scaler(feature_range: tuple[float, float] = (-1.0, 1.0)) -> Any:
    """An unfitted scikit-learn ``MinMaxScaler``: x_s = low + (x − min)·(high − low)/(max − min).

    A constant feature maps to ``low`` (scikit-learn treats a zero range as 1).
    """
    from sklearn.preprocessing import MinMaxScaler

    return MinMaxScaler(feature_range=feature_range)


def scaler_to_dict(scaler: Any) -> dict[str, Any]:
    """A fitted ``MinMaxScaler`` as JSON (its range and the per-feature min and max it saw)."""
    return {
        "kind": "minmax",
        "feature_range": [float(v) for v in scaler.feature_range],
        "data_min": scaler.data_min_.tolist(),
        "data_max": scaler.data_max_.tolist(),
    }


def scaler_from_dict(data: dict[str, Any]) -> Any:
    """Rebuild a fitted ``MinMaxScaler`` from :func:`scaler_to_dict` output.

    Fitting on the two rows (min, max) restores exactly the coefficients of the original fit.

    Raises:
        ArtifactError: Not a min-max scaler, or malformed.
    """
    if not isinstance(data, dict):
        raise ArtifactError(f"malformed scaler: expected a JSON object, got {type(data).__name__}")
    if data.get("kind") != "minmax":
        raise ArtifactError(f"unknown scaler kind {data.get('kind')!r}")
    try:
        low = np.asarray(data["data_min"], dtype=np.float64)
        high = np.asarray(data["data_max"], dtype=np.float64)
        feature_range = tuple(float(v) for v in data["feature_range"])
    except (KeyError, TypeError, ValueError) as err:
        raise ArtifactError(f"malformed scaler ({type(err).__name__}: {err})") from None
    if low.shape != high.shape or low.ndim != 1 or low.size == 0:
        raise ArtifactError("malformed scaler: data_min and data_max need one non-empty shape")
    if not (np.isfinite(low).all() and np.isfinite(high).all() and (low <= high).all()):
        raise ArtifactError("malformed scaler: data_min and data_max must be finite, min <= max")
    if len(feature_range) != 2 or not feature_range[0] < feature_range[1]:
        raise ArtifactError(f"malformed scaler: feature_range {list(feature_range)}")
    return minmax_scaler(feature_range).fit(np.vstack([low, high]))  # type: ignore[arg-type]


# ------------------------------------------------------------------------------- model files


def library_versions(*, torch: bool = False) -> dict[str, str]:
    """Versions of the libraries that wrote a model (recorded in its ``model.json``).

    A library not imported yet is not imported for this (a controller scoring with the lean
    AAE pass never loads torch): its installed distribution's version is read instead.
    """
    import hoflon_cli

    versions = {
        "hoflon": hoflon_cli.__version__,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "xgboost": _version("xgboost"),
    }
    if torch:
        versions["torch"] = _version("torch")
    return versions


def _version(name: str) -> str:
    module = sys.modules.get(name)
    if module is not None:
        return str(module.__version__)
    from importlib.metadata import version

    return version(name)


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
