"""Where each model feature of a decision comes from: the layout of critic and AAE rows.

A model's feature names come from its training feature spec; their meaning comes from the plant
spec, exactly as the dataset defines the columns of row k: an observation y_k, an error e_k, an
integrator I_k (held for a candidate whose action sits on a bound), an action, or — for a model
conditioned on the target — the set-point of a tracked output (constant over the episodes of
one grade change, the spec's own ``setpoint``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from hoflon_cli.errors import ArtifactError

if TYPE_CHECKING:
    from hoflon_cli.plants.base import PlantSpec

__all__ = ["FeatureLayout", "FeatureRows", "model_features"]


class FeatureLayout:
    """Where each model feature comes from: an observation, an error, an integrator, an action
    or a set-point (``sp_<tracked output>``, the spec's ``setpoint``).

    The names come from the model (its training feature spec); their meaning comes from the plant
    spec, exactly as the dataset defines the columns of row k.

    Args:
        spec: The plant spec.
        features: Feature names in the model's column order.
        model: What the layout is for (only used in messages), e.g. "critic".

    Raises:
        ArtifactError: A feature is not an observation, error, integrator, action or set-point.
    """

    def __init__(self, spec: PlantSpec, features: Sequence[str], model: str = "model") -> None:
        self.features = tuple(features)
        sources = {
            "observation": tuple(s.name for s in spec.observations),
            "error": tuple(spec.errors),
            "integrator": tuple(spec.integrators),
            "action": tuple(s.name for s in spec.actions),
            "setpoint": spec.setpoint_features,
        }
        self._columns: dict[str, list[tuple[int, int]]] = {key: [] for key in sources}
        for column, name in enumerate(self.features):
            for key, names in sources.items():
                if name in names:
                    self._columns[key].append((column, names.index(name)))
                    break
            else:
                raise ArtifactError(
                    f"{model} feature '{name}' is not an observation, error, integrator, "
                    f"action or set-point of plant {spec.id}"
                )
        self.n_features = len(self.features)
        self.n_actions = spec.n_actions
        self.action_columns = np.array([c for c, _ in self._columns["action"]], dtype=np.int64)
        self.action_sources = np.array([i for _, i in self._columns["action"]], dtype=np.int64)
        self.integrator_columns = np.array(
            [c for c, _ in self._columns["integrator"]], dtype=np.int64
        )
        self.integrator_sources = np.array(
            [i for _, i in self._columns["integrator"]], dtype=np.int64
        )
        self.low = spec.action_low
        self.high = spec.action_high
        self._setpoint = np.asarray(spec.setpoint, dtype=np.float64)

    def base(
        self,
        observations: np.ndarray,
        errors: np.ndarray,
        integrators: np.ndarray,
        held: np.ndarray | None = None,
    ) -> FeatureRows:
        """Step k's state part of the rows of N episodes (the action columns come later).

        Args:
            observations: (n, n_obs) measurements y_k.
            errors: (n, n_err) errors e_k.
            integrators: (n, n_int) I_k after an unheld update at step k (dataset row k when
                the action is inside the box).
            held: (n, n_int) I_k when the update is held (= I_{k−1}), used for the integrator
                of any candidate whose action sits on a bound; None means never held.
        """
        n = len(observations)
        rows = np.zeros((n, self.n_features), dtype=np.float64)
        arrays = {"observation": observations, "error": errors, "integrator": integrators}
        for key, array in arrays.items():
            for column, index in self._columns[key]:
                rows[:, column] = array[:, index]
        for column, index in self._columns["setpoint"]:
            rows[:, column] = self._setpoint[index]
        held_rows = None
        if held is not None and len(self.integrator_columns):
            held_rows = np.asarray(held, dtype=np.float64)[:, self.integrator_sources]
        return FeatureRows(rows, held_rows)

    def with_actions(self, base: FeatureRows, candidates: np.ndarray) -> np.ndarray:
        """Rows for every candidate: (n·m, n_features) from base (n rows) and candidates (n, m, d).

        Rows are episode-major: episode i's candidates occupy rows i·m … i·m + m − 1. Integrator
        i belongs to action i (docs/method.md: integrator i drives action i): for a candidate whose action
        i sits on (or beyond) a bound, integrator i takes its held value, as in the dataset.
        """
        n, m, _ = candidates.shape
        rows = np.repeat(base.rows, m, axis=0)
        flat = candidates.reshape(n * m, -1)
        if len(self.action_columns):
            rows[:, self.action_columns] = flat[:, self.action_sources]
        if base.held is not None:
            owner = flat[:, self.integrator_sources]
            low = self.low[self.integrator_sources]
            high = self.high[self.integrator_sources]
            on_bound = (owner <= low) | (owner >= high)
            held = np.repeat(base.held, m, axis=0)
            columns = self.integrator_columns
            rows[:, columns] = np.where(on_bound, held, rows[:, columns])
        return rows


@dataclass(frozen=True)
class FeatureRows:
    """The state part of one step's model rows for N episodes."""

    rows: np.ndarray
    """(n, n_features) rows with unheld integrators and zero actions."""
    held: np.ndarray | None
    """(n, n_integrator_columns) held integrator values, or None (never held)."""

    def take(self, episodes: Any) -> FeatureRows:
        """The rows of some episodes."""
        return FeatureRows(self.rows[episodes], None if self.held is None else self.held[episodes])


def model_features(model: Any, default: Sequence[str]) -> tuple[str, ...]:
    """A model's own feature names (``model.features``) or ``default`` when it has none."""
    names = getattr(model, "features", None)
    return tuple(names) if names else tuple(default)
