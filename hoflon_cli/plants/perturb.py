"""A drifted plant with faulty instruments: perturbation levels and the perturbed episode batch.

One mechanism for every plant (docs/method.md §12). A :class:`PerturbationLevel` says how large
each perturbation may be; :func:`draw_perturbation` draws one episode's perturbation from its own
generator; :class:`PerturbedBatch` runs episodes of a plant under theirs with the interface of
:class:`~hoflon_cli.plants.base.EpisodeBatch`, so the rollout engine, every policy and the
evaluation runner are the nominal ones.

What is perturbed, per episode:

* **parameters**: every group a plant declares (:class:`ParameterGroup`) is multiplied by a
  uniform draw in ``[1 − parameters, 1 + parameters]`` (:meth:`Plant.perturbed`);
* **sensor bias and drift**: measurement j is offset by ``b_j + d_j · k / K``, with ``b_j`` and
  ``d_j`` uniform in ``±sensor_bias · span_j`` and ``±sensor_drift · span_j``;
* **stuck sensors**: at every step each sensor that is not stuck sticks with probability
  ``stuck_probability`` for ``stuck_steps`` samples (the last value it showed is repeated);
* **dropped samples**: likewise for the whole measurement vector (``dropped_*``);
* **actuator range loss**: one actuator, drawn per episode, loses ``range_loss`` of its range at
  one end (a valve that cannot open, or close, fully): what the controller asks beyond it is
  clipped by the plant;
* **delays**: the controller sees the measurement of ``measurement_delay`` samples ago; the plant
  applies the action of ``action_delay`` samples ago (before that, the controller's initial
  action a_{−1} rests on the valves).

The reward is paid on the true measurement (the process, not what a faulty sensor says), with the
actions the plant applied. A level of all zeros gives the nominal episodes bit for bit: the
perturbation draws come from a generator of their own (:data:`STRESS_SPAWN_KEY`), never from
the episode's.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import tomllib

from hoflon_cli.errors import ConfigError, PlantError
from hoflon_cli.plants.base import Plant, StepResult

__all__ = [
    "STRESS_SPAWN_KEY",
    "LEVELS",
    "ParameterGroup",
    "PerturbationLevel",
    "EpisodePerturbation",
    "load_level",
    "draw_perturbation",
    "perturbation_seed",
    "PerturbedBatch",
]

STRESS_SPAWN_KEY = 0x73747273
"""Spawn-key entry appended to an episode's seed for its perturbation draws ("strs")."""

LEVELS = ("easy", "medium", "hard")
"""The shipped levels (``hoflon_cli/configs/stress/<level>.toml``)."""

_LEVEL_DIR = Path(__file__).resolve().parent.parent / "configs" / "stress"


@dataclass(frozen=True)
class ParameterGroup:
    """Model parameters a plant lets the stress test scale together, by one multiplier."""

    name: str
    """Group name, e.g. ``"heat_of_reaction"`` (a column of the perturbation table)."""
    description: str = ""
    """What the group is, in a few words."""


