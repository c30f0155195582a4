"""Offline learning: discounted returns, the XGBoost Q-critic, the adversarial autoencoder and
the XGBoost IQL baseline (docs/method.md §5).

Submodules import their heavy dependencies (xgboost, torch, matplotlib) lazily, so importing
this package is cheap.
"""

from __future__ import annotations

__all__ = ["returns", "features", "critic", "aae", "iql", "diagnostics"]
