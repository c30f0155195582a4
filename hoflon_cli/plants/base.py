"""Plant building blocks: named signals, the plant spec, and the plant base class.

A :class:`PlantSpec` is the single source of truth for a benchmark's names, units, bounds and
scaling. Dataset columns, learning features, CLI tables and report axes all derive from it.

A :class:`Plant` offers two views of the same simulator:

* a Gymnasium-shaped single-episode API (``reset(*, seed=None, options=None)``,
  ``step(action)``, ``self.np_random``), and
* a batched lockstep engine, :class:`EpisodeBatch`, that steps N episodes at once. Every
  operation in it is elementwise over episodes (no shared step size, no shared reductions), so
  one episode's numbers are bit-identical whether it runs alone or in a batch of any size.

Reset is split in two so that a rollout can honour the draw order of docs/method.md §2.3 / §3.3: first
:meth:`EpisodeBatch.reset_state` draws the initial state (paper machine: ``x0``), then a policy
draws its per-episode parameters from the same generators, then :meth:`EpisodeBatch.observe`
draws the first measurement noise.
"""

from __future__ import annotations

import abc
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

import numpy as np

from hoflon_cli.errors import PlantError

__all__ = [
    "Signal",
    "PlantSpec",
    "Plant",
    "EpisodeBatch",
    "StepResult",
    "SafetyLimits",
    "ACTION_BOUND_TOLERANCE",
    "params_from_dict",
]

ACTION_BOUND_TOLERANCE = 1e-9
"""Actions this far outside their bounds are clipped silently; further out is a PlantError."""


@dataclass(frozen=True)
class Signal:
    """A named signal of a plant, stored in scaled units.

    ``physical = offset + scale * scaled``. ``low``/``high`` are bounds in SCALED units (every
    action has them; most observations do not).
    """

    name: str = ""
    """Column name in datasets, e.g. ``"P"`` or ``"U1"``."""
    unit: str = ""
    """Physical unit of ``to_physical(value)``, e.g. ``"kg/m3"``."""
    description: str = ""
    """One-line human description."""
    scale: float = 1.0
    """Physical units per scaled unit."""
    offset: float = 0.0
    """Physical value at scaled 0."""
    low: float | None = None
    """Lower bound in scaled units, or None."""
    high: float | None = None
    """Upper bound in scaled units, or None."""

    def to_physical(self, x: Any) -> Any:
        """Map scaled values to physical units: ``offset + scale * x``."""
        return self.offset + self.scale * np.asarray(x, dtype=float)

    def to_scaled(self, x: Any) -> Any:
        """Map physical values to scaled units: ``(x - offset) / scale``."""
        return (np.asarray(x, dtype=float) - self.offset) / self.scale

    @property
    def physical_low(self) -> float | None:
        """Lower bound in physical units, or None."""
        return None if self.low is None else float(self.to_physical(self.low))

    @property
    def physical_high(self) -> float | None:
        """Upper bound in physical units, or None."""
        return None if self.high is None else float(self.to_physical(self.high))

    def to_dict(self) -> dict[str, Any]:
        """JSON-able description."""
        return asdict(self)