@dataclass(frozen=True)
class PerturbationLevel:
    """How large each perturbation may be (see the module docstring); zero everywhere is nominal."""

    name: str = "custom"
    parameters: float = 0.0
    """Half-width of the parameter multipliers' band (0.2: ±20 %)."""
    sensor_bias: float = 0.0
    """Largest constant sensor offset, as a fraction of the sensor's span."""
    sensor_drift: float = 0.0
    """Largest drift reached at the episode's end, as a fraction of the sensor's span."""
    stuck_probability: float = 0.0
    """Per step and sensor, the probability that it sticks."""
    stuck_steps: int = 1
    """Samples a stuck sensor repeats its value."""
    dropped_probability: float = 0.0
    """Per step, the probability that the whole sample is dropped (the last one repeated)."""
    dropped_steps: int = 1
    """Samples a dropped sample lasts."""
    range_loss: float = 0.0
    """Fraction of one actuator's range it cannot reach."""
    measurement_delay: int = 0
    """Whole samples between a measurement and the controller seeing it."""
    action_delay: int = 0
    """Whole samples between a decision and the plant applying it."""

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name == "name":
                continue
            value = getattr(self, f.name)
            kind = int if f.type in ("int", int) else float
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ConfigError(f"stress level {self.name}: {f.name} must be a number")
            if kind is int and int(value) != value:
                raise ConfigError(f"stress level {self.name}: {f.name} must be a whole number")
            if value < 0 or not np.isfinite(value):
                raise ConfigError(
                    f"stress level {self.name}: {f.name} must be non-negative (got {value})"
                )
        for name in ("stuck_probability", "dropped_probability", "range_loss", "parameters"):
            if getattr(self, name) >= 1.0:
                raise ConfigError(
                    f"stress level {self.name}: {name} must be below 1 (got {getattr(self, name)})"
                )
        for name in ("stuck_steps", "dropped_steps"):
            if getattr(self, name) < 1:
                raise ConfigError(f"stress level {self.name}: {name} must be at least 1")

    @property
    def is_nominal(self) -> bool:
        """Whether nothing is perturbed."""
        return all(
            getattr(self, f.name) == 0
            for f in fields(self)
            if f.name not in ("name", "stuck_steps", "dropped_steps")
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form (stored in the stress artifact)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict[str, Any], name: str) -> PerturbationLevel:
        """A level from a TOML table; an unknown key is a one-line ConfigError."""
        known = {f.name for f in fields(cls)} - {"name"}
        for key in values:
            if key not in known:
                raise ConfigError(
                    f"stress level {name}: unknown perturbation '{key}' "
                    f"(known: {', '.join(sorted(known))})"
                )
        return cls(name=name, **values)


def load_level(level: str | Path) -> PerturbationLevel:
    """A shipped level by name (``easy``/``medium``/``hard``/``nominal``) or a TOML file.

    Raises:
        ConfigError: An unknown level, an unreadable file, an unknown key or a bad value.
    """
    text = str(level)
    if text == "nominal":
        return PerturbationLevel(name="nominal")
    path = _LEVEL_DIR / f"{text}.toml" if text in LEVELS else Path(text)
    if text not in LEVELS and path.suffix != ".toml":
        raise ConfigError(
            f"unknown stress level '{text}' (known: {', '.join(LEVELS)}, nominal, or a .toml file)"
        )
    try:
        values = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as err:
        raise ConfigError(f"cannot read stress level file {path}: {err.strerror}") from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"stress level file {path} is not valid TOML: {err}") from None
    table = values.get("perturbations", values)
    if not isinstance(table, dict):
        raise ConfigError(f"stress level file {path}: [perturbations] must be a table")
    name = text if text in LEVELS else path.stem
    return PerturbationLevel.from_dict(table, name)


@dataclass(frozen=True)
class EpisodePerturbation:
    """One episode's drawn perturbation (everything :class:`PerturbedBatch` applies)."""

    multipliers: dict[str, float] = field(default_factory=dict)
    """Parameter group -> multiplier."""
    bias: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """(n_obs,) constant sensor offsets, scaled units."""
    drift: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """(n_obs,) sensor drift reached at the last step, scaled units."""
    stuck: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), dtype=bool))
    """(K + 1, n_obs) True where sensor j repeats its last value at sample k."""
    dropped: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    """(K + 1,) True where sample k is dropped."""
    action_low: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """(n_act,) the lowest value each actuator reaches (scaled)."""
    action_high: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """(n_act,) the highest value each actuator reaches (scaled)."""
    measurement_delay: int = 0
    action_delay: int = 0

    def describe(self, plant: Plant) -> dict[str, Any]:
        """A flat row of the stress artifact's perturbation table."""
        spec = plant.spec
        row: dict[str, Any] = {f"param_{k}": float(v) for k, v in self.multipliers.items()}
        for j, name in enumerate(spec.observation_names):
            row[f"bias_{name}"] = float(self.bias[j])
            row[f"drift_{name}"] = float(self.drift[j])
            row[f"stuck_{name}"] = int(self.stuck[1:, j].sum())
        row["dropped"] = int(self.dropped[1:].sum())
        lost = np.flatnonzero(
            (self.action_low > spec.action_low) | (self.action_high < spec.action_high)
        )
        row["range_loss_actuator"] = spec.action_names[int(lost[0])] if lost.size else ""
        row["measurement_delay"] = int(self.measurement_delay)
        row["action_delay"] = int(self.action_delay)
        return row


