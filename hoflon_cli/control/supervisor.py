"""The safety supervisor: what stands between a HOFLON decision and a plant's valves.

Every sample, before anything is written, the supervisor looks at the measurements, the
decision and the plant's health and decides what the manipulated variables become:

* **Clamping, always.** Whatever is written — HOFLON's move or the fallback's — is clipped to
  the MV bounds and to a per-MV move-rate limit around the value in place.
* **Shedding to the fallback.** HOFLON hands the loops back when a measurement is missing
  (NaN), outside its physical bounds, stale (its source timestamp older than ``stale_samples``
  sampling periods) or marked Bad by the control system; when the decision is far off the data
  manifold (φ_lat above the threshold learned from the training rows, as shadow mode flags it);
  when the decision raised or missed its time budget; when the plant's heartbeat stopped; and
  when the operator disables it. The first cause is recorded as the reason.
* **The fallback** is the plant's PI loop (its law and gains: the behaviour PI of the plant's
  definition with configured gains) or "hold the last MVs". On the hand-back its integrators are
  back-initialised from the MVs in place, so its first output equals them (bumpless); while a
  measurement it needs is unusable it holds.
* **Returning** to HOFLON needs ``clean_samples`` consecutive samples without a fault (and the
  operator's consent); the first HOFLON move is then clamped to the move limit of the value in
  place, so the return is bumpless too.

The supervisor is plain NumPy over N lockstep loops (one row per plant or episode), with no I/O:
``hoflon serve`` runs it against a plant over OPC UA, and the closed-loop evaluation runs it
against the simulator (:class:`SupervisedController`), so its fallback is tested under the same
faults.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from hoflon_cli.config import require
from hoflon_cli.errors import ConfigError

if TYPE_CHECKING:
    from hoflon_cli.control.decision import Decision
    from hoflon_cli.plants.definition import PlantDefinition

__all__ = [
    "SupervisorConfig",
    "Health",
    "Verdict",
    "FallbackPI",
    "SafetySupervisor",
    "SupervisedController",
    "MODES",
    "REASONS",
]

MODES = ("hoflon", "fallback")
"""Who is in command of a loop: HOFLON's decision or the fallback."""

REASONS = (
    "nan",
    "out-of-bounds",
    "stale",
    "bad-status",
    "far-off",
    "decision-error",
    "late",
    "heartbeat",
    "disabled",
)
"""Why a loop was handed to the fallback, in the order they are checked."""


@dataclass(frozen=True)
class SupervisorConfig:
    """Settings of the safety supervisor (per plant: the ``[supervisor]`` table)."""

    move_limit: tuple[float, ...] = ()
    """Largest change of each MV per sample, scaled units (empty: the MV's whole range)."""
    stale_samples: float = 3.0
    """A measurement whose source timestamp is older than this many sampling periods is stale."""
    phi_threshold: float | None = None
    """Far-off gate on the decision's φ_lat (None: ``phi_percentile`` of the training rows)."""
    phi_percentile: float = 99.0
    """Percentile of the AAE's training φ_lat used as the gate when no threshold is given."""
    decision_budget_s: float = 1.0
    """A decision that takes longer (or raises) is a fault."""
    clean_samples: int = 5
    """Consecutive samples without a fault before HOFLON takes the loops back."""
    fallback: Literal["pi", "hold"] = "pi"
    """The fallback: the plant's PI loop, or hold the last MVs."""
    fallback_kp: tuple[float, ...] = ()
    """The fallback PI's proportional gains per loop (empty: the behaviour PI's base gains)."""
    fallback_ki: tuple[float, ...] = ()
    """The fallback PI's integral gains per loop (empty: the behaviour PI's base gains)."""

    def __post_init__(self) -> None:
        require(all(v > 0 for v in self.move_limit), "move_limit", self.move_limit, "> 0")
        require(self.stale_samples > 0, "stale_samples", self.stale_samples, "> 0")
        require(self.decision_budget_s > 0, "decision_budget_s", self.decision_budget_s, "> 0")
        require(self.clean_samples >= 1, "clean_samples", self.clean_samples, ">= 1")
        require(
            0 < self.phi_percentile <= 100, "phi_percentile", self.phi_percentile, "in (0, 100]"
        )
        require(self.fallback in ("pi", "hold"), "fallback", self.fallback, "'pi' or 'hold'")
        if self.phi_threshold is not None:
            require(self.phi_threshold > 0, "phi_threshold", self.phi_threshold, "> 0")