@dataclass(frozen=True)
class PlantSpec:
    """Everything about a benchmark that is not its dynamics: names, units, scaling, columns."""

    id: str = ""
    """Kebab-case plant id, e.g. ``"polymerization-cstr"``."""
    short: str = ""
    """Short CLI name, e.g. ``"poly"``."""
    version: int = 1
    """Plant version; bumped whenever simulated numbers change."""
    title: str = ""
    """Human title."""
    n_steps: int = 1
    """Steps per episode (time limit)."""
    dt_seconds: float = 1.0
    """Length of one step in seconds."""
    observations: tuple[Signal, ...] = ()
    """Measured signals, scaled, in observation-vector order."""
    actions: tuple[Signal, ...] = ()
    """Manipulated signals, scaled, in action-vector order (all bounded)."""
    errors: tuple[str, ...] = ()
    """Tracking-error column names (set-point minus measurement)."""
    tracked: tuple[str, ...] = ()
    """Observation tracked by each error."""
    setpoint: tuple[float, ...] = ()
    """Scaled set-point of each tracked observation."""
    integrators: tuple[str, ...] = ()
    """Integrator column names, one per action (integrator i drives action i)."""
    columns: tuple[str, ...] = ()
    """Full dataset column order (docs/method.md §2.5 / §3.5)."""
    critic_features: tuple[str, ...] = ()
    """Q-critic feature order (docs/method.md §5.1)."""
    aae_features: tuple[str, ...] = ()
    """Default adversarial-autoencoder features (docs/method.md §5.2)."""
    aae_features_with_integrators: tuple[str, ...] = ()
    """AAE features including the integrators (the paper's table)."""
    state_features: tuple[str, ...] = ()
    """Critic features without the actions (IQL state)."""
    derived: tuple[Signal, ...] = field(default=())
    """Other dataset columns with units: errors, integrators, error metric, reward."""

    @property
    def observation_names(self) -> tuple[str, ...]:
        """Names of the observations, in order."""
        return tuple(s.name for s in self.observations)

    @property
    def action_names(self) -> tuple[str, ...]:
        """Names of the actions, in order."""
        return tuple(s.name for s in self.actions)

    @property
    def n_observations(self) -> int:
        """Length of the observation vector."""
        return len(self.observations)

    @property
    def n_actions(self) -> int:
        """Length of the action vector."""
        return len(self.actions)

    @property
    def action_low(self) -> np.ndarray:
        """Scaled lower action bounds, shape (n_actions,)."""
        return np.array([s.low for s in self.actions], dtype=float)

    @property
    def action_high(self) -> np.ndarray:
        """Scaled upper action bounds, shape (n_actions,)."""
        return np.array([s.high for s in self.actions], dtype=float)

    @property
    def signals(self) -> tuple[Signal, ...]:
        """Every named signal: observations, actions, then derived columns."""
        return self.observations + self.actions + self.derived

    @property
    def setpoint_features(self) -> tuple[str, ...]:
        """Feature names of the target of a model conditioned on it: ``sp_<tracked output>``.

        A conditioned model (``condition = "target"``, docs/method.md §5.5) sees the scaled
        set-point of every tracked output as a feature, constant within a run.
        """
        return tuple(f"sp_{name}" for name in self.tracked)

    def conditioned(self) -> PlantSpec:
        """This spec with the target among the model features (docs/method.md §5.5).

        The set-point features follow the state features (so the critic's features stay the
        state features followed by the actions) and end both AAE feature lists.
        """
        target = self.setpoint_features
        state = self.state_features + target
        return replace(
            self,
            state_features=state,
            critic_features=state + self.action_names,
            aae_features=self.aae_features + target,
            aae_features_with_integrators=self.aae_features_with_integrators + target,
        )

    def relative(self) -> PlantSpec:
        """This spec's features for a model in coordinates relative to the target
        (``condition = "deviation"``, docs/method.md §5.5): without the tracked outputs.

        Relative to the target, a tracked output is its error (they differ by the set-point
        alone), so the error columns carry it; the action columns keep their names and hold
        each input minus the target grade's steady-state input.
        """
        tracked = set(self.tracked)

        def keep(names: tuple[str, ...]) -> tuple[str, ...]:
            return tuple(name for name in names if name not in tracked)

        return replace(
            self,
            state_features=keep(self.state_features),
            critic_features=keep(self.critic_features),
            aae_features=keep(self.aae_features),
            aae_features_with_integrators=keep(self.aae_features_with_integrators),
        )

    def signal(self, name: str) -> Signal:
        """The signal called ``name``; PlantError if there is none."""
        for s in self.signals:
            if s.name == name:
                return s
        raise PlantError(f"plant {self.short} has no signal '{name}'")

    def time_min(self, step: Any) -> Any:
        """Dataset ``time_min`` of row ``step``: the end of the interval, ``(k+1)*dt/60``."""
        return (np.asarray(step) + 1) * (self.dt_seconds / 60.0)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able description (stored in dataset metadata and model artifacts)."""
        out: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in ("observations", "actions", "derived"):
                out[f.name] = [s.to_dict() for s in value]
            elif isinstance(value, tuple):
                out[f.name] = list(value)
            else:
                out[f.name] = value
        return out


@dataclass(frozen=True)
class StepResult:
    """What :meth:`EpisodeBatch.step` returns for N episodes."""

    observation: np.ndarray
    """(n, n_obs) measurement y_{k+1}."""
    reward: np.ndarray
    """(n,) reward r_k of the step just taken."""
    metric: np.ndarray
    """(n,) tracking metric of y_k (poly e_k, paper m_k)."""
    terminated: np.ndarray
    """(n,) bool; always False (no safety trip configured)."""
    truncated: np.ndarray
    """(n,) bool; True once the time limit is reached."""


@dataclass(frozen=True)
class SafetyLimits:
    """Limits a plant declares as unsafe to cross, counted as violations (docs/method.md §12).

    A violation is one step at which a true measurement is above its ceiling or below its
    floor, or an applied move exceeds its limit.
    """

    ceilings: Mapping[str, float] = field(default_factory=dict)
    """Observation name -> highest safe value, physical units."""
    floors: Mapping[str, float] = field(default_factory=dict)
    """Observation name -> lowest safe value, physical units."""
    move_limits: Mapping[str, float] = field(default_factory=dict)
    """Action name -> largest safe move per step, physical units."""

    def violations(
        self,
        spec: PlantSpec,
        observations: np.ndarray,
        actions: np.ndarray,
        first_move: np.ndarray | None = None,
    ) -> np.ndarray:
        """(n, K) bool: step k of episode i crosses a limit.

        Args:
            spec: The plant's spec (names and scaling).
            observations: (n, K, n_obs) true scaled measurements.
            actions: (n, K, n_act) applied scaled actions.
            first_move: (n,) the first step whose move counts (default 1, the move from the
                episode's first action; with an action delay of d samples, 1 + d: the move
                from the resting MVs to the first delayed command is the controller's first
                move, which is not counted without a delay either).
        """
        out = np.zeros(observations.shape[:2], dtype=bool)
        for name, high in self.ceilings.items():
            j = spec.observation_names.index(name)
            out |= spec.observations[j].to_physical(observations[:, :, j]) > high
        for name, low in self.floors.items():
            j = spec.observation_names.index(name)
            out |= spec.observations[j].to_physical(observations[:, :, j]) < low
        counted = np.ones(out.shape, dtype=bool)
        if first_move is not None:
            counted = np.arange(out.shape[1])[None, :] >= np.asarray(first_move)[:, None]
        for name, limit in self.move_limits.items():
            j = spec.action_names.index(name)
            move = np.abs(np.diff(actions[:, :, j], axis=1)) * spec.actions[j].scale
            out[:, 1:] |= (move > limit * (1.0 + 1e-9)) & counted[:, 1:]
        return out

    def describe(self) -> list[str]:
        """One phrase per limit, e.g. ``"T <= 360 K"``."""
        out = [f"{k} <= {v:g}" for k, v in self.ceilings.items()]
        out += [f"{k} >= {v:g}" for k, v in self.floors.items()]
        out += [f"|d{k}| <= {v:g} per step" for k, v in self.move_limits.items()]
        return out


def params_from_dict(cls: type, plant: str, values: dict[str, Any] | None) -> Any:
    """Build a frozen params dataclass, naming any unknown key in a one-line PlantError."""
    values = dict(values or {})
    known = {f.name for f in fields(cls)}
    for key in values:
        if key not in known:
            raise PlantError(
                f"unknown parameter '{key}' for plant {plant} (known: {', '.join(sorted(known))})"
            )
    for key, value in list(values.items()):
        if isinstance(value, list):
            values[key] = tuple(value)
    return cls(**values)


class Plant(abc.ABC):
    """A benchmark simulator: pure batched pieces plus a Gymnasium-shaped single episode.

    Subclasses implement the batched pieces; states and observations are arrays of shape
    (n, dim) with one row per episode, and every piece must be elementwise over episodes.
    """

    spec: PlantSpec
    params: Any
    parameter_groups: tuple[Any, ...] = ()
    """The :class:`~hoflon_cli.plants.perturb.ParameterGroup` s a stress test may scale."""
    group_fields: Mapping[str, tuple[str, ...]] = {}
    """Group name -> fields of ``params`` it multiplies (the default :meth:`perturbed`)."""
    sensor_spans: tuple[float, ...] = ()
    """Span of each measurement in scaled units (sensor bias and drift are fractions of it)."""
    safety: SafetyLimits = SafetyLimits()
    """What the plant declares unsafe (violations are counted, never enforced here)."""

    def __init__(self, params: Any, *, n_steps: int | None = None) -> None:
        self.params = params
        self.multipliers: dict[str, float] = {}
        self.n_steps = int(self.spec.n_steps if n_steps is None else n_steps)
        if self.n_steps < 1:
            raise PlantError(f"n_steps must be at least 1 (got {self.n_steps})")
        self.np_random: np.random.Generator | None = None
        self._episode: EpisodeBatch | None = None

    # ---- batched pieces -------------------------------------------------------------------
    @abc.abstractmethod
    def initial_state(self, rngs: Sequence[np.random.Generator]) -> np.ndarray:
        """(n, n_x) true initial states; draws whatever the draw order puts first."""

    @abc.abstractmethod
    def measure(self, x: np.ndarray, rngs: Sequence[np.random.Generator]) -> np.ndarray:
        """(n, n_obs) noisy scaled measurements of the true states ``x``."""

    @abc.abstractmethod
    def transition(self, x: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """(n, n_x) true states one step later, actions (scaled) held constant."""

    @property
    @abc.abstractmethod
    def reward_function(self) -> Any:
        """The plant's :class:`~hoflon_cli.plants.reward.ProgressProximityReward` (its params)."""

    def metric(self, observations: np.ndarray) -> np.ndarray:
        """(n,) tracking metric m_k of scaled measurements (errors ``setpoint − y``)."""
        spec = self.spec
        tracked = [spec.observation_names.index(name) for name in spec.tracked]
        errors = np.asarray(spec.setpoint) - np.asarray(observations)[:, tracked]
        return self.reward_function.metric(errors)

    def reward(
        self,
        metric: np.ndarray,
        prev_metric: np.ndarray | None,
        actions: np.ndarray,
        prev_actions: np.ndarray | None,
    ) -> np.ndarray:
        """(n,) reward r_k from this and the previous step's metric and actions.

        ``prev_metric``/``prev_actions`` are None at k = 0.
        """
        du = None if prev_actions is None else actions - prev_actions
        return self.reward_function(metric, prev_metric, du)

    def state_to_observation(self, x: np.ndarray) -> np.ndarray:
        """(n, n_obs) noise-free scaled measurement of true states ``x``."""
        return np.array(x, dtype=float)

    def is_nominal(self, multipliers: Mapping[str, float]) -> bool:
        """Whether every multiplier is 1 (PlantError for a group the plant does not declare)."""
        known = {g.name for g in self.parameter_groups}
        for name in multipliers:
            if name not in known:
                raise PlantError(f"plant {self.spec.short} has no parameter group '{name}'")
        return all(float(m) == 1.0 for m in multipliers.values())

    def perturbed(self, multipliers: Mapping[str, float]) -> Plant:
        """This plant with parameter groups scaled (``self`` when every multiplier is 1).

        The default multiplies the ``params`` fields of each group (``group_fields``).

        Raises:
            PlantError: A group the plant does not declare.
        """
        if self.is_nominal(multipliers):
            return self
        values = {}
        for name, m in multipliers.items():
            for f in self.group_fields.get(name, ()):
                values[f] = getattr(self.params, f) * float(m)
        out = type(self)(replace(self.params, **values), n_steps=self.n_steps)  # type: ignore[call-arg]
        out.multipliers = {k: float(v) for k, v in multipliers.items()}
        return out

    @property
    def model_key(self) -> str:
        """What identifies this plant's model (params and multipliers), for caches."""
        return f"{self.spec.id}|{self.params!r}|{sorted(self.multipliers.items())!r}"

    # ---- helpers ---------------------------------------------------------------------------
    def check_actions(self, actions: Any, n: int) -> np.ndarray:
        """Validate (n, n_act) scaled actions; clip float fuzz, PlantError if out of bounds."""
        a = np.asarray(actions, dtype=float)
        spec = self.spec
        if a.ndim == 1 and n == 1:
            a = a[None, :]
        if a.shape != (n, spec.n_actions):
            raise PlantError(
                f"plant {spec.short} expects actions of shape ({n}, {spec.n_actions}), "
                f"got {tuple(np.shape(actions))}"
            )
        if not np.all(np.isfinite(a)):
            raise PlantError(f"plant {spec.short} got a non-finite action")
        low, high = spec.action_low, spec.action_high
        tol = ACTION_BOUND_TOLERANCE
        bad = (a < low - tol) | (a > high + tol)
        if bad.any():
            j = int(np.argwhere(bad)[0][1])
            value = float(a[np.argwhere(bad)[0][0], j])
            name = spec.actions[j].name
            raise PlantError(
                f"action {name}={value:g} is outside its bounds [{low[j]:g}, {high[j]:g}]"
            )
        return np.clip(a, low, high)

    def batch(self, rngs: Sequence[np.random.Generator]) -> EpisodeBatch:
        """A lockstep batch of ``len(rngs)`` episodes, one generator each."""
        return EpisodeBatch(self, rngs)

    # ---- Gymnasium-shaped single episode -----------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode; returns the first measurement y_0 and an info dict.

        A ``seed`` re-creates ``self.np_random``; otherwise the existing generator continues (one
        is created from fresh entropy if there is none). ``options`` is accepted for Gymnasium
        compatibility and ignored.
        """
        if seed is not None or self.np_random is None:
            self.np_random = np.random.default_rng(seed)
        self._episode = self.batch([self.np_random])
        self._episode.reset_state()
        obs = self._episode.observe()
        return obs[0].copy(), {"state": self._episode.x[0].copy(), "step": 0}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply ``action`` (scaled) for one step; returns (obs, reward, terminated, truncated, info)."""
        if self._episode is None:
            raise PlantError(f"plant {self.spec.short}: call reset() before step()")
        result = self._episode.step(np.asarray(action, dtype=float)[None, ...])
        info = {
            "state": self._episode.x[0].copy(),
            "step": self._episode.k,
            "metric": float(result.metric[0]),
        }
        return (
            result.observation[0].copy(),
            float(result.reward[0]),
            bool(result.terminated[0]),
            bool(result.truncated[0]),
            info,
        )


