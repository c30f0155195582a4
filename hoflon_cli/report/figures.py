"""Figures in physical units, derived from the plant's signal spec (never ad-hoc scaling).

Every function takes frames in the dataset's scaled units and converts with
``Signal.to_physical``, so a unit or range lives in exactly one place (SPEC 8.4).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from hoflon_cli.plants.base import PlantSpec

__all__ = ["trajectory_figure", "save_figure"]


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def trajectory_figure(
    spec: PlantSpec,
    episodes: Sequence[tuple[str, pd.DataFrame]],
    *,
    title: str,
    background: pd.DataFrame | None = None,
) -> Figure:
    """Controlled variables with set-points (top row) and manipulated variables (bottom row).

    Args:
        spec: The plant spec (names, units, scaling, set-points).
        episodes: (label, frame) pairs; each frame holds one episode in dataset columns.
        title: Figure title.
        background: Optional frame of many episodes drawn thin and grey (e.g. the historical
            runs), keyed by ``run_id``.
    """
    plt = _pyplot()
    n_cols = max(len(spec.tracked), len(spec.actions))
    fig, axes = plt.subplots(2, n_cols, figsize=(4.2 * n_cols, 6.5), squeeze=False)
    signals = [
        (0, i, spec.signal(name), spec.setpoint[i]) for i, name in enumerate(spec.tracked)
    ] + [(1, i, signal, None) for i, signal in enumerate(spec.actions)]
    for row, col, signal, setpoint in signals:
        ax = axes[row][col]
        if background is not None:
            for _, block in background.groupby("run_id"):
                ax.plot(
                    _time_axis(spec, block),
                    signal.to_physical(block[signal.name].to_numpy()),
                    color="0.7",
                    lw=0.5,
                    alpha=0.5,
                )
        for label, frame in episodes:
            ax.plot(
                _time_axis(spec, frame),
                signal.to_physical(frame[signal.name].to_numpy()),
                lw=1.4,
                label=label,
                drawstyle="steps-post" if row == 1 else "default",
            )
        if setpoint is not None:
            ax.axhline(
                float(signal.to_physical(np.float64(setpoint))),
                color="k",
                ls="--",
                lw=1,
                label="set-point",
            )
        ax.set_title(signal.description or signal.name, fontsize=10)
        ax.set_ylabel(f"{signal.name} [{signal.unit}]")
        ax.set_xlabel(_time_label(spec))
        ax.grid(alpha=0.3)
    for row in range(2):
        used = len(spec.tracked) if row == 0 else len(spec.actions)
        for col in range(used, n_cols):
            axes[row][col].set_visible(False)
    handles, labels = axes[0][0].get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc="upper right", fontsize=8)
    fig.suptitle(title)
    fig.tight_layout(rect=(0, 0, 0.92, 0.95))
    return fig


def _time_axis(spec: PlantSpec, frame: pd.DataFrame) -> np.ndarray:
    minutes = frame["time_min"].to_numpy(dtype=float)
    return minutes / 60.0 if spec.dt_seconds >= 600 else minutes


def _time_label(spec: PlantSpec) -> str:
    return "time [h]" if spec.dt_seconds >= 600 else "time [min]"


def save_figure(fig: Figure, path: Path) -> Path:
    """Save as PNG (deterministic metadata) and close the figure."""
    plt = _pyplot()
    fig.savefig(path, dpi=110, metadata={"Software": None})
    plt.close(fig)
    return path
