"""Models in coordinates relative to the target, used in the plant's own (``condition = "deviation"``).

A model trained with ``condition = "deviation"`` (docs/method.md §5.5) reads every action
column as the input minus the target grade's steady-state input, and no tracked output (its
error carries it). On a linear plant the dynamics, the errors and the reward are the same in
these coordinates for every grade change, so one model learns from the runs of every change.
A controller works in the plant's own inputs; :func:`to_target` gives it the model of one
change's target: the same model, read with that target's inputs as the origin.

- critic: the trees' thresholds on an action move by the target's input, so
  ``x − o < t`` becomes ``x < t + o`` (float32, as XGBoost compares). The moved trees are the
  critic's :attr:`RelativeCritic.forest`, which the compiled walks and the critic's own
  :meth:`~RelativeCritic.predict` both use, so every backend scores the same values;
- AAE: rows are moved to the model's coordinates before they are scored;
- IQL policy: its actions are moved back by the target's inputs, then clipped to the bounds.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from hoflon_cli.errors import ArtifactError
from hoflon_cli.learn.features import as_matrix

__all__ = ["RelativeCritic", "RelativeManifold", "RelativePolicy", "to_target", "is_relative"]


def is_relative(model: Any) -> bool:
    """Whether ``model`` was trained relative to the target (``condition = "deviation"``) and
    still reads its own coordinates (not yet given a change's origin by :func:`to_target`)."""
    if isinstance(model, _Relative):
        return False
    return getattr(getattr(model, "config", None), "condition", "none") == "deviation"


def _offset(features: Sequence[str], inputs: Mapping[str, float]) -> np.ndarray:
    """(n_features,) the target's input at each action column, 0 elsewhere."""
    return np.array([float(inputs.get(name, 0.0)) for name in features], dtype=np.float64)


def to_target(model: Any, inputs: Mapping[str, float]) -> Any:
    """The model a controller on a change towards a target uses, in the plant's own inputs.

    Args:
        model: A critic, AAE or IQL policy trained with ``condition = "deviation"``
            (:func:`is_relative`).
        inputs: Action name -> the target grade's steady-state input (scaled).

    Raises:
        ArtifactError: A critic without plain XGBoost trees (an ensemble or a sparse GP).
    """
    if hasattr(model, "predict_actions"):
        return RelativePolicy(model, inputs)
    if hasattr(model, "reconstruction_error"):
        return RelativeManifold(model, inputs)
    return RelativeCritic(model, inputs)


class _Relative:
    """Attributes not defined here are the wrapped model's (config, metrics, features …)."""

    def __init__(self, model: Any, inputs: Mapping[str, float]) -> None:
        self.model = model
        self.inputs = {str(k): float(v) for k, v in inputs.items()}

    def __getattr__(self, name: str) -> Any:
        if name in ("model", "inputs") or name.startswith("__"):
            raise AttributeError(name)
        return getattr(self.model, name)


class RelativeCritic(_Relative):
    """A critic trained relative to the target, scoring rows of the plant's own inputs.

    Args:
        critic: A fitted :class:`~hoflon_cli.learn.critic.QCritic` (``booster_``).
        inputs: Action name -> the target's steady-state input.

    Raises:
        ArtifactError: The critic has no plain XGBoost trees.
    """

    booster_ = None
    """No booster of its own: its trees are :attr:`forest` (the critic's, moved)."""

    def __init__(self, critic: Any, inputs: Mapping[str, float]) -> None:
        from hoflon_cli.learn.forest import read_forest

        super().__init__(critic, inputs)
        booster = getattr(critic, "booster_", None)
        if booster is None or getattr(critic, "members", None):
            raise ArtifactError(
                "condition = 'deviation' needs a single XGBoost critic (not an ensemble or a "
                "sparse GP)"
            )
        try:
            trees = read_forest(booster)
        except ValueError as error:
            raise ArtifactError(f"the critic's trees cannot be moved: {error}") from None
        self.features = tuple(critic.features)
        self.offset = _offset(self.features, self.inputs)
        self.forest = moved_forest(trees, self.offset)

    def predict(self, X: Any) -> np.ndarray:
        """Q̂ per row of the plant's own inputs (float64 of the trees' float32 sums)."""
        return np.asarray(self.forest.predict(as_matrix(X, self.features)), dtype=np.float64)


def moved_forest(forest: Any, offset: np.ndarray) -> Any:
    """``forest`` with each split on feature f at ``float32(t + offset[f])``.

    Rows x then go where rows ``x − offset`` went in ``forest`` (up to float32 rounding at a
    threshold). Leaves keep their values.
    """
    from dataclasses import replace

    nodes = forest.nodes.copy()
    inner = nodes[:, 0] >= 0
    shift = np.zeros(len(nodes))
    shift[inner] = offset[forest.feature[inner]]  # a leaf's tag names no feature
    moving = shift != 0.0
    threshold = nodes[:, 3].view(np.float32)
    threshold[moving] = (threshold[moving].astype(np.float64) + shift[moving]).astype(np.float32)
    return replace(forest, nodes=nodes)


class RelativeManifold(_Relative):
    """An AAE trained relative to the target, scoring rows of the plant's own inputs."""

    def __init__(self, aae: Any, inputs: Mapping[str, float]) -> None:
        super().__init__(aae, inputs)
        self.features = tuple(aae.features)
        self.offset = _offset(self.features, self.inputs)

    def _moved(self, X: Any) -> np.ndarray:
        return as_matrix(X, self.features) - self.offset

    def reconstruction_error(self, X: Any, space: Any = None) -> np.ndarray:
        """φ_lat per row (the model's, at the rows moved to its coordinates)."""
        return self.model.reconstruction_error(self._moved(X), space)

    def encode(self, X: Any) -> np.ndarray:
        """Latent codes of rows of the plant's own inputs."""
        return self.model.encode(self._moved(X))

    def reconstruct(self, X: Any) -> np.ndarray:
        """Reconstructions in the plant's own inputs."""
        return self.model.reconstruct(self._moved(X)) + self.offset

    predict = reconstruct

    def with_scoring(self, scoring: Any) -> RelativeManifold:
        """The same model scoring with another pass (``AdversarialAutoencoder.with_scoring``)."""
        return RelativeManifold(self.model.with_scoring(scoring), self.inputs)


class RelativePolicy(_Relative):
    """An IQL policy trained relative to the target, acting in the plant's own inputs."""

    def __init__(self, policy: Any, inputs: Mapping[str, float]) -> None:
        super().__init__(policy, inputs)
        self.offset = np.array([self.inputs[name] for name in policy.actions], dtype=np.float64)

    def predict_actions(
        self,
        states: Any,
        low: Sequence[float] | None = None,
        high: Sequence[float] | None = None,
    ) -> np.ndarray:
        """The policy's actions plus the target's inputs, clipped to ``low``/``high`` (default:
        the policy's bounds, which are the plant's)."""
        return self.model.clipped(self.model.raw_actions(states) + self.offset, low, high)

    predict = predict_actions