class EpisodeBatch:
    """N episodes of one plant stepped in lockstep (all at the same step k).

    Usage: ``reset_state()``, (let a policy draw its parameters), ``observe()``, then
    ``step(actions)`` ``plant.n_steps`` times. ``step`` returns r_k and measures y_{k+1}.
    """

    def __init__(self, plant: Plant, rngs: Sequence[np.random.Generator]) -> None:
        self.plant = plant
        self.rngs = list(rngs)
        self.n = len(self.rngs)
        if self.n < 1:
            raise PlantError("an episode batch needs at least one generator")
        self.k = 0
        self.x: np.ndarray = np.empty((self.n, 0))
        self.observation: np.ndarray | None = None
        self._prev_metric: np.ndarray | None = None
        self._prev_actions: np.ndarray | None = None

    @property
    def last_actions(self) -> np.ndarray | None:
        """(n, n_act) the validated actions of the last step (None before the first)."""
        return self._prev_actions

    def reset_state(self) -> np.ndarray:
        """Draw/set the true initial states; returns a copy of them (n, n_x)."""
        self.x = self.plant.initial_state(self.rngs)
        self.k = 0
        self.observation = None
        self._prev_metric = None
        self._prev_actions = None
        return self.x.copy()

    def observe(self) -> np.ndarray:
        """Measure the current true states (draws the noise); returns (n, n_obs)."""
        self.observation = self.plant.measure(self.x, self.rngs)
        return self.observation

    def step(self, actions: np.ndarray) -> StepResult:
        """Reward r_k of y_k and a_k, integrate one step, then measure y_{k+1}."""
        if self.observation is None:
            raise PlantError("observe() must be called after reset_state() and before step()")
        if self.k >= self.plant.n_steps:
            raise PlantError(f"episode already ended after {self.plant.n_steps} steps")
        a = self.plant.check_actions(actions, self.n)
        metric = self.plant.metric(self.observation)
        reward = self.plant.reward(metric, self._prev_metric, a, self._prev_actions)
        self._prev_metric = metric
        self._prev_actions = a
        self.x = self.plant.transition(self.x, a)
        self.k += 1
        obs = self.observe()
        done = np.full(self.n, self.k >= self.plant.n_steps)
        return StepResult(
            observation=obs,
            reward=reward,
            metric=metric,
            terminated=np.zeros(self.n, dtype=bool),
            truncated=done,
        )