@dataclass
class Health:
    """What the plant side says about one sample, per loop (arrays of shape (n,) or (n, n_obs))."""

    bad_status: np.ndarray | None = None
    """(n, n_obs) True where the control system marks a measurement Bad."""
    age_samples: np.ndarray | None = None
    """(n, n_obs) age of each measurement's source timestamp, in sampling periods."""
    heartbeat_ok: np.ndarray | None = None
    """(n,) False when the plant's heartbeat stopped."""
    enabled: np.ndarray | None = None
    """(n,) the operator's enable (False: hand the loops back)."""
    decision_seconds: float = 0.0
    """Wall time of the decision (the batch's)."""
    decision_error: str | None = None
    """The decision raised (its one-line message), or None."""


@dataclass(frozen=True)
class Verdict:
    """What the supervisor decided for one sample."""

    actions: np.ndarray
    """(n, n_act) the MVs to write (clamped)."""
    mode: np.ndarray
    """(n,) "hoflon" or "fallback" after this sample."""
    reason: np.ndarray
    """(n,) the first fault of this sample ("" when clean)."""
    last_reason: np.ndarray
    """(n,) the reason of the last hand-back (kept while in fallback and after)."""
    clamped: np.ndarray
    """(n,) True where the written MVs differ from what was asked (bounds or move limit)."""
    proposed: np.ndarray
    """(n, n_act) what was asked before clamping (HOFLON's move or the fallback's)."""


class FallbackPI:
    """The base-layer PI loops the supervisor hands back to: the plant's own law and pairing.

    ``u = clip(bias + Kp·e_loop + Ki·I)`` with loop errors and the integrator's increment per
    step from the plant's loop features (I in the behaviour PI's units); integrator i advances
    unless its output sits on a bound and its error pushes further (conditional integration). :meth:`back_initialise` sets I so that the output equals the MVs
    in place (bumpless transfer).
    """

    def __init__(self, plant: PlantDefinition, config: SupervisorConfig, n: int = 1) -> None:
        behaviour = plant.behaviour
        n_loops = plant.spec.n_actions
        kp = config.fallback_kp or (behaviour.kp if behaviour is not None else ())
        ki = config.fallback_ki or (behaviour.ki if behaviour is not None else ())
        if len(kp) != n_loops or len(ki) != n_loops:
            raise ConfigError(
                f"the fallback PI of {plant.id} needs {n_loops} Kp and Ki gains (fallback_kp, "
                "fallback_ki), and the plant has no behaviour PI to take them from"
            )
        bias = behaviour.bias if behaviour is not None and behaviour.bias else (0.0,) * n_loops
        self.kp, self.ki = np.asarray(kp, float), np.asarray(ki, float)
        self.bias = np.asarray(bias, float)
        self.features = plant.loop_features(n)
        self.low, self.high = plant.spec.action_low, plant.spec.action_high
        self.integral = np.zeros((n, n_loops))

    def back_initialise(
        self, rows: np.ndarray, observations: np.ndarray, applied: np.ndarray
    ) -> None:
        """For loops ``rows``: integrators such that the PI's output equals ``applied`` now."""
        loop = self.features.loop_errors(self.features.errors(observations[rows]))
        ki = np.where(self.ki != 0, self.ki, 1.0)
        self.integral[rows] = np.where(
            self.ki != 0, (applied[rows] - self.bias - self.kp * loop) / ki, 0.0
        )

    def act(self, observations: np.ndarray, usable: np.ndarray, previous: np.ndarray) -> np.ndarray:
        """(n, n_act) the PI's outputs; loops with an unusable measurement hold ``previous``."""
        safe = np.where(usable[:, None], observations, 0.0)
        loop = self.features.loop_errors(self.features.errors(safe))
        unclipped = self.bias + self.kp * loop + self.ki * self.integral
        out = np.clip(unclipped, self.low, self.high)
        pushing = ((unclipped > self.high) & (loop * np.sign(self.kp) > 0)) | (
            (unclipped < self.low) & (loop * np.sign(self.kp) < 0)
        )
        step = np.where(pushing | ~usable[:, None], 0.0, loop * self.features.increment)
        self.integral = self.integral + step
        return np.where(usable[:, None], out, previous)


def _bounds_of(signals: Sequence[Any]) -> tuple[np.ndarray, np.ndarray]:
    low = np.array([-np.inf if s.low is None else s.low for s in signals], dtype=float)
    high = np.array([np.inf if s.high is None else s.high for s in signals], dtype=float)
    return low, high


