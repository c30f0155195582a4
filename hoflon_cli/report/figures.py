"""Figures in physical units, derived from the plant's signal spec (never ad-hoc scaling).

Every function takes frames in the dataset's scaled units and converts with
``Signal.to_physical``, so a unit or range lives in exactly one place (docs/method.md §8, item 4). Figures are
built with matplotlib's object API (``matplotlib.figure.Figure``, Agg rendering): no pyplot
state, nothing to close, safe to call from any thread.

- :func:`trajectory_figure`: controlled variables with set-points (top row) and manipulated
  variables (bottom row) of a few episodes, optionally over many thin background episodes;
- :func:`rmse_boxplot_figure`: tracking RMSE per strategy, one panel per controlled variable,
  in physical units with the scaled units (the paper's table) on the right-hand axis;
- :func:`reward_boxplot_figure`: cumulative reward per strategy with a reference line;
- :func:`critic_surface_figure`: Q̂ over a 2-D action box at one state (poly: u_I × u_Tc), with
  the range of actions the data visited marked (a trained critic's diagnostic);
- :func:`reconstruction_figure`: every AAE feature of one held-out run over time, original vs
  reconstructed (a trained AAE's diagnostic);
- :func:`shadow_action_figure`, :func:`shadow_score_figure`: one replayed run of shadow mode;
- :func:`save_figure`: PNG with deterministic metadata.

This module is the one place that draws: training, control, shadow mode and reports all call it.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from hoflon_cli.plants.base import PlantSpec, Signal

__all__ = [
    "STRATEGY_COLORS",
    "DEFAULT_DPI",
    "strategy_color",
    "difference_to_physical",
    "trajectory_figure",
    "rmse_boxplot_figure",
    "reward_boxplot_figure",
    "representative_state",
    "critic_surface",
    "critic_surface_figure",
    "reconstruction_figure",
    "shadow_action_figure",
    "shadow_score_figure",
    "save_figure",
]

DEFAULT_DPI = 100
"""Resolution of saved figures (kept modest: reports embed every figure)."""

STRATEGY_COLORS: dict[str, str] = {
    "historical": "0.25",
    "iql": "tab:orange",
    "hoflon": "tab:blue",
    "pi": "tab:green",
    "oracle": "tab:red",
    "oracle-unconstrained": "tab:pink",
    "hoflon-supervised": "tab:purple",
}
"""One colour per strategy, shared by every figure of a report."""

_EXTRA_COLORS = ("tab:brown", "tab:olive", "tab:cyan", "tab:gray")


def strategy_color(strategy: str, index: int = 0) -> str:
    """The colour of ``strategy``; strategies without one cycle through spare colours."""
    return STRATEGY_COLORS.get(strategy, _EXTRA_COLORS[index % len(_EXTRA_COLORS)])


def _new_figure(width: float, height: float) -> Figure:
    from matplotlib.figure import Figure

    return Figure(figsize=(width, height))


def difference_to_physical(signal: Signal, values: Any) -> np.ndarray:
    """Map a scaled *difference* (an error, an RMSE) to physical units.

    ``to_physical(x) - to_physical(0) = scale * x``: the offset cancels, whatever it is.
    """
    return np.asarray(signal.to_physical(values) - signal.to_physical(0.0), dtype=float)


def _difference_to_scaled(signal: Signal, values: Any) -> np.ndarray:
    return np.asarray(signal.to_scaled(values) - signal.to_scaled(0.0), dtype=float)


def _time_axis(spec: PlantSpec, frame: pd.DataFrame) -> np.ndarray:
    """Start of each row's interval, k·dt (docs/method.md §1: y_k is measured then and a_k held after it).

    ``time_min`` marks the interval's end, (k+1)·dt; plotting y_k there would shift every
    measurement one step late.
    """
    minutes = frame["step"].to_numpy(dtype=float) * (spec.dt_seconds / 60.0)
    return minutes / 60.0 if spec.dt_seconds >= 600 else minutes


def _time_step(spec: PlantSpec) -> float:
    minutes = spec.dt_seconds / 60.0
    return minutes / 60.0 if spec.dt_seconds >= 600 else minutes


def _time_label(spec: PlantSpec) -> str:
    return "time [h]" if spec.dt_seconds >= 600 else "time [min]"


def _draw_background(
    ax: Axes, spec: PlantSpec, background: pd.DataFrame, signal: Signal, label: str | None
) -> None:
    from matplotlib.collections import LineCollection

    segments = [
        np.column_stack([_time_axis(spec, block), signal.to_physical(block[signal.name])])
        for _, block in background.groupby("run_id", sort=True)
    ]
    lines = LineCollection(segments, colors="0.72", linewidths=0.5, alpha=0.6, label=label)
    ax.add_collection(lines)
    ax.autoscale_view()


def trajectory_figure(
    spec: PlantSpec,
    episodes: Sequence[tuple[str, pd.DataFrame]],
    *,
    title: str,
    background: pd.DataFrame | None = None,
    background_label: str | None = None,
    styles: Mapping[str, Mapping[str, Any]] | None = None,
) -> Figure:
    """Controlled variables with set-points (top row) and manipulated variables (bottom row).

    Args:
        spec: The plant spec (names, units, scaling, set-points).
        episodes: (label, frame) pairs; each frame holds one episode in dataset columns.
        title: Figure title.
        background: Optional frame of many episodes drawn thin and grey (e.g. the historical
            runs), keyed by ``run_id``.
        background_label: Legend entry for the background episodes.
        styles: Optional matplotlib line keywords per episode label (colour, width, style).
    """
    n_cols = max(len(spec.tracked), len(spec.actions))
    fig = _new_figure(4.2 * n_cols, 7.0)
    axes = fig.subplots(2, n_cols, squeeze=False)
    signals = [
        (0, i, spec.signal(name), spec.setpoint[i]) for i, name in enumerate(spec.tracked)
    ] + [(1, i, signal, None) for i, signal in enumerate(spec.actions)]
    for row, col, signal, setpoint in signals:
        ax = axes[row][col]
        if background is not None:
            first = row == 0 and col == 0
            _draw_background(ax, spec, background, signal, background_label if first else None)
        for label, frame in episodes:
            style = {"lw": 1.4, **dict((styles or {}).get(label, {}))}
            time = _time_axis(spec, frame)
            values = signal.to_physical(frame[signal.name].to_numpy())
            if row == 1 and len(time):
                # a_k is held over [k·dt, (k+1)·dt): steps from each row's time, and the last
                # action drawn to the end of its interval
                time = np.append(time, time[-1] + _time_step(spec))
                values = np.append(values, values[-1])
            ax.plot(
                time,
                values,
                label=label,
                drawstyle="steps-post" if row == 1 else "default",
                **style,
            )
        if setpoint is not None:
            ax.axhline(
                float(signal.to_physical(np.float64(setpoint))),
                color="k",
                ls="--",
                lw=1,
                label="set-point",
            )
        ax.set_title(f"{signal.description or signal.name} ({signal.name})", fontsize=10)
        ax.set_ylabel(f"{signal.name} [{signal.unit}]")
        ax.set_xlabel(_time_label(spec))
        ax.grid(alpha=0.3)
    for row in range(2):
        used = len(spec.tracked) if row == 0 else len(spec.actions)
        for col in range(used, n_cols):
            axes[row][col].set_visible(False)
    handles, labels = axes[0][0].get_legend_handles_labels()
    bottom = 0.0
    if handles:
        n_legend_cols = min(len(handles), 3 if n_cols <= 2 else 4)
        n_legend_rows = -(-len(handles) // n_legend_cols)
        bottom = 0.02 + 0.035 * n_legend_rows
        fig.legend(handles, labels, loc="lower center", ncol=n_legend_cols, fontsize=8)
    fig.suptitle(title)
    fig.tight_layout(rect=(0, bottom, 1, 0.96))
    return fig


def _boxplot(
    ax: Axes, groups: Sequence[tuple[str, str, np.ndarray]], values_map: Any = None
) -> None:
    """Draw one box per (label, strategy, values) group, coloured by strategy."""
    data = [values_map(v) if values_map else v for _, _, v in groups]
    parts = ax.boxplot(data, widths=0.6, patch_artist=True, showfliers=True)
    ax.set_xticks(range(1, len(groups) + 1), [label for label, _, _ in groups])
    for i, (patch, (_, strategy, _)) in enumerate(zip(parts["boxes"], groups, strict=True)):
        patch.set_facecolor(strategy_color(strategy, i))
        patch.set_alpha(0.45)
    for median in parts["medians"]:
        median.set_color("k")
    ax.tick_params(axis="x", labelsize=8, labelrotation=15)
    ax.grid(alpha=0.3, axis="y")


def rmse_boxplot_figure(
    spec: PlantSpec,
    groups: Sequence[tuple[str, str, pd.DataFrame]],
    *,
    title: str,
) -> Figure:
    """Tracking RMSE per strategy, one panel per controlled variable, in physical units.

    The RMSE of a scaled error maps to physical units by the error signal's scale
    (:func:`difference_to_physical`); the right-hand axis shows the scaled value of the table.

    Args:
        spec: The plant spec (errors, tracked variables, error signals with units).
        groups: (label, strategy, per-episode frame with ``rmse_<error>`` columns) per box.
        title: Figure title.
    """
    n = len(spec.errors)
    fig = _new_figure(max(4.0, 1.1 * len(groups) + 1.6) * n, 4.2)
    axes = fig.subplots(1, n, squeeze=False)[0]
    for ax, error, tracked in zip(axes, spec.errors, spec.tracked, strict=True):
        signal = spec.signal(error)
        column = f"rmse_{error}"
        boxes = [
            (label, strategy, frame[column].to_numpy(dtype=float))
            for label, strategy, frame in groups
        ]
        _boxplot(ax, boxes, values_map=lambda v, s=signal: difference_to_physical(s, v))
        ax.set_title(f"{spec.signal(tracked).description} ({tracked})", fontsize=10)
        ax.set_ylabel(f"RMSE of e({tracked}) [{signal.unit}]")
        right = ax.secondary_yaxis(
            "right",
            functions=(
                lambda y, s=signal: _difference_to_scaled(s, y),
                lambda x, s=signal: difference_to_physical(s, x),
            ),
        )
        right.set_ylabel(f"RMSE of e({tracked}) [scaled]", fontsize=8)
    fig.suptitle(title)
    fig.tight_layout(rect=(0, 0, 1, 0.94))
    return fig


def reward_boxplot_figure(
    groups: Sequence[tuple[str, str, pd.DataFrame]],
    *,
    title: str,
    reference: tuple[str, float] | None = None,
) -> Figure:
    """Cumulative (undiscounted) reward per strategy.

    Args:
        groups: (label, strategy, per-episode frame with ``cumulative_reward``) per box.
        title: Figure title.
        reference: Optional (label, value) drawn as a dashed horizontal line (e.g. the best
            historical run).
    """
    fig = _new_figure(max(4.5, 1.2 * len(groups) + 2.0), 4.2)
    ax = fig.subplots()
    boxes = [
        (label, strategy, frame["cumulative_reward"].to_numpy(dtype=float))
        for label, strategy, frame in groups
    ]
    _boxplot(ax, boxes)
    if reference is not None:
        ax.axhline(reference[1], color="tab:red", ls="--", lw=1, label=reference[0])
        ax.legend(fontsize=8, loc="best")
    ax.set_ylabel("cumulative reward [-]")
    ax.set_title(title, fontsize=11)
    fig.tight_layout()
    return fig


# -------------------------------------------------------------------- model diagnostics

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


# ------------------------------------------------------------------------------ shadow mode


def shadow_action_figure(steps: pd.DataFrame, spec: PlantSpec, run: int) -> Figure:
    """Logged against recommended actions of one replayed run (physical units), far-off marked."""
    block = steps[steps["run_id"] == run]
    hours = block["time_min"].to_numpy() / 60.0
    far = block["far_off"].to_numpy()
    fig = _new_figure(8, 2.4 * spec.n_actions)
    axes = fig.subplots(spec.n_actions, 1, sharex=True, squeeze=False)[:, 0]
    for ax, signal in zip(axes, spec.actions, strict=True):
        a = signal.name
        ax.step(hours, block[f"{a}_logged_phys"], where="post", label="logged", color="0.3")
        ax.step(
            hours, block[f"{a}_recommended_phys"], where="post", label="HOFLON", color="tab:blue"
        )
        if far.any():
            ax.plot(
                hours[far],
                block[f"{a}_recommended_phys"].to_numpy()[far],
                "x",
                color="tab:red",
                label="far off (φ_lat above threshold)",
            )
        ax.set_ylabel(f"{a} [{signal.unit}]" if signal.unit else a)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    axes[0].set_title(f"{spec.title}: shadow replay of run {run}")
    axes[-1].set_xlabel("time [h]")
    fig.tight_layout()
    return fig


def shadow_score_figure(
    steps: pd.DataFrame, spec: PlantSpec, run: int, threshold: float, phi_space: str
) -> Figure:
    """Q̂ of the logged and the recommended actions, and φ_lat of both against the threshold."""
    block = steps[steps["run_id"] == run]
    hours = block["time_min"].to_numpy() / 60.0
    fig = _new_figure(8, 5)
    top, bottom = fig.subplots(2, 1, sharex=True)
    top.plot(hours, block["q_logged"], label="Q̂ logged action", color="0.3")
    top.plot(hours, block["q_recommended"], label="Q̂ recommended", color="tab:blue")
    top.set_ylabel("predicted return Q̂")
    top.legend(loc="best", fontsize=8)
    top.grid(alpha=0.3)
    bottom.semilogy(hours, block["phi_logged"], label="φ_lat logged", color="0.3")
    bottom.semilogy(hours, block["phi_recommended"], label="φ_lat recommended", color="tab:blue")
    bottom.axhline(threshold, color="tab:red", ls="--", lw=1, label="far-off threshold")
    bottom.set_ylabel(f"φ_lat ({phi_space})")
    bottom.set_xlabel("time [h]")
    bottom.legend(loc="best", fontsize=8)
    bottom.grid(alpha=0.3)
    top.set_title(f"{spec.title}: critic and manifold scores, run {run}")
    fig.tight_layout()
    return fig


def save_figure(fig: Figure, path: Path, dpi: int = DEFAULT_DPI) -> Path:
    """Save as PNG with deterministic metadata (no software/date stamp)."""
    path = Path(path)
    fig.savefig(path, dpi=dpi, metadata={"Software": None})
    return path
