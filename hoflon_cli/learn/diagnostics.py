"""Diagnostic figures of the learned models (matplotlib, object API, Agg rendering).

- :func:`critic_surface_figure`: Q̂ over a 2-D action box at one state (poly: u_I × u_Tc), with
  the range of actions the data visited marked;
- :func:`reconstruction_figure`: every AAE feature of one held-out run over time, original vs
  reconstructed.

Values are plotted in the dataset's units unless a ``transforms`` dict maps a name to a
function (e.g. ``Signal.to_physical`` from the plant spec); ``units`` maps names to the unit
text of the axis labels. No unit conversion lives here (SPEC 8.4).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = [
    "representative_state",
    "critic_surface",
    "critic_surface_figure",
    "reconstruction_figure",
    "save_figure",
]

Transform = Callable[[np.ndarray], np.ndarray]


def _label(name: str, units: Mapping[str, str] | None) -> str:
    unit = (units or {}).get(name)
    return f"{name} [{unit}]" if unit else name


def _apply(name: str, values: np.ndarray, transforms: Mapping[str, Transform] | None) -> np.ndarray:
    transform = (transforms or {}).get(name)
    return np.asarray(transform(values) if transform is not None else values, dtype=np.float64)


def representative_state(
    frame: pd.DataFrame, columns: Sequence[str], step: int | None = None
) -> dict[str, float]:
    """Median across runs of ``columns`` at one step (default: the middle step of the runs)."""
    if step is None:
        step = int(np.median(np.unique(frame["step"])))
    rows = frame[frame["step"] == step]
    if rows.empty:
        raise ValueError(f"no rows at step {step}")
    return {name: float(rows[name].median()) for name in columns}


def critic_surface(
    critic: Any,
    state: Mapping[str, float],
    action_names: Sequence[str],
    low: Sequence[float],
    high: Sequence[float],
    n_grid: int = 61,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Q̂ on an ``n_grid`` × ``n_grid`` grid of two actions, other features fixed at ``state``.

    Returns:
        (grid of action 0, grid of action 1, Q̂ of shape (n_grid, n_grid) indexed [i1, i0]).
    """
    first, second = action_names
    axis0 = np.linspace(low[0], high[0], n_grid)
    axis1 = np.linspace(low[1], high[1], n_grid)
    mesh0, mesh1 = np.meshgrid(axis0, axis1)
    columns = {}
    for name in critic.features:
        if name == first:
            columns[name] = mesh0.ravel()
        elif name == second:
            columns[name] = mesh1.ravel()
        elif name in state:
            columns[name] = np.full(mesh0.size, float(state[name]))
        else:
            raise ValueError(f"state has no value for critic feature '{name}'")
    X = np.column_stack([columns[name] for name in critic.features])
    return axis0, axis1, critic.predict(X).reshape(mesh0.shape)