def perturbation_seed(seed: np.random.SeedSequence) -> np.random.SeedSequence:
    """The seed of an episode's perturbation draws: its own seed's key + ``STRESS_SPAWN_KEY``."""
    return np.random.SeedSequence(seed.entropy, spawn_key=(*seed.spawn_key, STRESS_SPAWN_KEY))


def _fault_schedule(
    rng: np.random.Generator, shape: tuple[int, ...], probability: float, length: int
) -> np.ndarray:
    """(K + 1, m) True while a fault started with ``probability`` per step lasts ``length``."""
    starts = rng.random(shape) < probability
    mask = np.zeros(shape, dtype=bool)
    until = np.full(shape[1:], -1)
    for k in range(shape[0]):
        begin = starts[k] & (until < k)
        until = np.where(begin, k + length - 1, until)
        mask[k] = until >= k
    mask[0] = False  # the first sample is always seen
    return mask


def draw_perturbation(
    level: PerturbationLevel,
    plant: Plant,
    groups: Sequence[ParameterGroup],
    spans: Sequence[float],
    rng: np.random.Generator,
) -> EpisodePerturbation:
    """One episode's perturbation, drawn in a fixed order from ``rng`` whatever the level."""
    spec = plant.spec
    n_obs, n_act, k = spec.n_observations, spec.n_actions, plant.n_steps
    if len(spans) != n_obs:
        raise PlantError(f"plant {spec.short}: need one sensor span per observation")
    span = np.asarray(spans, dtype=float)
    width = level.parameters
    multipliers = {g.name: float(1.0 + width * rng.uniform(-1.0, 1.0)) for g in groups}
    bias = level.sensor_bias * span * rng.uniform(-1.0, 1.0, n_obs)
    drift = level.sensor_drift * span * rng.uniform(-1.0, 1.0, n_obs)
    stuck = _fault_schedule(rng, (k + 1, n_obs), level.stuck_probability, level.stuck_steps)
    dropped = _fault_schedule(rng, (k + 1, 1), level.dropped_probability, level.dropped_steps)
    low, high = spec.action_low.copy(), spec.action_high.copy()
    actuator, top = int(rng.integers(n_act)), bool(rng.random() < 0.5)
    lost = level.range_loss * (high[actuator] - low[actuator])
    if top:
        high[actuator] -= lost
    else:
        low[actuator] += lost
    return EpisodePerturbation(
        multipliers=multipliers,
        bias=bias,
        drift=drift,
        stuck=stuck,
        dropped=dropped[:, 0],
        action_low=low,
        action_high=high,
        measurement_delay=int(level.measurement_delay),
        action_delay=int(level.action_delay),
    )


