"""Every kind of Q-critic behind one training and one loading entry (docs/method.md §5.1, §5.4).

``[critic] model`` picks the regressor — XGBoost trees (``members`` > 1: a bootstrap ensemble
of them) or a sparse Gaussian process — and ``model.json`` records which one a directory holds.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from hoflon_cli.learn.critic import CriticConfig, Progress, QCritic
from hoflon_cli.learn.ensemble import CriticEnsemble, train_critic_ensemble
from hoflon_cli.learn.features import read_model_json
from hoflon_cli.learn.sgp import SparseGPCritic, train_sparse_gp_critic

__all__ = ["train_any_critic", "load_critic"]


def train_any_critic(
    frame: pd.DataFrame,
    spec: Any,
    config: CriticConfig | None = None,
    seed: int = 0,
    *,
    progress: Progress | None = None,
) -> tuple[Any, dict[str, Any]]:
    """Fit the critic ``config.model`` names (and ``config.members`` of it); see the trainers."""
    config = config if config is not None else CriticConfig()
    if config.model == "sparse-gp":
        return train_sparse_gp_critic(frame, spec, config, seed, progress=progress)
    return train_critic_ensemble(frame, spec, config, seed, progress=progress)


def load_critic(
    directory: Path | str,
    *,
    plant: Any = None,
    features: Sequence[str] | None = None,
    n_jobs: int | None = None,
) -> QCritic | CriticEnsemble | SparseGPCritic:
    """The critic saved in ``directory``: a :class:`QCritic`, a :class:`CriticEnsemble` when
    ``model.json`` names more than one member, or a :class:`SparseGPCritic`."""
    meta = read_model_json(directory, "critic")
    if meta.get("model") == "sparse-gp":
        return SparseGPCritic.load(directory, plant=plant, features=features)
    if int((meta.get("ensemble") or {}).get("members", 1)) > 1:
        return CriticEnsemble.load(directory, plant=plant, features=features, n_jobs=n_jobs)
    return QCritic.load(directory, plant=plant, features=features, n_jobs=n_jobs)
