"""Shadow mode: what HOFLON would have done at every logged step, before it touches a valve.

A shadow replay walks through logged episodes. At each logged row k it fixes the state the
plant was really in — the measurement y_k, the errors e_k, the integrators I_{k−1} of the row
before and the action a_{k−1} actually applied — and solves the controller's decision-time
problem with the controller's own decision function
(:class:`~hoflon_cli.control.decision.DecisionMaker`, docs/method.md §6)::

    a*_k = argmax_a  w_Q·Q̂(y_k, e_k, I_k(a), a)/q_scale − w_AE·φ_lat(y_k, e_k, a)/φ_scale
                     − w_dU·‖a − a_{k−1}‖²

with the same weights, weight schedule (driven by the logged errors), φ_lat space and solver.
The plant then followed the logged action, not a*_k, so every step starts again from the log.

For each row it reports the mismatch a*_k − a_k per manipulated variable (scaled and physical
units), the critic's predicted return of the logged row Q̂(s_k, a_k) against that of the
recommendation Q̂(s_k, a*_k), the φ_lat of both, and flags a recommendation as *far off* when
its φ_lat exceeds a threshold taken from the AAE's training rows (default their 99th
percentile): the critic's value there is an extrapolation and should not be trusted.

Nothing here knows about simulators: a shadow replay needs only the log and the frozen models.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from hoflon_cli.errors import ConfigError, DatasetError

if TYPE_CHECKING:
    import pandas as pd

    from hoflon_cli.control.config import ControlConfig
    from hoflon_cli.plants.base import PlantSpec
    from hoflon_cli.plants.definition import PlantDefinition

__all__ = [
    "ShadowConfig",
    "ShadowResult",
    "shadow_replay",
    "phi_threshold",
    "parse_runs",
    "summarize_shadow",
]


@dataclass(frozen=True)
class ShadowConfig:
    """Settings of a shadow replay (the controller's own settings are its ControlConfig)."""

    threshold_percentile: float = 99.0
    """Far-off threshold: this percentile of φ_lat on the AAE's training rows (50/90/95/99)."""
    threshold: float | None = None
    """An explicit far-off threshold on φ_lat (in the control config's φ space); overrides."""
    chunk_rows: int = 200
    """Logged rows solved together in one batched problem (memory, not results)."""
    mismatch_tolerance: float = 0.01
    """|a* − a| above this fraction of an MV's range counts the step as a different action."""

    def __post_init__(self) -> None:
        if self.chunk_rows < 1:
            raise ConfigError(f"chunk_rows must be at least 1, got {self.chunk_rows}")
        if self.threshold is not None and not self.threshold > 0:
            raise ConfigError(f"the far-off threshold must be positive, got {self.threshold}")
        if not self.mismatch_tolerance >= 0:
            raise ConfigError("mismatch_tolerance must be >= 0")


@dataclass(frozen=True)
class ShadowResult:
    """A shadow replay: one row per logged step, one per episode, and a summary."""

    steps: pd.DataFrame
    """run_id, step, time_min, reward, per MV ``<a>_logged``/``<a>_recommended``/``<a>_delta``
    (scaled) and ``..._phys`` (physical units), ``q_logged``, ``q_recommended``, ``q_gain``,
    ``phi_logged``, ``phi_recommended``, ``objective_logged``, ``objective_recommended``,
    ``far_off``, ``logged_far_off``, ``settled``, ``solve_ms``."""
    episodes: pd.DataFrame
    """One row per replayed run (see :func:`summarize_shadow`)."""
    summary: dict[str, Any]
    """JSON-able summary (see :func:`summarize_shadow`)."""


def phi_threshold(aae: Any, space: str, config: ShadowConfig) -> tuple[float, str]:
    """The far-off threshold on φ_lat and a phrase saying where it comes from.

    Raises:
        ConfigError: The percentile is not one the AAE recorded.
    """
    if config.threshold is not None:
        return float(config.threshold), "given explicitly"
    stats = (getattr(aae, "phi_stats_", None) or {}).get(space) or {}
    key = f"p{config.threshold_percentile:g}"
    if key not in stats:
        known = ", ".join(k[1:] for k in sorted(stats) if k.startswith("p")) or "none"
        raise ConfigError(
            f"the AAE recorded no {config.threshold_percentile:g}th percentile of φ_lat in the "
            f"{space} space (known: {known}); pass an explicit threshold"
        )
    source = f"{config.threshold_percentile:g}th percentile of φ_lat on the AAE's training rows"
    return float(stats[key]), f"{source} ({space} space)"


def parse_runs(text: str | None, available: Sequence[int]) -> list[int]:
    """Run ids from ``"0,3,7-9"`` (ranges inclusive) or ``"last:5"``; None or "" means all.

    Raises:
        DatasetError: A malformed selection or a run the dataset does not have.
    """
    runs = [int(r) for r in available]
    if not text:
        return runs
    text = text.strip()
    if text.startswith("last:"):
        try:
            count = int(text[5:])
        except ValueError:
            raise DatasetError(f"--runs {text!r}: 'last:N' needs a whole number N") from None
        if count < 1:
            raise DatasetError(f"--runs {text!r}: N must be at least 1")
        return runs[-count:]
    chosen: list[int] = []
    for part in text.split(","):
        part = part.strip()
        try:
            if "-" in part[1:]:
                lo, hi = part.split("-", 1) if not part.startswith("-") else ("", "")
                chosen.extend(range(int(lo), int(hi) + 1))
            else:
                chosen.append(int(part))
        except ValueError:
            raise DatasetError(
                f"--runs {text!r}: expected run ids like '0,3,7-9' or 'last:5'"
            ) from None
    missing = [r for r in chosen if r not in set(runs)]
    if missing:
        raise DatasetError(
            f"--runs: the dataset has no run {missing[0]} (it has runs {runs[0]}..{runs[-1]})"
        )
    return list(dict.fromkeys(chosen))


def _weights_by_row(
    control: ControlConfig, errors: np.ndarray, run_ids: np.ndarray, steps: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(rows, 3) weights and (rows,) settled flags: the weight schedule run over the log."""
    from hoflon_cli.control.controller import WeightSchedule

    runs, index = np.unique(run_ids, return_inverse=True)
    n_steps = int(steps.max()) + 1
    padded = np.zeros((len(runs), n_steps, errors.shape[1]))
    padded[index, steps] = errors
    schedule = WeightSchedule(control, errors.shape[1])
    schedule.reset(len(runs))
    weights = np.zeros((len(runs), n_steps, 3))
    settled = np.zeros((len(runs), n_steps), dtype=bool)
    for k in range(n_steps):
        weights[:, k] = schedule.update(k, padded[:, k])
        settled[:, k] = schedule.settled
    return weights[index, steps], settled[index, steps]


def shadow_replay(
    frame: pd.DataFrame,
    plant: PlantDefinition,
    critic: Any,
    aae: Any,
    control: ControlConfig,
    config: ShadowConfig | None = None,
    *,
    runs: Sequence[int] | None = None,
    progress: Callable[..., None] | None = None,
) -> ShadowResult:
    """Replay logged episodes and compute HOFLON's recommendation at every logged state.

    Args:
        frame: A validated dataset of the plant (``spec.columns``, rows by run then step).
        plant: The plant's definition.
        critic: Frozen Q-critic (``predict`` on ``spec.critic_features`` rows).
        aae: Frozen AAE (``reconstruction_error(X, space=...)``, ``phi_stats_``).
        control: The controller's settings (weights, schedule, φ space, solver).
        config: Shadow settings.
        runs: Run ids to replay (default: all).
        progress: Called as ``progress(n_rows_done)`` after each chunk.

    Returns:
        The :class:`ShadowResult`.
    """
    import pandas as pd

    from hoflon_cli.control.decision import DecisionMaker, DecisionState
    from hoflon_cli.control.objective import objective_terms

    config = config if config is not None else ShadowConfig()
    spec = plant.spec
    if runs is not None:
        frame = frame[frame["run_id"].isin(list(runs))]
    frame = frame.reset_index(drop=True)
    if len(frame) == 0:
        raise DatasetError("nothing to replay: no logged rows selected")
    decision = DecisionMaker(plant, critic, aae, control)
    threshold, threshold_source = phi_threshold(aae, control.phi_space, config)

    run_ids = frame["run_id"].to_numpy()
    steps = frame["step"].to_numpy()
    obs = frame[list(spec.observation_names)].to_numpy(dtype=np.float64)
    errors = frame[list(spec.errors)].to_numpy(dtype=np.float64)
    integrators = frame[list(spec.integrators)].to_numpy(dtype=np.float64)
    logged = frame[list(spec.action_names)].to_numpy(dtype=np.float64)
    first = steps == 0
    # the state the controller would have started step k from: row k−1 of the same run
    held = np.where(first[:, None], 0.0, np.roll(integrators, 1, axis=0))
    previous = np.where(first[:, None], decision.initial[None, :], np.roll(logged, 1, axis=0))
    weights, settled = _weights_by_row(control, errors, run_ids, steps)

    recommended = np.zeros_like(logged)
    q_rec = np.zeros(len(frame))
    phi_rec = np.zeros(len(frame))
    total_rec = np.zeros(len(frame))
    solve_ms = np.zeros(len(frame))
    features = plant.loop_features()
    holds = plant.loops.hold != "never"
    for lo in range(0, len(frame), config.chunk_rows):
        hi = min(lo + config.chunk_rows, len(frame))
        part = slice(lo, hi)
        features.reset(hi - lo)
        features.set_integrators(held[part])
        state = DecisionState(
            obs[part],
            errors[part],
            features.preview(errors[part]),  # I_k if not held, as dataset row k defines it
            held[part] if holds else None,
            previous[part],
            weights[part],
        )
        chosen = decision.decide(state)
        solve_ms[part] = 1e3 * chosen.seconds / (hi - lo)
        recommended[part] = chosen.actions
        q_rec[part] = chosen.terms.q_hat
        phi_rec[part] = chosen.terms.phi_lat
        total_rec[part] = chosen.terms.total
        if progress is not None:
            progress(hi - lo)

    # the logged rows exactly as logged (their own integrators), one call per model
    q_log, phi_log = decision.logged_terms(frame)
    logged_terms = objective_terms(
        q_log, phi_log, logged, previous, weights[:, 0], weights[:, 1], weights[:, 2],
        decision.scales,
    )  # fmt: skip

    out: dict[str, Any] = {
        "run_id": run_ids,
        "step": steps,
        "time_min": frame["time_min"].to_numpy(),
        "reward": frame["reward"].to_numpy(),
    }
    for j, signal in enumerate(spec.actions):
        a = signal.name
        out[f"{a}_logged"] = logged[:, j]
        out[f"{a}_recommended"] = recommended[:, j]
        out[f"{a}_delta"] = recommended[:, j] - logged[:, j]
        out[f"{a}_logged_phys"] = signal.to_physical(logged[:, j])
        out[f"{a}_recommended_phys"] = signal.to_physical(recommended[:, j])
        out[f"{a}_delta_phys"] = out[f"{a}_recommended_phys"] - out[f"{a}_logged_phys"]
    out.update(
        {
            "q_logged": q_log,
            "q_recommended": q_rec,
            "q_gain": q_rec - q_log,
            "phi_logged": phi_log,
            "phi_recommended": phi_rec,
            "objective_logged": logged_terms.total,
            "objective_recommended": total_rec,
            "far_off": phi_rec > threshold,
            "logged_far_off": phi_log > threshold,
            "settled": settled,
            "solve_ms": solve_ms,
        }
    )
    table = pd.DataFrame(out)
    episodes, summary = summarize_shadow(table, spec, config)
    summary.update(
        {
            "threshold": threshold,
            "threshold_source": threshold_source,
            "phi_space": control.phi_space,
            "solver": control.solver,
            "scales": decision.scales.to_dict(),
        }
    )
    return ShadowResult(table, episodes, summary)


def _stats(values: np.ndarray) -> dict[str, float]:
    values = np.asarray(values, dtype=np.float64)
    return {
        "mean": float(values.mean()),
        "median": float(np.median(values)),
        "p95": float(np.percentile(values, 95)),
        "max": float(values.max()),
    }


def summarize_shadow(
    steps: pd.DataFrame, spec: PlantSpec, config: ShadowConfig
) -> tuple[pd.DataFrame, dict[str, Any]]:
    """Per-episode table and JSON-able summary of a shadow steps table.

    Summary keys: ``n_runs``, ``n_steps``; ``actions`` (per MV: unit, mean/RMS/max |a* − a| in
    physical units, mean |a* − a| scaled, fraction of steps differing by more than the
    tolerance); ``q`` (means of Q̂ logged/recommended, mean and median gain, fraction of steps
    with a positive gain); ``predicted_improvement`` (mean Q̂ gain over the steps whose
    recommendation is not far off) and ``predicted_improvement_all``; ``phi`` (stats of φ_lat
    logged/recommended, far-off counts).
    """
    import pandas as pd

    near = ~steps["far_off"].to_numpy()
    gain = steps["q_gain"].to_numpy()
    actions: dict[str, Any] = {}
    for signal in spec.actions:
        a = signal.name
        delta = steps[f"{a}_delta_phys"].to_numpy()
        bounded = signal.low is not None and signal.high is not None
        span = float(signal.high - signal.low) if bounded else 1.0  # type: ignore[operator]
        actions[a] = {
            "unit": signal.unit,
            "mean_abs_delta": float(np.mean(np.abs(delta))),
            "rms_delta": float(np.sqrt(np.mean(delta**2))),
            "max_abs_delta": float(np.max(np.abs(delta))),
            "mean_delta": float(np.mean(delta)),
            "mean_abs_delta_scaled": float(np.mean(np.abs(steps[f"{a}_delta"]))),
            "fraction_different": float(
                np.mean(np.abs(steps[f"{a}_delta"].to_numpy()) > config.mismatch_tolerance * span)
            ),
        }
    summary: dict[str, Any] = {
        "n_runs": int(steps["run_id"].nunique()),
        "n_steps": int(len(steps)),
        "actions": actions,
        "q": {
            "logged_mean": float(steps["q_logged"].mean()),
            "recommended_mean": float(steps["q_recommended"].mean()),
            "gain_mean": float(gain.mean()),
            "gain_median": float(np.median(gain)),
            "fraction_improved": float(np.mean(gain > 0)),
        },
        "predicted_improvement": float(gain[near].mean()) if near.any() else None,
        "predicted_improvement_all": float(gain.mean()),
        "phi": {
            "logged": _stats(steps["phi_logged"].to_numpy()),
            "recommended": _stats(steps["phi_recommended"].to_numpy()),
            "n_far_off": int((~near).sum()),
            "far_off_fraction": float(np.mean(~near)),
            "n_logged_far_off": int(steps["logged_far_off"].sum()),
        },
        "solve_ms": _stats(steps["solve_ms"].to_numpy()),
    }
    groups = steps.groupby("run_id", sort=True)
    per_run = pd.DataFrame(
        {
            "n_steps": groups.size(),
            "cumulative_reward": groups["reward"].sum(),
            "q_logged_first": groups["q_logged"].first(),
            "q_recommended_first": groups["q_recommended"].first(),
            "q_gain_mean": groups["q_gain"].mean(),
            "fraction_improved": groups["q_gain"].apply(lambda g: float(np.mean(g > 0))),
            "n_far_off": groups["far_off"].sum().astype(np.int64),
        }
    )
    for signal in spec.actions:
        a = signal.name
        per_run[f"mean_abs_delta_{a}"] = groups[f"{a}_delta_phys"].apply(
            lambda d: float(np.mean(np.abs(d)))
        )
    return per_run.reset_index(), summary