class PerturbedBatch:
    """Episodes of one plant, each under its own :class:`EpisodePerturbation`, in lockstep.

    The same interface as :class:`~hoflon_cli.plants.base.EpisodeBatch`; ``observe`` and
    ``step`` return what the controller sees, ``true_observation`` is what the process is.
    Each episode is simulated by its own perturbed plant (``plants``), one row at a time: the
    plants are elementwise over episodes, so this changes no number.

    Args:
        plant: The nominal simulator.
        rngs: One generator per episode (initial state and noise, as nominally).
        perturbations: One drawn perturbation per episode.
        resting: (n_act,) the action on the valves before the first delayed one arrives.
    """

    def __init__(
        self,
        plant: Plant,
        rngs: Sequence[np.random.Generator],
        perturbations: Sequence[EpisodePerturbation],
        resting: np.ndarray | None = None,
    ) -> None:
        self.plant = plant
        self.rngs = list(rngs)
        self.n = len(self.rngs)
        if len(perturbations) != self.n:
            raise PlantError("need one perturbation per episode")
        self.perturbations = list(perturbations)
        self.plants = [plant.perturbed(p.multipliers) for p in self.perturbations]
        spec = plant.spec
        self.resting = (
            np.clip(np.zeros(spec.n_actions), spec.action_low, spec.action_high)
            if resting is None
            else np.asarray(resting, dtype=float)
        )
        self.k = 0
        self.x: np.ndarray = np.empty((self.n, 0))
        self.observation: np.ndarray | None = None
        self.true_observation: np.ndarray | None = None
        self.seen: np.ndarray | None = None
        self.sample_age: np.ndarray | None = None
        """(n, n_obs) how many samples old each seen value's timestamp says it is: delayed and
        dropped samples show their age (a control system's source timestamps would), a stuck
        sensor does not (it fails silently)."""
        self._measured: list[np.ndarray] = []
        self._commands: list[np.ndarray] = []
        self._prev_metric: np.ndarray | None = None
        self._prev_actions: np.ndarray | None = None

    @property
    def last_actions(self) -> np.ndarray | None:
        """(n, n_act) what the plant applied at the last step."""
        return self._prev_actions

    def reset_state(self) -> np.ndarray:
        """Draw the initial states (each episode from its own generator, as nominally)."""
        self.x = np.concatenate(
            [p.initial_state([rng]) for p, rng in zip(self.plants, self.rngs, strict=True)]
        )
        self.k = 0
        self.observation = self.true_observation = self.seen = self.sample_age = None
        self._measured, self._commands = [], []
        self._prev_metric = self._prev_actions = None
        return self.x.copy()

    def observe(self) -> np.ndarray:
        """Measure y_k (true) and return what the controller sees of it."""
        true = np.concatenate(
            [p.measure(self.x[i : i + 1], [self.rngs[i]]) for i, p in enumerate(self.plants)]
        )
        self.true_observation = true
        self._measured.append(true)
        self.seen = self._corrupt()
        self.observation = self.seen
        return self.seen

    def _corrupt(self) -> np.ndarray:
        k, k_max = self.k, max(self.plant.n_steps, 1)
        out = np.empty_like(self._measured[-1])
        age = np.zeros(out.shape)
        for i, pert in enumerate(self.perturbations):
            y = self._measured[max(k - pert.measurement_delay, 0)][i]
            y = y + pert.bias + pert.drift * (k / k_max)
            age[i] = min(pert.measurement_delay, k)
            if k > 0 and self.seen is not None and self.sample_age is not None:
                held = pert.stuck[k] | pert.dropped[k]
                y = np.where(held, self.seen[i], y)
                if pert.dropped[k]:
                    age[i] = self.sample_age[i] + 1
            out[i] = y
        self.sample_age = age
        return out

    def _applied(self, commanded: np.ndarray) -> np.ndarray:
        self._commands.append(commanded)
        out = np.empty_like(commanded)
        for i, pert in enumerate(self.perturbations):
            j = self.k - pert.action_delay
            a = self._commands[j][i] if j >= 0 else self.resting
            out[i] = np.clip(a, pert.action_low, pert.action_high)
        return out

    def step(self, actions: np.ndarray) -> StepResult:
        """Reward r_k of the true y_k and the applied a_k, integrate, measure y_{k+1}."""
        if self.true_observation is None:
            raise PlantError("observe() must be called after reset_state() and before step()")
        if self.k >= self.plant.n_steps:
            raise PlantError(f"episode already ended after {self.plant.n_steps} steps")
        commanded = self.plant.check_actions(actions, self.n)
        a = self._applied(commanded)
        metric = self.plant.metric(self.true_observation)
        reward = self.plant.reward(metric, self._prev_metric, a, self._prev_actions)
        self._prev_metric, self._prev_actions = metric, a
        self.x = np.concatenate(
            [p.transition(self.x[i : i + 1], a[i : i + 1]) for i, p in enumerate(self.plants)]
        )
        self.k += 1
        seen = self.observe()
        done = np.full(self.n, self.k >= self.plant.n_steps)
        return StepResult(
            observation=seen,
            reward=reward,
            metric=metric,
            terminated=np.zeros(self.n, dtype=bool),
            truncated=done,
        )