class SafetySupervisor:
    """The supervisor of N loops (module docstring).

    Args:
        plant: The plant's definition (MV bounds, loop rule, behaviour PI).
        config: Supervisor settings.
        phi_threshold: The far-off gate on φ_lat (None: no gate).
        observation_bounds: (low, high) scaled bounds of each measurement (default: the
            plant spec's, unbounded where it has none; a live service passes its tag map's).
        n: Number of loops (plants or lockstep episodes).
    """

    def __init__(
        self,
        plant: PlantDefinition,
        config: SupervisorConfig | None = None,
        *,
        phi_threshold: float | None = None,
        observation_bounds: tuple[np.ndarray, np.ndarray] | None = None,
        n: int = 1,
    ) -> None:
        self.plant = plant
        self.config = config if config is not None else SupervisorConfig()
        spec = plant.spec
        self.low, self.high = spec.action_low, spec.action_high
        limit = self.config.move_limit or tuple(self.high - self.low)
        if len(limit) != spec.n_actions:
            raise ConfigError(
                f"move_limit needs {spec.n_actions} values (one per MV of {plant.id}), "
                f"got {len(limit)}"
            )
        self.move_limit = np.asarray(limit, dtype=float)
        self.obs_low, self.obs_high = (
            _bounds_of(spec.observations)
            if observation_bounds is None
            else (
                np.asarray(observation_bounds[0], float),
                np.asarray(observation_bounds[1], float),
            )
        )
        self.phi_threshold = (
            self.config.phi_threshold if self.config.phi_threshold is not None else phi_threshold
        )
        self.reset(n, np.tile((self.low + self.high) / 2, (n, 1)))

    def reset(self, n: int, applied: np.ndarray) -> None:
        """Start ``n`` loops with HOFLON in command and ``applied`` (n, n_act) the MVs in place."""
        self.n = int(n)
        self.applied = np.array(applied, dtype=float, copy=True).reshape(self.n, -1)
        self.mode = np.full(self.n, "hoflon", dtype=object)
        self.clean = np.zeros(self.n, dtype=np.int64)
        self.last_reason = np.full(self.n, "", dtype=object)
        self.fallback = (
            FallbackPI(self.plant, self.config, self.n) if self.config.fallback == "pi" else None
        )

    # ------------------------------------------------------------------------------ checks

    def faults(
        self, observations: np.ndarray, decision: Decision | None, health: Health
    ) -> np.ndarray:
        """(n,) the first fault of each loop this sample ("" when clean), in :data:`REASONS` order."""
        obs = np.asarray(observations, dtype=float)
        reason = np.full(self.n, "", dtype=object)

        def flag(mask: np.ndarray, what: str) -> None:
            reason[(reason == "") & np.asarray(mask, dtype=bool)] = what

        finite = np.isfinite(obs)
        flag(~finite.all(axis=1), "nan")
        inside = (obs >= self.obs_low) & (obs <= self.obs_high)
        flag(~(inside | ~finite).all(axis=1), "out-of-bounds")
        if health.age_samples is not None:
            flag((np.asarray(health.age_samples) > self.config.stale_samples).any(axis=1), "stale")
        if health.bad_status is not None:
            flag(np.asarray(health.bad_status, dtype=bool).any(axis=1), "bad-status")
        if decision is not None and self.phi_threshold is not None:
            flag(np.asarray(decision.terms.phi_lat) > self.phi_threshold, "far-off")
        if health.decision_error is not None:
            flag(np.ones(self.n, dtype=bool), "decision-error")
        elif decision is None:
            flag(np.ones(self.n, dtype=bool), "decision-error")
        if health.decision_seconds > self.config.decision_budget_s:
            flag(np.ones(self.n, dtype=bool), "late")
        if health.heartbeat_ok is not None:
            flag(~np.asarray(health.heartbeat_ok, dtype=bool), "heartbeat")
        if health.enabled is not None:
            flag(~np.asarray(health.enabled, dtype=bool), "disabled")
        return reason

    def clamp(self, proposed: np.ndarray) -> np.ndarray:
        """``proposed`` clipped to the MV bounds and to the move limit around the MVs in place."""
        lo = np.maximum(self.low, self.applied - self.move_limit)
        hi = np.minimum(self.high, self.applied + self.move_limit)
        return np.clip(np.where(np.isfinite(proposed), proposed, self.applied), lo, hi)

    # -------------------------------------------------------------------------------- step

    def step(
        self, observations: np.ndarray, decision: Decision | None, health: Health | None = None
    ) -> Verdict:
        """One sample: check, pick who commands each loop, clamp; returns what to write."""
        health = health if health is not None else Health()
        obs = np.asarray(observations, dtype=float)
        reason = self.faults(obs, decision, health)
        faulty = reason != ""
        shed = (self.mode == "hoflon") & faulty
        self.last_reason = np.where(shed, reason, self.last_reason)
        self.clean = np.where(faulty, 0, self.clean + 1)
        back = (self.mode == "fallback") & (self.clean >= self.config.clean_samples)
        self.mode = np.where(shed, "fallback", np.where(back, "hoflon", self.mode))
        usable = np.isfinite(obs).all(axis=1) & np.isin(
            reason, ("", "far-off", "decision-error", "late", "heartbeat", "disabled")
        )
        if self.fallback is not None and shed.any():
            self.fallback.back_initialise(np.flatnonzero(shed), np.where(np.isfinite(obs), obs, 0.0),
                                          self.applied)  # fmt: skip
        if self.fallback is not None:
            fallback = self.fallback.act(obs, usable, self.applied)
        else:
            fallback = self.applied.copy()
        hoflon = decision.actions if decision is not None else self.applied
        proposed = np.where((self.mode == "hoflon")[:, None], hoflon, fallback)
        actions = self.clamp(proposed)
        clamped = np.any(np.abs(actions - proposed) > 0, axis=1)
        self.applied = actions
        return Verdict(
            actions=actions.copy(),
            mode=self.mode.copy(),
            reason=reason,
            last_reason=self.last_reason.copy(),
            clamped=clamped,
            proposed=proposed,
        )