def critic_surface_figure(
    critic: Any,
    state: Mapping[str, float],
    action_names: Sequence[str] = ("u_I", "u_Tc"),
    *,
    low: Sequence[float] = (0.0, 0.0),
    high: Sequence[float] = (1.0, 1.0),
    data_actions: np.ndarray | None = None,
    units: Mapping[str, str] | None = None,
    transforms: Mapping[str, Transform] | None = None,
    n_grid: int = 61,
    title: str | None = None,
) -> Figure:
    """Heat map of Q̂ over two actions at a fixed state, with the data's action range marked.

    Args:
        critic: Anything with ``features`` and ``predict(X)`` (a :class:`QCritic`).
        state: Values of the other critic features (e.g. :func:`representative_state`).
        action_names: The two action features spanning the map.
        low: Lower bounds of the two actions (dataset units).
        high: Upper bounds of the two actions.
        data_actions: (n, 2) actions seen in the data; their min–max box is drawn.
        units: Unit text per name for the axis labels.
        transforms: Optional per-name map from dataset units to plotted units.
        n_grid: Grid points per axis.
        title: Figure title.
    """
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    axis0, axis1, q = critic_surface(critic, state, action_names, low, high, n_grid)
    x = _apply(action_names[0], axis0, transforms)
    y = _apply(action_names[1], axis1, transforms)
    fig = Figure(figsize=(6.4, 5.0), layout="constrained")
    ax = fig.add_subplot()
    mesh = ax.pcolormesh(x, y, q, shading="auto", cmap="viridis")
    fig.colorbar(mesh, ax=ax, label="Q̂ (discounted return)")
    best = np.unravel_index(int(np.argmax(q)), q.shape)
    ax.plot(
        x[best[1]],
        y[best[0]],
        marker="*",
        color="white",
        markersize=14,
        linestyle="none",
        markeredgecolor="black",
        label="grid argmax Q̂",
    )
    if data_actions is not None and len(data_actions):
        data_actions = np.asarray(data_actions, dtype=np.float64)
        lo0, lo1 = (
            _apply(action_names[0], data_actions[:, 0].min(), transforms),
            _apply(action_names[1], data_actions[:, 1].min(), transforms),
        )
        hi0, hi1 = (
            _apply(action_names[0], data_actions[:, 0].max(), transforms),
            _apply(action_names[1], data_actions[:, 1].max(), transforms),
        )
        ax.add_patch(
            Rectangle(
                (float(lo0), float(lo1)),
                float(hi0 - lo0),
                float(hi1 - lo1),
                fill=False,
                edgecolor="red",
                linewidth=1.5,
                linestyle="--",
                label="data action range",
            )
        )
    if all(name in state for name in action_names):
        ax.plot(
            _apply(action_names[0], np.asarray(state[action_names[0]]), transforms),
            _apply(action_names[1], np.asarray(state[action_names[1]]), transforms),
            marker="o",
            color="red",
            linestyle="none",
            label="state's logged action",
        )
    ax.set_xlabel(_label(action_names[0], units))
    ax.set_ylabel(_label(action_names[1], units))
    ax.legend(loc="upper right", fontsize="small", framealpha=0.8)
    if title:
        ax.set_title(title)
    return fig


def reconstruction_figure(
    aae: Any,
    run: pd.DataFrame,
    *,
    units: Mapping[str, str] | None = None,
    transforms: Mapping[str, Transform] | None = None,
    time_column: str = "time_min",
    n_cols: int = 3,
    title: str | None = None,
) -> Figure:
    """Each AAE feature of one run over time: original (data) vs AAE reconstruction.

    Args:
        aae: Anything with ``features`` and ``reconstruct(X)`` (an AdversarialAutoencoder).
        run: Rows of one run (ideally held out) in dataset columns.
        units: Unit text per name (including ``time_column``) for axis labels.
        transforms: Optional per-name map from dataset units to plotted units.
        time_column: Column on the horizontal axis.
        n_cols: Subplots per row.
        title: Figure title.
    """
    from matplotlib.figure import Figure

    features = list(aae.features)
    original = run[features].to_numpy(dtype=np.float64)
    recon = aae.reconstruct(original)
    time = (
        run[time_column].to_numpy(dtype=np.float64) if time_column in run else np.arange(len(run))
    )
    n_rows = -(-len(features) // n_cols)
    fig = Figure(figsize=(4.0 * n_cols, 2.6 * n_rows), layout="constrained")
    axes = fig.subplots(n_rows, n_cols, squeeze=False)
    for i, name in enumerate(features):
        ax = axes[i // n_cols][i % n_cols]
        ax.plot(time, _apply(name, original[:, i], transforms), color="black", lw=1.2, label="data")
        ax.plot(
            time,
            _apply(name, recon[:, i], transforms),
            color="tab:orange",
            lw=1.2,
            linestyle="--",
            label="AAE reconstruction",
        )
        ax.set_ylabel(_label(name, units))
        ax.set_xlabel(_label(time_column, units))
    for j in range(len(features), n_rows * n_cols):
        axes[j // n_cols][j % n_cols].set_visible(False)
    axes[0][0].legend(fontsize="small")
    if title:
        fig.suptitle(title)
    return fig


def save_figure(fig: Figure, path: Path | str, dpi: int = 120) -> Path:
    """Render ``fig`` to ``path`` (PNG/SVG/PDF by suffix) with the Agg-family backends."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    return path
