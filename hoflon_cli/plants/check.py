"""The plant checker: the contract every plant definition must meet, in the spirit of
Gymnasium's ``check_env``.

:func:`check_plant` checks a :class:`~hoflon_cli.plants.definition.PlantDefinition` and raises a
one-line :class:`~hoflon_cli.errors.PlantError` naming the first rule it breaks:

* **The spec is consistent** (every plant, simulated or described): a kebab-case id; unique
  signal names with finite non-zero scales; the dataset columns start with ``run_id``, ``step``,
  ``time_min`` and hold every observation, error, integrator and action and the ``reward`` (and
  nothing else but ``err_metric``), each once; the critic, AAE and IQL feature lists are
  columns, the critic's being the state features followed by the actions; one tracked
  observation and one set-point per error; one integrator per action; every action bounded,
  every bound ordered; the loop rule maps each integrator to an error; the reward's and the
  behaviour PI's parameters fit the numbers of errors and actions.
* **The simulator behaves** (a plant with a simulator): its spec and reward are the
  definition's; ``make_simulator`` honours ``n_steps`` and refuses an unknown parameter. Short
  episodes through :class:`~hoflon_cli.plants.base.EpisodeBatch`, closed loop under the
  behaviour PI with its base gains (if the plant has one) and open loop under the mid-range
  action, give arrays of the right shapes, finite values, the reward the plant's reward
  function computes from the errors, truncation exactly at the horizon and never a
  termination; the same seeds give the same numbers, and an episode alone equals the same
  episode in a batch of three. The Gymnasium-shaped view (``reset(seed=...)``/``step``)
  returns Gymnasium's types, equals the batched view, and refuses a step before ``reset`` or
  after the horizon and out-of-bounds, misshapen or non-finite actions.

The closed-loop episodes apply the behaviour's PI law with its base gains, holding integrator i
while action i sits on a bound (the plant's loop features decide). That is enough to exercise
the plant in closed loop; the behaviour policy itself (its gain draws and anti-windup) lives in
``hoflon_cli.policies`` above this layer and is tested there.

This module is long because every rule of the plant contract is spelled out with its own
one-line message; the rules are one list and read best together.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from hoflon_cli.errors import PlantError
from hoflon_cli.plants.base import Plant, PlantSpec, StepResult
from hoflon_cli.plants.definition import PlantDefinition
from hoflon_cli.plants.loops import LoopFeatures

__all__ = ["check_plant", "check_spec", "check_simulator"]

_PLANT_ID = re.compile(r"^[a-z0-9][a-z0-9-]{0,63}$")
"""The form of a plant id (the store's rule for its folder names)."""
_INDEX_COLUMNS = ("run_id", "step", "time_min")
_HOLD_RULES = ("on-bound", "never")
_LAWS = ("conditional-integration", "saturation-sign")
_DRAW_ORDERS = ("interleaved", "kp-then-ki")
_REWARD_RTOL = 1e-9
"""Relative agreement of a simulator's rewards with its reward function's ``episode``."""


def _fail(definition: PlantDefinition, rule: str) -> PlantError:
    name = definition.spec.id or definition.spec.short or "(unnamed)"
    return PlantError(f"plant {name}: {rule}")


def _duplicate(names: Sequence[str]) -> str | None:
    seen: set[str] = set()
    for name in names:
        if name in seen:
            return name
        seen.add(name)
    return None


def _finite(value: float | None) -> bool:
    return value is not None and math.isfinite(value)


# ------------------------------------------------------------------------------ the spec


def check_spec(definition: PlantDefinition) -> None:
    """The consistency rules of the module docstring (no simulation).

    Raises:
        PlantError: ``plant <id>: <the rule broken>``.
    """
    spec, fail = definition.spec, lambda rule: _fail(definition, rule)
    if not _PLANT_ID.match(spec.id):
        raise fail(f"the id {spec.id!r} is not a kebab-case id like 'polymerization-cstr'")
    if not spec.short:
        raise fail("the spec has no short name")
    if not spec.n_steps >= 1:
        raise fail(f"n_steps must be at least 1 (got {spec.n_steps})")
    if not (_finite(spec.dt_seconds) and spec.dt_seconds > 0):
        raise fail(f"dt_seconds must be a positive number (got {spec.dt_seconds})")
    _check_signals(spec, fail)
    _check_tracking(spec, fail)
    _check_columns(spec, fail)
    _check_features(spec, fail)
    _check_loops(definition, fail)
    _check_reward(definition, fail)
    _check_behaviour(definition, fail)


def _check_signals(spec: PlantSpec, fail: Callable[[str], PlantError]) -> None:
    if not spec.observations:
        raise fail("the spec has no observations")
    if not spec.actions:
        raise fail("the spec has no actions")
    twice = _duplicate([s.name for s in spec.signals])
    if twice is not None:
        raise fail(f"signal {twice!r} is declared twice")
    for s in spec.signals:
        if not (_finite(s.scale) and s.scale != 0.0 and _finite(s.offset)):
            raise fail(f"signal {s.name!r} needs a finite non-zero scale and a finite offset")
        for bound in (s.low, s.high):
            if bound is not None and not _finite(bound):
                raise fail(f"signal {s.name!r} has a non-finite bound ({bound})")
        if s.low is not None and s.high is not None and not s.low < s.high:
            raise fail(f"signal {s.name!r} has bounds out of order (low {s.low} >= high {s.high})")
    for s in spec.actions:
        if s.low is None or s.high is None:
            raise fail(f"action {s.name!r} needs both bounds (every action is bounded)")


def _check_columns(spec: PlantSpec, fail: Callable[[str], PlantError]) -> None:
    columns = spec.columns
    twice = _duplicate(columns)
    if twice is not None:
        raise fail(f"column {twice!r} appears twice in the dataset columns")
    groups = (
        ("index column", _INDEX_COLUMNS),
        ("observation", spec.observation_names),
        ("error", spec.errors),
        ("integrator", spec.integrators),
        ("action", spec.action_names),
        ("reward column", ("reward",)),
    )
    known: set[str] = {"err_metric"}
    for what, names in groups:
        for name in names:
            if name not in columns:
                raise fail(f"the dataset columns lack the {what} {name!r}")
        known.update(names)
    for name in columns:
        if name not in known:
            raise fail(
                f"column {name!r} is neither an index column, a signal, an error, an "
                "integrator, err_metric nor the reward"
            )
    if tuple(columns[:3]) != _INDEX_COLUMNS:
        raise fail(f"the dataset columns must start with {', '.join(_INDEX_COLUMNS)}")


def _check_features(spec: PlantSpec, fail: Callable[[str], PlantError]) -> None:
    lists = (
        ("critic_features", spec.critic_features),
        ("aae_features", spec.aae_features),
        ("aae_features_with_integrators", spec.aae_features_with_integrators),
        ("state_features", spec.state_features),
    )
    for what, names in lists:
        if not names:
            raise fail(f"{what} is empty")
        twice = _duplicate(names)
        if twice is not None:
            raise fail(f"{what} names {twice!r} twice")
        for name in names:
            if name in _INDEX_COLUMNS or name == "reward":
                raise fail(f"{what} holds {name!r}, which is not a model input")
            if name not in spec.columns:
                raise fail(f"{what} names {name!r}, which is not a dataset column")
    if tuple(spec.critic_features) != tuple(spec.state_features) + spec.action_names:
        raise fail("critic_features must be the state_features followed by the actions")


def _check_tracking(spec: PlantSpec, fail: Callable[[str], PlantError]) -> None:
    if not spec.errors:
        raise fail("the spec has no errors (the reward tracks at least one signal)")
    if len(spec.tracked) != len(spec.errors):
        raise fail(f"{len(spec.errors)} errors but {len(spec.tracked)} tracked observations")
    if len(spec.setpoint) != len(spec.tracked):
        raise fail(f"{len(spec.tracked)} tracked observations but {len(spec.setpoint)} set-points")
    for name, value in zip(spec.tracked, spec.setpoint, strict=True):
        if name not in spec.observation_names:
            raise fail(f"the tracked signal {name!r} is not an observation")
        if not _finite(value):
            raise fail(f"the set-point of {name!r} is not a finite number ({value})")
    if len(spec.integrators) != spec.n_actions:
        raise fail(
            f"{len(spec.integrators)} integrators for {spec.n_actions} actions "
            "(one integrator per action)"
        )


def _check_loops(definition: PlantDefinition, fail: Callable[[str], PlantError]) -> None:
    spec, rule = definition.spec, definition.loops
    if len(rule.loop_map) != len(spec.integrators):
        raise fail(
            f"the loop rule maps {len(rule.loop_map)} integrators, the spec has "
            f"{len(spec.integrators)}"
        )
    for i, index in enumerate(rule.loop_map):
        if isinstance(index, bool) or not isinstance(index, int | np.integer):
            raise fail(f"the loop rule maps integrator {spec.integrators[i]!r} to {index!r}")
        if not 0 <= index < len(spec.errors):
            raise fail(
                f"the loop rule maps integrator {spec.integrators[i]!r} to error {index}, "
                f"but there are {len(spec.errors)} errors"
            )
    if not (_finite(rule.increment) and rule.increment > 0):
        raise fail(f"the loop rule's increment must be positive (got {rule.increment})")
    if not (_finite(rule.divisor) and rule.divisor > 0):
        raise fail(f"the loop rule's divisor must be positive (got {rule.divisor})")
    if rule.hold not in _HOLD_RULES:
        raise fail(f"the loop rule's hold {rule.hold!r} is not one of {', '.join(_HOLD_RULES)}")


def _check_reward(definition: PlantDefinition, fail: Callable[[str], PlantError]) -> None:
    spec, reward = definition.spec, definition.reward
    if reward is None:
        return
    if reward.error_weights and len(reward.error_weights) != len(spec.errors):
        raise fail(
            f"the reward weighs {len(reward.error_weights)} errors, the spec has {len(spec.errors)}"
        )
    if len(reward.move_weights) not in (0, 1, spec.n_actions):
        raise fail(
            f"the reward has {len(reward.move_weights)} move weights for {spec.n_actions} "
            "actions (give none, one, or one per action)"
        )
    if not (_finite(reward.sigma) and reward.sigma > 0):
        raise fail(f"the reward's sigma must be positive (got {reward.sigma})")
    numbers = (reward.alpha, reward.beta, *reward.move_weights, *reward.error_weights)
    if reward.initial_metric is not None:
        numbers = (*numbers, reward.initial_metric)
    if not all(_finite(v) for v in numbers):
        raise fail("the reward has a non-finite parameter")


def _check_behaviour(definition: PlantDefinition, fail: Callable[[str], PlantError]) -> None:
    spec, b = definition.spec, definition.behaviour
    if b is None:
        return
    n = spec.n_actions
    if b.law not in _LAWS:
        raise fail(f"the behaviour's law {b.law!r} is not one of {', '.join(_LAWS)}")
    if b.draw_order not in _DRAW_ORDERS:
        raise fail(f"the behaviour's draw order {b.draw_order!r} is not one of {_DRAW_ORDERS}")
    for what, values in (
        ("kp", b.kp),
        ("ki", b.ki),
        ("kp_bands", b.kp_bands),
        ("ki_bands", b.ki_bands),
        ("bias", b.bias),
    ):
        if len(values) != n:
            raise fail(f"the behaviour has {len(values)} {what} for {n} loops (one per action)")
    if len(b.gain_names) != 2 * n:
        raise fail(f"the behaviour names {len(b.gain_names)} gains, it has {2 * n}")
    for low, high in (*b.kp_bands, *b.ki_bands):
        if not (_finite(low) and _finite(high) and low <= high):
            raise fail(f"the behaviour has a gain band out of order ({low}, {high})")
    bias = np.asarray(b.bias, dtype=float)
    if (
        not np.all(np.isfinite(bias))
        or np.any(bias < spec.action_low)
        or np.any(bias > spec.action_high)
    ):
        raise fail(f"the behaviour's bias {tuple(b.bias)} is outside the action bounds")


# ------------------------------------------------------------------------------ episodes


@dataclass
class _Episodes:
    """What a short lockstep run of N episodes produced (arrays over episodes and steps)."""

    observations: np.ndarray
    states: np.ndarray
    errors: np.ndarray
    integrators: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    metrics: np.ndarray
    last: np.ndarray
    """(n, n_obs) the measurement after the last step."""

    def episode(self, i: int) -> _Episodes:
        return _Episodes(**{k: v[i : i + 1] for k, v in vars(self).items()})

    def equals(self, other: _Episodes) -> str | None:
        """The first field that differs (bit for bit), or None."""
        for name, value in vars(self).items():
            if not np.array_equal(value, getattr(other, name)):
                return name
        return None


def _law(
    definition: PlantDefinition, closed_loop: bool
) -> Callable[[LoopFeatures, np.ndarray], np.ndarray]:
    """``act(features, observations) -> actions``: the base-gain PI, or the mid-range action."""
    spec = definition.spec
    low, high = spec.action_low, spec.action_high
    if not closed_loop or definition.behaviour is None:
        middle = (low + high) / 2.0

        def constant(features: LoopFeatures, observations: np.ndarray) -> np.ndarray:
            errors = features.errors(observations)
            actions = np.tile(middle, (errors.shape[0], 1))
            features.advance(errors, features.hold_mask(actions))
            return actions

        return constant
    b = definition.behaviour
    kp, ki, bias = np.array(b.kp), np.array(b.ki), np.array(b.bias)

    def pi(features: LoopFeatures, observations: np.ndarray) -> np.ndarray:
        errors = features.errors(observations)
        loop = features.loop_errors(errors)
        actions = np.clip(bias + kp * loop + ki * features.integral, low, high)
        features.advance(errors, features.hold_mask(actions))
        return actions

    return pi


def _generators(seed: int, indices: Sequence[int]) -> list[np.random.Generator]:
    children = np.random.SeedSequence(seed).spawn(max(indices) + 1)
    return [np.random.default_rng(children[i]) for i in indices]


def _run(
    definition: PlantDefinition,
    sim: Plant,
    rngs: list[np.random.Generator],
    closed_loop: bool,
) -> _Episodes:
    """N episodes in lockstep to the horizon, every shape and value checked on the way."""
    spec = sim.spec

    def fail(rule: str) -> PlantError:
        return _fail(definition, rule)

    n, horizon = len(rngs), sim.n_steps
    act = _law(definition, closed_loop)
    features = definition.loop_features(n)
    batch = sim.batch(rngs)
    x = np.asarray(batch.reset_state())
    if x.ndim != 2 or x.shape[0] != n:
        raise fail(f"reset_state() of {n} episodes returned shape {x.shape}, not ({n}, n_x)")
    obs = np.asarray(batch.observe())
    names = ("observations", "states", "errors", "integrators", "actions", "rewards", "metrics")
    out: dict[str, list[np.ndarray]] = {name: [] for name in names}
    for k in range(horizon):
        _check_measurement(spec, obs, np.asarray(batch.x), x.shape, f"at step {k}", fail)
        out["states"].append(np.array(batch.x, copy=True))
        out["observations"].append(obs.copy())
        actions = act(features, obs)
        out["errors"].append(features.last_errors.copy())
        out["integrators"].append(features.integrators.copy())
        result = batch.step(actions)
        _check_step(sim, batch.last_actions, result, features, k, fail)
        out["actions"].append(np.array(batch.last_actions, copy=True))
        out["rewards"].append(np.array(result.reward, copy=True))
        out["metrics"].append(np.array(result.metric, copy=True))
        obs = np.asarray(result.observation)
    _check_measurement(spec, obs, np.asarray(batch.x), x.shape, "after the last step", fail)
    try:
        batch.step(out["actions"][-1])
    except PlantError:
        pass
    else:
        raise fail(f"the batch accepted a step after its {horizon}-step horizon")
    episodes = _Episodes(**{k: np.stack(v, axis=1) for k, v in out.items()}, last=obs.copy())
    widths = (episodes.errors.shape[2:], episodes.integrators.shape[2:])
    if widths != ((len(spec.errors),), (len(spec.integrators),)):
        raise fail("the loop features built errors or integrators of the wrong width")
    if not (np.all(np.isfinite(episodes.errors)) and np.all(np.isfinite(episodes.integrators))):
        raise fail("the loop features built a non-finite error or integrator")
    _check_rewards(definition, sim, episodes, fail)
    return episodes


def _check_measurement(
    spec: PlantSpec,
    obs: np.ndarray,
    state: np.ndarray,
    state_shape: tuple[int, ...],
    where: str,
    fail: Callable[[str], PlantError],
) -> None:
    """Shape, dtype, finiteness and declared bounds of a batch's measurement and true state."""
    n = state_shape[0]
    if obs.shape != (n, spec.n_observations) or obs.dtype != np.float64:
        raise fail(
            f"the observations {where} have shape {obs.shape} and dtype {obs.dtype}, "
            f"not ({n}, {spec.n_observations}) float64"
        )
    if not np.all(np.isfinite(obs)):
        raise fail(f"an observation {where} is not finite")
    if state.shape != state_shape or not np.all(np.isfinite(state)):
        raise fail(f"the true state {where} is not finite or changed its shape to {state.shape}")
    _check_observation_bounds(spec, obs, where, fail)


def _check_step(
    sim: Plant,
    applied: np.ndarray | None,
    result: StepResult,
    features: LoopFeatures,
    k: int,
    fail: Callable[[str], PlantError],
) -> None:
    """What ``EpisodeBatch.step`` returned at step k of ``sim.n_steps``."""
    n, n_act, horizon, where = features.n, sim.spec.n_actions, sim.n_steps, f"at step {k}"
    if applied is None or np.shape(applied) != (n, n_act):
        raise fail(f"the batch did not record the ({n}, {n_act}) actions applied {where}")
    for name, value in (("reward", result.reward), ("metric", result.metric)):
        value = np.asarray(value)
        if value.shape != (n,) or not np.all(np.isfinite(value)):
            raise fail(f"the {name} {where} is not {n} finite numbers (shape {value.shape})")
    for name, flags in (("terminated", result.terminated), ("truncated", result.truncated)):
        flags = np.asarray(flags)
        if flags.shape != (n,) or flags.dtype != np.bool_:
            raise fail(f"'{name}' {where} is not ({n},) bool (got {flags.shape} {flags.dtype})")
    if np.any(result.terminated):
        raise fail(
            f"an episode terminated {where} (the rollout engine runs every episode to its horizon)"
        )
    if not np.all(np.asarray(result.truncated) == (k == horizon - 1)):
        raise fail(
            f"'truncated' is {bool(np.asarray(result.truncated)[0])} {where} of a "
            f"{horizon}-step episode (it must be True exactly at the last step)"
        )
    expected = sim.reward_function.metric(features.last_errors)
    if not np.allclose(result.metric, expected, rtol=1e-12, atol=0.0):
        raise fail(f"the metric {where} is not the reward's metric of the tracking errors")


def _check_observation_bounds(
    spec: PlantSpec, obs: np.ndarray, where: str, fail: Callable[[str], PlantError]
) -> None:
    for j, s in enumerate(spec.observations):
        if s.low is not None and np.any(obs[:, j] < s.low):
            raise fail(f"observation {s.name!r} {where} is below its lower bound {s.low}")
        if s.high is not None and np.any(obs[:, j] > s.high):
            raise fail(f"observation {s.name!r} {where} is above its upper bound {s.high}")


def _check_rewards(
    definition: PlantDefinition, sim: Plant, episodes: _Episodes, fail: Callable[[str], PlantError]
) -> None:
    """The simulator pays what its reward function computes from the logged errors and actions
    (the importer rebuilds a log's rewards that way)."""
    reward = sim.reward_function
    for i in range(episodes.rewards.shape[0]):
        expected = reward.episode(episodes.errors[i], episodes.actions[i])
        scale = max(1.0, float(np.abs(expected).max()))
        if not np.allclose(
            episodes.rewards[i], expected, rtol=_REWARD_RTOL, atol=_REWARD_RTOL * scale
        ):
            raise fail("the rewards paid differ from the reward function's rewards of the errors")


def _gym_episode(
    sim: Plant, action: np.ndarray, seed: int, fail: Callable[[str], PlantError]
) -> tuple[np.ndarray, np.ndarray]:
    """One episode through ``reset(seed=...)``/``step``: (observations y_0..y_N, rewards)."""
    spec, steps = sim.spec, sim.n_steps
    reset = sim.reset(seed=seed)
    if not (isinstance(reset, tuple) and len(reset) == 2 and isinstance(reset[1], dict)):
        raise fail("reset(seed=...) must return (observation, info dict)")
    observations = [_gym_observation(reset[0], spec, "reset", fail)]
    rewards = []
    for k in range(steps):
        returned = sim.step(action)
        if not (isinstance(returned, tuple) and len(returned) == 5):
            raise fail("step() must return (observation, reward, terminated, truncated, info)")
        obs, reward, terminated, truncated, info = returned
        observations.append(_gym_observation(obs, spec, f"step {k}", fail))
        if not isinstance(reward, float | np.floating) or not math.isfinite(reward):
            raise fail(f"step {k} returned the reward {reward!r}, not a finite float")
        if not (isinstance(terminated, bool | np.bool_) and isinstance(truncated, bool | np.bool_)):
            raise fail(f"step {k} returned terminated/truncated that are not bools")
        if not isinstance(info, dict):
            raise fail(f"step {k} returned an info that is not a dict")
        if terminated or bool(truncated) != (k == steps - 1):
            raise fail(
                f"step {k} of a {steps}-step episode returned terminated={terminated}, "
                f"truncated={truncated} (truncated only at the last step, never terminated)"
            )
        rewards.append(float(reward))
    try:
        sim.step(action)
    except PlantError:
        pass
    else:
        raise fail(f"step() after the {steps}-step horizon did not raise a PlantError")
    return np.stack(observations), np.array(rewards)


def _check_gymnasium(
    definition: PlantDefinition, steps: int, seed: int, fail: Callable[[str], PlantError]
) -> tuple[np.ndarray, np.ndarray]:
    """The single-episode API under the mid-range action: (observations y_0..y_N, rewards)."""
    sim = definition.make_simulator(n_steps=steps)
    spec = sim.spec
    middle = (spec.action_low + spec.action_high) / 2.0
    try:
        sim.step(middle)
    except PlantError:
        pass
    else:
        raise fail("step() before reset() did not raise a PlantError")
    first = _gym_episode(sim, middle, seed, fail)
    second = _gym_episode(sim, middle, seed, fail)
    if not (np.array_equal(first[0], second[0]) and np.array_equal(first[1], second[1])):
        raise fail(f"reset(seed={seed}) twice gave two different episodes")
    sim.reset(seed=seed)
    for what, action in (
        ("an action outside its bounds", spec.action_high + 0.5),
        ("an action of the wrong shape", np.zeros(spec.n_actions + 1)),
        ("a non-finite action", np.full(spec.n_actions, np.nan)),
    ):
        try:
            sim.step(action)
        except PlantError:
            continue
        raise fail(f"step() accepted {what} without a PlantError")
    obs, *_ = sim.step(spec.action_high + 1e-12)  # float fuzz is clipped, not an error
    _gym_observation(obs, spec, "a step at the upper bounds plus float fuzz", fail)
    return first


def _gym_observation(
    obs: object, spec: PlantSpec, where: str, fail: Callable[[str], PlantError]
) -> np.ndarray:
    if not isinstance(obs, np.ndarray) or obs.dtype != np.float64:
        raise fail(f"{where} returned an observation that is not a float64 array")
    if obs.shape != (spec.n_observations,):
        raise fail(
            f"{where} returned an observation of shape {obs.shape}, not ({spec.n_observations},)"
        )
    if not np.all(np.isfinite(obs)):
        raise fail(f"{where} returned a non-finite observation")
    return obs


def check_simulator(definition: PlantDefinition, *, steps: int = 4, seed: int = 11) -> None:
    """The simulator rules of the module docstring (``steps``-step episodes).

    Raises:
        PlantError: ``plant <id>: <the rule broken>``.
    """

    def fail(rule: str) -> PlantError:
        return _fail(definition, rule)

    default = definition.make_simulator()
    if default.spec != definition.spec:
        raise fail("the simulator's spec is not the definition's spec")
    if default.n_steps != definition.spec.n_steps:
        raise fail(
            f"a default simulator runs {default.n_steps} steps, the spec says {definition.spec.n_steps}"
        )
    if definition.reward is not None and default.reward_function != definition.reward:
        raise fail("the definition's reward is not its default simulator's reward_function")
    try:
        definition.make_simulator(no_such_parameter_=1.0)
    except PlantError:
        pass
    else:
        raise fail("make_simulator() accepted an unknown parameter without a PlantError")
    sim = definition.make_simulator(n_steps=steps)
    if sim.n_steps != steps:
        raise fail(f"make_simulator(n_steps={steps}) runs {sim.n_steps} steps")

    closed = definition.behaviour is not None
    trio = _run(definition, sim, _generators(seed, [0, 1, 2]), closed)
    again = _run(definition, sim, _generators(seed, [0, 1, 2]), closed)
    differs = trio.equals(again)
    if differs is not None:
        raise fail(f"the same seeds gave different {differs} (not deterministic)")
    alone = _run(definition, sim, _generators(seed, [1]), closed)
    differs = alone.equals(trio.episode(1))
    if differs is not None:
        raise fail(
            f"an episode alone and the same episode in a batch of 3 differ in {differs} "
            "(every operation must be elementwise over episodes)"
        )
    gym_observations, gym_rewards = _check_gymnasium(definition, steps, seed, fail)
    batched = _run(definition, sim, [np.random.default_rng(seed)], closed_loop=False)
    seen = np.concatenate([batched.observations[0], batched.last])
    if not (
        np.array_equal(gym_observations, seen) and np.array_equal(gym_rewards, batched.rewards[0])
    ):
        raise fail(
            "reset(seed=...)/step() and an episode batch of default_rng(seed) under the same "
            "actions differ"
        )


def check_plant(definition: PlantDefinition, *, steps: int = 4, seed: int = 11) -> None:
    """Check a plant definition against the plant contract (module docstring).

    Args:
        definition: The plant's definition (registered or not, with or without a simulator).
        steps: Length of the check's episodes (the horizon's truncation is checked at it).
        seed: Seed of the check's episodes.

    Raises:
        PlantError: One line, ``plant <id>: <the rule broken>``.
    """
    if not isinstance(definition, PlantDefinition):
        raise PlantError(f"check_plant needs a PlantDefinition, got {type(definition).__name__}")
    if int(steps) < 1:
        raise PlantError(f"check_plant needs steps >= 1 (got {steps})")
    check_spec(definition)
    definition.loop_features(3)  # the loop rule fits the spec (LoopFeatures' own check)
    if definition.has_simulator:
        check_simulator(definition, steps=int(steps), seed=int(seed))