@dataclass
class SupervisedController:
    """HOFLON behind the supervisor, as a lockstep Policy for closed-loop evaluation.

    Each step HOFLON proposes, the supervisor decides what is applied, and HOFLON commits the
    applied MVs (so its integrators and a_{k−1} follow the plant). The step log gains the
    supervisor's ``mode`` (1 = HOFLON, 0 = fallback), ``fault`` and ``clamped`` columns.

    Args:
        controller: A :class:`~hoflon_cli.control.controller.HoflonController`.
        supervisor: The :class:`SafetySupervisor` of the same plant.
    """

    controller: Any
    supervisor: SafetySupervisor
    name: str = "hoflon-supervised"
    reasons: list[np.ndarray] = field(default_factory=list)

    @property
    def features(self) -> Any:
        """HOFLON's loop features (they follow the applied MVs)."""
        return self.controller.features

    @property
    def step_log(self) -> list[dict[str, np.ndarray]]:
        """HOFLON's step log with the supervisor's columns."""
        return self.controller.step_log

    def observe_health(self, age_samples: np.ndarray | None) -> None:
        """The age of each measurement (samples), as its timestamps tell, for the next ``act``."""
        self._age = None if age_samples is None else np.array(age_samples, dtype=float)

    def reset(self, rngs: Sequence[np.random.Generator]) -> None:
        """Start len(rngs) episodes: HOFLON in command, its a_{−1} in place."""
        self._age = None
        self.controller.reset(rngs)
        self.supervisor.reset(len(rngs), np.tile(self.controller.initial, (len(rngs), 1)))
        self.reasons = []

    def params(self) -> list[dict[str, Any]]:
        """Per-episode parameters (none)."""
        return self.controller.params()

    def act(self, observations: np.ndarray) -> np.ndarray:
        """HOFLON's proposal through the supervisor; commits what is applied."""
        import time

        started = time.perf_counter()
        error = None
        decision = None
        safe = np.where(np.isfinite(observations), observations, 0.0)
        try:
            decision = self.controller.propose(safe)
        except Exception as err:  # noqa: BLE001 - a failing decision is a fault, not a crash
            error = f"{type(err).__name__}: {err}"
        health = Health(
            decision_seconds=time.perf_counter() - started,
            decision_error=error,
            age_samples=getattr(self, "_age", None),
        )
        verdict = self.supervisor.step(observations, decision, health)
        self.controller.commit(verdict.actions, observations=safe)
        log = self.controller.step_log[-1]
        log["mode"] = (verdict.mode == "hoflon").astype(np.int64)
        log["fault"] = np.asarray(verdict.reason, dtype=object).astype(str)
        log["clamped"] = verdict.clamped
        self.reasons.append(verdict.reason)
        return verdict.actions
